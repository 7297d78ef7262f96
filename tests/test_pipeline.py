"""make_dataset and BatchIterator: batching, prefetch threads, shuffling, sharding, resume."""
import threading
import time

import numpy as np
import pytest

from prjax.config import base_config
from prjax.data import BATCH_KEYS
from prjax.errors import DataError
from prjax.data.pipeline import BatchIterator, make_dataset, stack_samples
from prjax.data.synthetic import SyntheticDataset


class Toy:
    """A tiny deterministic dataset: rgb encodes (index, epoch)."""

    def __init__(self, n, h=4, w=6):
        self.n, self.h, self.w = n, h, w

    def __len__(self):
        return self.n

    def get(self, index, epoch=0):
        rgb = np.full((self.h, self.w, 3), index, np.float32)
        sp = np.full((self.h, self.w, 1), epoch, np.float32)
        return {"rgb": rgb, "sparse": sp, "gt": sp.copy(), "K": np.eye(3, dtype=np.float32), "name": f"t/{index}"}


def _ids(batch):
    return [int(n.split("/")[-1]) for n in batch["name"]]


def _no_data_threads():
    return not [t for t in threading.enumerate() if t.name.startswith("prjax-")]


def test_batch_layout_and_types():
    ds = SyntheticDataset("indoor", 6, 48, 64, seed=0)
    with BatchIterator(ds, 3, seed=0, prefetch=2, num_workers=2) as it:
        b = next(it)
    for k in BATCH_KEYS:
        assert b[k].dtype == np.float32
    assert b["rgb"].shape == (3, 48, 64, 3) and b["sparse"].shape == (3, 48, 64, 1)
    assert b["gt"].shape == (3, 48, 64, 1) and b["K"].shape == (3, 3, 3)
    assert isinstance(b["name"], list) and len(b["name"]) == 3
    assert _no_data_threads()


def test_epochs_shuffle_drop_last_and_epoch_seeding():
    ds = Toy(10)
    it = BatchIterator(ds, 3, seed=5, shuffle=True, drop_last=True, num_workers=2)
    assert it.steps_per_epoch == 3
    batches = [next(it) for _ in range(6)]
    it.close()
    e0 = sum((_ids(b) for b in batches[:3]), [])
    e1 = sum((_ids(b) for b in batches[3:]), [])
    assert len(set(e0)) == 9 and len(set(e1)) == 9
    assert e0 != e1, "a new permutation each epoch"
    assert all(b["sparse"][0, 0, 0, 0] == 0 for b in batches[:3])
    assert all(b["sparse"][0, 0, 0, 0] == 1 for b in batches[3:]), "get() receives the epoch"
    again = BatchIterator(ds, 3, seed=5, num_workers=1)
    assert [_ids(next(again)) for _ in range(6)] == [_ids(b) for b in batches]
    again.close()
    assert _no_data_threads()


def test_one_eval_pass_keeps_order_and_the_last_partial_batch():
    it = BatchIterator(Toy(7), 3, shuffle=False, drop_last=False, num_epochs=1)
    got = [_ids(b) for b in it]
    assert got == [[0, 1, 2], [3, 4, 5], [6]]
    assert it.steps_per_epoch == 3
    assert list(BatchIterator(Toy(7), 3, shuffle=False, drop_last=False, num_epochs=1)) != []
    assert [_ids(b) for b in BatchIterator(Toy(7), 3, shuffle=False, drop_last=False).epoch_batches(0)] == got
    assert _no_data_threads()


@pytest.mark.parametrize("drop_last", [True, False])
def test_sharding_disjoint_covering_deterministic(drop_last):
    n, count = 23, 3
    per = []
    for k in range(count):
        it = BatchIterator(Toy(n), 2, seed=1, drop_last=drop_last, shard_index=k, shard_count=count, num_epochs=1)
        per.append(sum((_ids(b) for b in it), []))
        np.testing.assert_array_equal(it.epoch_indices(0), BatchIterator(
            Toy(n), 2, seed=1, drop_last=drop_last, shard_index=k, shard_count=count).epoch_indices(0))
    flat = sum(per, [])
    assert len(flat) == len(set(flat)), "disjoint"
    if drop_last:
        assert len({len(p) for p in per}) == 1, "equal steps on every shard"
        assert len(flat) == count * ((n // count) // 2) * 2
    else:
        assert sorted(flat) == list(range(n)), "covering"


def test_resume_equals_uninterrupted():
    ds = SyntheticDataset("indoor", 10, 24, 32, seed=0)
    ref_it = BatchIterator(ds, 3, seed=2, prefetch=2, num_workers=2)
    ref = [next(ref_it) for _ in range(8)]
    ref_it.close()
    it = BatchIterator(ds, 3, seed=2, prefetch=2, num_workers=2)
    for _ in range(4):
        next(it)
    state = it.state()
    assert state == {"epoch": 1, "position": 1}
    it.close()
    res = BatchIterator(ds, 3, seed=2, prefetch=3, num_workers=1)
    res.restore(state)
    for want in ref[4:]:
        got = next(res)
        assert got["name"] == want["name"]
        for k in BATCH_KEYS:
            np.testing.assert_array_equal(got[k], want[k])
    res.close()
    # restore on a running iterator also works, and the end-of-epoch state normalises
    it2 = BatchIterator(Toy(10), 3, seed=2)
    for _ in range(3):
        next(it2)
    assert it2.state() == {"epoch": 1, "position": 0}
    it2.restore({"epoch": 0, "position": 1})
    assert _ids(next(it2)) == _ids(ref[1])
    it2.close()
    assert _no_data_threads()


def test_prefetch_runs_ahead_in_background():
    class Slow(Toy):
        def get(self, index, epoch=0):
            time.sleep(0.02)
            return super().get(index, epoch)

    it = BatchIterator(Slow(40), 4, num_workers=2, prefetch=3)
    next(it)
    time.sleep(0.4)
    t = time.perf_counter()
    for _ in range(3):
        next(it)
    assert time.perf_counter() - t < 0.05, "prefetched batches are ready"
    it.close()
    assert _no_data_threads()


def test_worker_error_is_raised_in_the_consumer():
    class Bad(Toy):
        def get(self, index, epoch=0):
            if index == 3:
                raise DataError("file not found: /x/3.png")
            return super().get(index, epoch)

    it = BatchIterator(Bad(8), 2, shuffle=False, num_workers=2)
    next(it)
    with pytest.raises(DataError, match="3.png"):
        next(it)
    assert _no_data_threads()


def test_mixed_sizes_give_a_clear_error():
    a = Toy(1).get(0)
    b = Toy(1, h=5).get(0)
    with pytest.raises(DataError, match="different sizes"):
        stack_samples([a, b])


def test_too_small_dataset():
    with pytest.raises(DataError):
        BatchIterator(Toy(2), 4, drop_last=True)


def test_make_dataset_synthetic_from_config():
    c = base_config()
    with c.unlocked():
        c.data.train_size, c.data.val_size = 12, 5
    tr = make_dataset(c.data, "train", seed=0)
    va = make_dataset(c.data, "val", seed=0)
    assert len(tr) == 12 and len(va) == 5
    s = tr.get(0)
    assert s["rgb"].shape == (228, 304, 3)
    assert (s["sparse"] > 0).sum() == 500
    c2 = base_config()
    with c2.unlocked():
        c2.data.dataset = "nyu"
    with pytest.raises(DataError, match="path"):
        make_dataset(c2.data, "train", 0)
    with c2.unlocked():
        c2.data.dataset = "moon"
        c2.data.path = "/tmp"
    with pytest.raises(ValueError):
        make_dataset(c2.data, "train", 0)


def test_make_dataset_file_sources(realdata, tmp_path):
    c = base_config()
    with c.unlocked():
        c.data.dataset = "nyu"
        c.data.path = str(realdata / "nyu")
        c.data.val_size = 3
    va = make_dataset(c.data, "val", seed=0)
    assert len(va) == 3 and va.get(0)["rgb"].shape == (228, 304, 3)
    with c.unlocked():
        c.data.dataset = "kitti"
        c.data.path = str(realdata / "kitti")
        c.data.height, c.data.width = 256, 1216
        c.data.val_size = 0
    kv = make_dataset(c.data, "val", seed=0)
    assert kv.split == "selval" and len(kv) == 3
    assert kv.get(0)["gt"].shape == (352, 1216, 1), "eval crop 1216x352"
    with BatchIterator(kv, 2, shuffle=False, drop_last=False, num_epochs=1) as it:
        sizes = [len(b["name"]) for b in it]
    assert sizes == [2, 1]
    with c.unlocked():
        c.data.dataset = "folder"
        c.data.path = str(realdata / "kitti" / "lidar_frames")
        c.data.height, c.data.width = 352, 1216
    fd = make_dataset(c.data, "val", seed=0)
    with BatchIterator(fd, 3, shuffle=False, drop_last=False, num_epochs=1) as it:
        b = next(it)
    assert b["rgb"].shape == (3, 352, 1216, 3), "frames of 1224x370 and 1242x375 cropped to one size"
    assert _no_data_threads()


def test_abandoned_iterator_does_not_leak_threads():
    import gc
    it = BatchIterator(Toy(20), 2, num_workers=2, prefetch=2)
    next(it)
    del it
    gc.collect()
    for _ in range(50):
        if _no_data_threads():
            break
        time.sleep(0.05)
    assert _no_data_threads()


def test_mixed_epochs_add_a_share_of_real_frames(tmp_path):
    """data.mix_*: an epoch holds the primary samples and, after them, a share of the extra frames, cycled,
    each pass of the extra frames with its own (epoch) draw; resumable like any dataset."""
    from prjax.data.pipeline import Mixed

    m = Mixed(Toy(12), Toy(5), 0.4)                    # 12 primary + 8 extra = 40 % extra
    assert (len(m), m.n_extra, m.passes) == (20, 8, 2)
    assert [m.get(i, 3)["name"] for i in (0, 11, 12, 16, 17, 19)] == ["t/0", "t/11", "t/0", "t/4", "t/0", "t/2"]
    assert [int(m.get(i, 3)["sparse"].max()) for i in (0, 12, 17)] == [3, 6, 7]     # pass k of epoch e: e * 2 + k
    with pytest.raises(IndexError):
        m.get(20)
    with pytest.raises(ValueError, match="mix_fraction"):
        Mixed(Toy(3), Toy(3), 1.0)
    it = BatchIterator(m, 4, seed=1, num_workers=1)
    first = [_ids(next(it)) for _ in range(7)]
    state = it.state()
    nxt = _ids(next(it))
    it.close()
    it2 = BatchIterator(m, 4, seed=1, num_workers=1)
    it2.restore(state)
    assert _ids(next(it2)) == nxt and len(first) == 7
    it2.close()


def test_a_mixed_share_smaller_than_the_folder_trains_on_all_of_its_frames():
    """Fewer extra samples per epoch than extra frames: the epochs go on through the folder where the last one
    stopped, each frame with a new draw on each visit, not the first n_extra frames forever."""
    from prjax.data.pipeline import Mixed

    m = Mixed(Toy(6), Toy(7), 0.4)                     # 6 primary + 4 extra per epoch, 7 extra frames
    assert (len(m), m.n_extra) == (10, 4)
    seen = [(m.get(6 + j, e)["name"], int(m.get(6 + j, e)["sparse"].max())) for e in range(4) for j in range(4)]
    names = [n for n, _ in seen]
    assert names[:7] == [f"t/{i}" for i in range(7)] and names[7:14] == names[:7]     # one cycle after another
    assert [d for _, d in seen[:7]] == [0] * 7 and [d for _, d in seen[7:14]] == [1] * 7  # each cycle drawn anew
    assert m.get(6 + 2, 1)["name"] == "t/6"            # epoch 1 starts at frame 4: 1 * 4 + 2 = 6


def test_mixed_training_config_reads_the_real_folder(tmp_path):
    from test_folder import _recording

    _recording(tmp_path, n=6, h=48, w=72)
    c = base_config()
    c.data.update_from_flattened_dict({"dataset": "synthetic", "height": 32, "width": 48, "train_size": 9,
                                       "mix_path": str(tmp_path), "mix_frames": ("00000-00003",),
                                       "mix_fraction": 0.25, "sparse_density_range": (0.01, 0.05)})
    ds = make_dataset(c.data, "train", 0)
    assert len(ds) == 12 and ds.get(11)["name"] == "00002" and ds.get(11)["rgb"].shape == (32, 48, 3)
    s = ds.get(10)
    on = s["sparse"] > 0
    assert on.any() and np.array_equal(s["sparse"][on], s["gt"][on])
    assert make_dataset(c.data, "val", 0).get(0)["name"].startswith("synthetic/")   # validation: the primary's
    c.data.mix_path = ""
    with pytest.raises(ValueError, match="mix_path"):
        make_dataset(c.data, "train", 0)


def test_the_unit_warning_names_the_option_of_the_command(tmp_path, capsys):
    """Issue 30: millimetre PNGs read with 256 get the flag the command takes: train --config.data.depth_scale=1000
    (the mixed folder: --config.data.mix_depth_scale=1000), evaluate / robustness --depth_scale 1000."""
    from test_folder import _recording

    _recording(tmp_path)
    c = base_config()
    c.data.update_from_flattened_dict({"dataset": "folder", "path": str(tmp_path), "depth_scale": 256.0,
                                       "sparse": "uniform", "height": 0, "width": 0})
    make_dataset(c.data, "val", 0)
    err = capsys.readouterr().err
    assert "read with --config.data.depth_scale=256" in err and "pass --config.data.depth_scale=1000 " in err
    assert "--depth_scale 1000" not in err
    make_dataset(c.data, "val", 0, scale_flag="--depth_scale")
    assert "pass --depth_scale 1000 " in capsys.readouterr().err
    c.data.update_from_flattened_dict({"dataset": "synthetic", "height": 32, "width": 48, "train_size": 9,
                                       "mix_path": str(tmp_path), "mix_fraction": 0.25, "mix_depth_scale": 256.0,
                                       "sparse_density_range": (0.01, 0.05)})
    make_dataset(c.data, "train", 0)
    err = capsys.readouterr().err
    assert "pass --config.data.mix_depth_scale=1000 " in err and "--config.data.depth_scale" not in err
