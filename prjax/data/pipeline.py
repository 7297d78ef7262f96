"""Dataset construction from ``config.data`` and the batching iterator.

``make_dataset(data_config, split, seed)`` builds the source named by
``data_config.dataset`` (synthetic | nyu | kitti | folder).

``BatchIterator`` turns a dataset (``len``, ``get(index, epoch)``) into Batch
dicts (see :mod:`prjax.data`) with background prefetch::

    it = BatchIterator(ds, batch_size=8, seed=0, shuffle=True, drop_last=True,
                       prefetch=2, num_workers=2)
    it.restore(saved_state)          # optional: continue a run exactly
    for batch in it:                 # infinite by default (num_epochs=None)
        step(batch)
        state = it.state()           # {"epoch": e, "position": p}: save with the checkpoint
        if done: break
    it.close()                       # or use ``with BatchIterator(...) as it:``

* Order: epoch ``e`` visits ``permutation(SeedSequence([seed, e]))`` of the
  indices (identity when ``shuffle=False``); samples are produced with
  ``dataset.get(index, epoch=e)``, so augmentation and sparse draws are seeded
  by (dataset seed, index, epoch) and do not depend on threads or timing.
* Sharding (multi-process): shard ``k`` of ``n`` takes ``perm[k::n]`` of every
  epoch's permutation - disjoint, covering, deterministic.  With ``drop_last``
  every shard gets the same number of batches (``(len // n) // batch_size``), so
  the processes stay in step; ``batch_size`` is the per-process batch.
* ``state()`` is the position of the *next* batch: epoch and number of batches
  already consumed in it (``{"epoch": e + 1, "position": 0}`` after the last one).
  ``restore(state)`` continues exactly: the batches after a restore equal the
  uninterrupted ones.
* ``num_epochs=1, shuffle=False, drop_last=False`` is one evaluation pass
  (iteration stops after it); ``epoch_batches(epoch)`` yields one epoch
  synchronously (no threads).
* Sample production runs in ``num_workers`` threads, feeding a bounded queue of
  ``prefetch`` ready batches; errors in a worker (e.g. a :class:`DataError`
  naming a bad file) are re-raised in the consumer.  ``close()`` stops and joins
  every thread; it is also called by ``__exit__`` and ``__del__``.
"""
from __future__ import annotations

import concurrent.futures as cf
import pathlib
import queue
import threading
import warnings
from collections import deque

import numpy as np

from prjax.baselines import flat_weight, linear_fill, spread_feature
from prjax.data import BATCH_KEYS, OPTIONAL_KEYS
from prjax.data.folder import FolderDataset, check_one_size
from prjax.data.kitti import KITTIDataset
from prjax.data.nyu import NYUDataset
from prjax.data.sparse import holdout_draw
from prjax.data.street import StreetDataset
from prjax.data.synthetic import SyntheticDataset
from prjax.errors import DataError, PRJaxWarning, UsageError
from prjax.paths import absolute

_SENTINEL_END = "end"
_SENTINEL_ERR = "error"


# ----------------------------------------------------------------------------- datasets

def _augmentation(c, is_train: bool) -> dict:
    return dict(augment=bool(c.get("augment", True)) and is_train,
                aug_scale=bool(c.get("aug_scale", True)), aug_rotate=bool(c.get("aug_rotate", True)),
                aug_color=bool(c.get("aug_color", True)), aug_flip=bool(c.get("aug_flip", True)))


def _synthetic(c, split: str, seed: int):
    if split not in ("train", "val"):
        raise ValueError(f"synthetic data has splits 'train' and 'val', got {split!r}")
    sparse = c.sparse
    if sparse == "given":  # nothing is on disk: the natural sensor of the scene
        sparse = "lidar" if c.scene == "outdoor" else "uniform"
    size = int(c.train_size) if split == "train" else int(c.val_size)
    cameras = tuple(c.get("street_cameras", ()))
    if cameras:
        if c.scene != "outdoor":
            raise DataError(f"data.street_cameras={cameras} renders street scenes: it needs data.scene='outdoor'")
        return StreetDataset(size, int(c.height), int(c.width), seed=seed, split=split, cameras=cameras,
                             appearance=bool(c.get("appearance_aug", False)),
                             rgb_dropout=float(c.get("rgb_dropout", 0.0)))
    return SyntheticDataset(scene=c.scene, size=size, height=int(c.height), width=int(c.width), seed=seed,
                            split=split, sparse=sparse, num_sparse=int(c.num_sparse),
                            density_range=tuple(c.get("sparse_density_range", (0.0, 0.0))),
                            patterns=tuple(c.get("sparse_patterns", ("uniform",))),
                            sensor=bool(c.get("sensor_effects", False)),
                            appearance=bool(c.get("appearance_aug", False)), clutter=bool(c.get("clutter", False)),
                            rgb_dropout=float(c.get("rgb_dropout", 0.0)),
                            zoom_range=tuple(c.get("zoom_range", (1.0, 1.0))),
                            eval_pattern=c.get("eval_pattern", "uniform"))


def _nyu(c, split: str, seed: int):
    cap = 0 if split == "train" else int(c.get("val_size", 0))
    return NYUDataset(_root(c), split=split, height=int(c.height), width=int(c.width), seed=seed,
                      num_sparse=int(c.num_sparse), max_samples=cap, **_augmentation(c, split == "train"))


def _kitti(c, split: str, seed: int):
    is_train = split == "train"
    root = _root(c)
    ksplit = split
    if split == "val":
        ksplit = "selval" if (root / "depth_selection" / "val_selection_cropped").is_dir() else "val"
    aug = _augmentation(c, is_train)
    return KITTIDataset(root, split=ksplit, height=int(c.height) if is_train else 352, width=int(c.width),
                        seed=seed, max_samples=0 if is_train else int(c.get("val_size", 0)),
                        augment=aug["augment"], aug_color=aug["aug_color"], aug_flip=aug["aug_flip"])


def _folder(c, split: str, seed: int):
    """The folder's split; a training split learns from its scans when ``data.holdout_fraction`` > 0
    (:func:`_scan_targets`)."""
    return _scan_targets(_folder_frames(c, split, seed), c, "holdout_fraction", split, seed)


def _folder_frames(c, split: str, seed: int) -> FolderDataset:
    train = split == "train"
    train_frames, val_frames = tuple(c.get("train_frames", ())), tuple(c.get("val_frames", ()))
    mine, other = (train_frames, val_frames) if train else (val_frames, train_frames)
    frames, exclude = (mine, ()) if mine else ((), other)      # a split not named: the other one's complement
    aug = _augmentation(c, train)
    return FolderDataset(_root(c), depth_scale=float(c.get("depth_scale", 256.0)), height=int(c.height) or None,
                         width=int(c.width) or None, max_samples=0 if train else int(c.get("val_size", 0)),
                         frames=frames, exclude=exclude, train=train, seed=seed, sparse=c.sparse,
                         num_sparse=int(c.num_sparse), density_range=tuple(c.get("sparse_density_range", (0.0, 0.0))),
                         patterns=tuple(c.get("sparse_patterns", ("uniform",))),
                         eval_pattern=c.get("eval_pattern", "uniform"), long_side=int(c.get("resize_long_side", 0)),
                         augment=aug["augment"], aug_scale=aug["aug_scale"], aug_rotate=aug["aug_rotate"],
                         aug_flip=aug["aug_flip"], aug_color=aug["aug_color"],
                         zoom_range=tuple(c.get("zoom_range", (1.0, 1.0))),
                         appearance=bool(c.get("appearance_aug", False)),
                         scale_flag=c.get("scale_flag", "--config.data.depth_scale"))


def _scan_targets(ds: FolderDataset, c, field: str, split: str, seed: int):
    """Learning from scans alone (data config ``c``'s ``<field>`` = F > 0): every training sample of ``ds`` holds
    out a seeded F of its sparse points as its target, drawn per (seed, frame, epoch) after the crop and flip
    (:class:`Holdout`, ``per_epoch``; ``c.holdout_pattern``: points or bands of rows); the target replaces gt/
    where the folder has one. Without gt/ and
    without a fraction a training split has no target: one DataError line naming the setting. Validation
    splits are returned as they are (a training run wraps them: :func:`validation_targets`)."""
    if split != "train":
        return ds
    fraction = float(c.get(field, 0.0))
    if fraction > 0:
        return Holdout(ds, fraction, seed, per_epoch=True, field=f"data.{field}",
                       pattern=str(c.get("holdout_pattern", "points")))
    if not ds.has_gt:
        raise DataError(f"folder {ds.root} has no gt/ to train on: learn from its scans with "
                        f"--config.data.{field}=0.2 (a seeded 20% of each frame's points held out as its target)")
    return ds


def validation_split(data_config, seed: int):
    """The validation split of a training run: ``make_dataset``'s "val" split, of whole frames with
    ``data.val_whole_frames`` (a folder: every frame one size, else a DataError; evaluate.py scores the same
    frames), its targets as :func:`validation_targets` gives them."""
    whole = bool(data_config.get("val_whole_frames", False))
    c = _Fields({**_plain(data_config), "height": 0, "width": 0}) if whole else data_config
    val_ds = make_dataset(c, "val", seed)
    if whole:
        check_one_size(val_ds.frames, val_ds.image_sizes, "data.val_whole_frames")
    return validation_targets(data_config, val_ds)


def validation_targets(data_config, val_ds):
    """The validation split of a training run: a folder without gt/ learnt from its scans
    (``data.holdout_fraction`` > 0) is scored by the protocol of ``--holdout``, :class:`Holdout` with that
    fraction and its evaluation seed: the points ``evaluate.py --holdout`` scores, whatever the run's seed;
    anything else as it is."""
    fraction = float(data_config.get("holdout_fraction", 0.0))
    if fraction > 0 and not getattr(val_ds, "has_gt", True):
        return Holdout(val_ds, fraction, field="data.holdout_fraction")
    return val_ds


def _root(c) -> pathlib.Path:
    if not c.path:
        raise DataError(f"config.data.path must name the {c.dataset} dataset root")
    return absolute(c.path)


# The dataset registry: config.data.dataset -> builder(data_config, split, seed).
DATASETS = {"synthetic": _synthetic, "nyu": _nyu, "kitti": _kitti, "folder": _folder}


def make_dataset(data_config, split: str, seed: int, scale_flag: str | None = None):
    """The dataset named by ``data_config.dataset`` for ``split`` ("train" | "val").

    ``scale_flag``: the option that sets ``data.depth_scale`` on the calling command, named by the unit checks of
    folder data (default ``--config.data.depth_scale``, train's; evaluate: ``--depth_scale``; the mixed folder:
    ``--config.data.mix_depth_scale``).

    synthetic: ``SyntheticDataset(scene, train_size | val_size, height, width, seed, split,
               sparse, num_sparse)``; both splits use (height, width); ``sparse="given"``
               means the scene's own sensor (lidar outdoors, uniform indoors).
    nyu:       ``NYUDataset(path, split, height, width, num_sparse, ...)``, augmentation from
               ``augment`` and ``aug_*`` (train only); always uniform sparse draws (``num_sparse`` points).
    kitti:     train: ``path/data_depth_velodyne/train`` bottom crops of (height, width);
               val: the selected validation set ``path/depth_selection/val_selection_cropped``
               when present, else ``data_depth_velodyne/val``, at the eval crop
               352 x width.  ``split`` may also be "selval" | "lidar" explicitly.  The sparse
               input is always read from disk (velodyne_raw); flip and colour jitter only.
    folder:    ``FolderDataset(path, depth_scale, height, width, ...)``: the split by name
               (``train_frames`` / ``val_frames``; a split left empty is the frames not in the
               other one), sparse input read (``sparse="given"`` and a sparse/ folder) or
               drawn from gt/ (``num_sparse``, ``sparse_density_range``, ``sparse_patterns``,
               ``eval_pattern``), ``resize_long_side``, augmentation (train: random window of
               height x width; val: centre crop when height/width are set and the frames are larger).
               ``holdout_fraction`` > 0: the training samples hold out that share of their points as
               their target (learning from scans alone, :func:`_scan_targets`); a folder without gt/
               cannot train without it (DataError).
    ``val_size`` > 0 caps the number of validation frames for the file-based sources.
    """
    name = data_config.dataset
    if name not in DATASETS:
        raise DataError(f"unknown config.data.dataset {name!r}: expected one of {tuple(DATASETS)}")
    c = data_config
    if scale_flag is not None and name == "folder":
        c = _Fields({**_plain(data_config), "scale_flag": scale_flag})
    ds = DATASETS[name](c, split, seed)
    fraction = float(data_config.get("mix_fraction", 0.0))
    if split == "train" and fraction > 0:
        ds = Mixed(ds, _mix_folder(data_config, seed), fraction)
    return ds


def _mix_folder(c, seed: int):
    """The training frames of ``data.mix_path`` (a folder of real frames, prjax/data/folder.py) at the size and
    with the sparse draws and augmentation of the primary training data; a folder of scans without gt/ is
    learnt from with ``data.mix_holdout_fraction`` > 0 (:func:`_scan_targets`)."""
    if not c.get("mix_path"):
        raise DataError("data.mix_fraction > 0 needs data.mix_path, a folder of RGB-D frames to mix in")
    m = _plain(c)
    m.update(dataset="folder", path=c.mix_path, depth_scale=float(c.get("mix_depth_scale", 1000.0)),
             train_frames=tuple(c.get("mix_frames", ())), val_frames=(),
             resize_long_side=int(c.get("mix_resize_long_side", 0)), scale_flag="--config.data.mix_depth_scale",
             appearance_aug=False)    # real frames mixed in keep their camera (appearance_aug: the primary data's)
    return _scan_targets(_folder_frames(_Fields(m), "train", seed), c, "mix_holdout_fraction", "train", seed)


def _plain(c) -> dict:
    return dict(c.to_dict() if hasattr(c, "to_dict") else c)


class _Fields(dict):
    """A plain dict read like a data config (``c.x`` and ``c.get``)."""

    __getattr__ = dict.__getitem__


class Mixed:
    """Training samples from two datasets in one epoch (``data.mix_*``: synthetic scenes plus a user's real
    frames): ``len(primary)`` samples of ``primary`` followed by enough of ``extra`` to make them a share
    ``fraction`` of the epoch; ``extra`` is cycled, and its k-th pass in epoch e is drawn as its epoch
    ``e * passes + k`` (new sparse draws and augmentation each pass). A share smaller than ``extra`` (fewer
    extra samples per epoch than it has frames) goes on where the last epoch stopped: the j-th extra sample of
    epoch e is the ``e * n_extra + j``-th of one endless cycle of ``extra``, so every frame is trained on, not
    only the first ``n_extra``. Deterministic in (index, epoch), so the iterator's shuffle, resume and sharding
    work unchanged. Samples must have one size (a batch mixes both)."""

    def __init__(self, primary, extra, fraction: float):
        if not 0.0 < float(fraction) < 1.0:
            raise DataError(f"data.mix_fraction must be in (0, 1), got {fraction}")
        self.primary, self.extra = primary, extra
        self.n_primary = len(primary)
        self.n_extra = max(1, int(round(self.n_primary * fraction / (1.0 - fraction))))
        self.passes = -(-self.n_extra // len(extra))

    def __len__(self) -> int:
        return self.n_primary + self.n_extra

    def get(self, index: int, epoch: int = 0) -> dict:
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} mixed samples")
        if index < self.n_primary:
            return self.primary.get(index, epoch)
        j = index - self.n_primary
        if self.n_extra < len(self.extra):          # a part of extra per epoch: the cycle goes on across epochs
            k, i = divmod(epoch * self.n_extra + j, len(self.extra))
            return self.extra.get(i, k)
        k, i = divmod(j, len(self.extra))
        return self.extra.get(i, epoch * self.passes + k)


def layers(ds):
    """``ds`` and the datasets it wraps (the wrappers of this module: LinearPrior, Holdout, Mixed's primary)."""
    while ds is not None:
        yield ds
        ds = getattr(ds, "dataset", None) or getattr(ds, "primary", None)


def shared_frames(a, b) -> int:
    """How many frames of folder dataset ``a`` are also frames of ``b`` (0 for other sources); the wrappers
    of this module (LinearPrior, Holdout, Mixed) are looked through."""
    def files(ds):
        folder = next((x for x in layers(ds) if isinstance(x, FolderDataset)), None)
        return set() if folder is None else {f[0] for f in folder.frames}
    return len(files(a) & files(b))


class LinearPrior:
    """A dataset whose samples also carry ``prior``: the Delaunay linear interpolation of their sparse points
    (:func:`prjax.baselines.linear_fill`; zeros without points), what ``model.prior_fill="linear"`` feeds the
    prior branch. Computed here on the host, in the data threads, as :func:`prjax.readout.inference_fn` does
    at inference, so training sees what inference sees. ``flat_spread`` > 0 (``loss.flat_spread``): they also
    carry ``flat_weight``, :func:`prjax.baselines.flat_weight` of their points (ones without points), the
    pull to the prior on flat triangles that the training loss applies to the depth. ``spread``
    (``model.gate_spread``): they also carry ``spread``, :func:`prjax.baselines.spread_feature` of their points
    (ones without points), the gate's input."""

    def __init__(self, dataset, flat_spread: float = 0.0, spread: bool = False):
        self.dataset = dataset
        self.flat_spread = float(flat_spread)
        self.spread = bool(spread)

    def __len__(self) -> int:
        return len(self.dataset)

    def get(self, index: int, epoch: int = 0) -> dict:
        s = dict(self.dataset.get(index, epoch))
        sp = s["sparse"]
        has = bool((sp > 0).any())
        s["prior"] = linear_fill(sp).reshape(sp.shape).astype(np.float32) if has else np.zeros_like(sp)
        if self.flat_spread:
            s["flat_weight"] = (flat_weight(sp, self.flat_spread).reshape(sp.shape) if has
                                else np.ones_like(sp, np.float32))
        if self.spread:
            s["spread"] = spread_feature(sp).reshape(sp.shape) if has else np.ones_like(sp, np.float32)
        return s


class Holdout:
    """A dataset whose targets are held-out points: a seeded fraction F of each frame's valid sparse points
    becomes its ground truth and leaves its input (:func:`prjax.data.sparse.holdout_split`), for sparse data
    without ground truth. It applies to the samples as ``dataset`` gives them (after their crop and flip).

    Evaluation (``--holdout F``, and the validation of a run trained on scans alone): the draw depends on
    (seed, frame index) only, with the default seed ``EVAL_SEED``: the same points in every evaluation, for
    every checkpoint (whatever seed it was trained with). ``per_epoch`` (training,
    ``data.holdout_fraction``): on (seed, frame index, epoch), a new draw every epoch that a resumed run
    repeats. ``field`` names the setting in the range error. ``pattern`` (training, ``data.holdout_pattern``):
    ``points`` (the evaluation protocol), ``rows`` (whole bands of image rows, so the targets lie between the
    input's scan lines: :func:`prjax.data.sparse.holdout_rows_split`) or ``mixed`` (per sample)."""

    TAG = 0x401D
    EVAL_SEED = 0

    def __init__(self, dataset, fraction: float, seed: int = EVAL_SEED, *, per_epoch: bool = False,
                 field: str = "--holdout", pattern: str = "points"):
        if not 0.0 < float(fraction) < 1.0:
            raise UsageError(f"{field} must be a fraction in (0, 1), got {fraction}")
        self.dataset, self.fraction, self.seed, self.per_epoch = dataset, float(fraction), int(seed), bool(per_epoch)
        self.pattern = str(pattern)

    def __len__(self) -> int:
        return len(self.dataset)

    def get(self, index: int, epoch: int = 0) -> dict:
        return self.apply(self.dataset.get(index, epoch), index, epoch)

    def apply(self, sample: dict, index: int, epoch: int = 0) -> dict:
        """``sample`` (frame ``index`` in ``epoch``) with the held-out points as its ground truth and the rest as
        its input."""
        words = [self.seed, self.TAG, int(index)] + ([int(epoch)] if self.per_epoch else [])
        rng = np.random.default_rng(np.random.SeedSequence(words))
        s = dict(sample)
        if self.per_epoch and not np.any(np.asarray(s["sparse"]) > 0):      # said once per frame (same text)
            warnings.warn(f"training frame {s.get('name', index)} has no sparse point (> 0) in its sample: no input "
                          "and no held-out target, it counts for nothing (a frame without points can be left out of "
                          "data.train_frames)", PRJaxWarning, stacklevel=2)
        s["sparse"], s["gt"] = holdout_draw(s["sparse"], self.fraction, rng, self.pattern)
        return s


def pad_batch(batch: dict | None, rows: int, image_shape, optional: tuple | None = None) -> tuple[dict, int]:
    """``rgb``/``sparse``/``gt`` and the ``optional`` keys of :data:`OPTIONAL_KEYS` (one channel each; None:
    those the batch has; a model's: :func:`prjax.readout.host_inputs`) of a host batch padded to ``rows`` with
    empty frames (gt = 0, so they count for no metric; sparse = 0) -> (padded batch, number of real rows).
    ``None`` = no rows."""
    h, w = image_shape
    n = 0 if batch is None else len(batch["rgb"])
    out = {}
    if optional is None:
        optional = () if batch is None else tuple(k for k in OPTIONAL_KEYS if k in batch)
    keys = (("rgb", 3), ("sparse", 1), ("gt", 1)) + tuple((k, 1) for k in optional)
    for k, c in keys:
        v = np.zeros((0, h, w, c), np.float32) if n == 0 else np.asarray(batch[k], np.float32)
        if n < rows:
            v = np.concatenate([v, np.zeros((rows - n, h, w, c), np.float32)])
        out[k] = v
    return out, n


# ----------------------------------------------------------------------------- batching

def stack_samples(samples: list[dict]) -> dict:
    """Stack Sample dicts into a Batch (float32 arrays for BATCH_KEYS, ``name`` a list)."""
    first = samples[0]
    for s in samples[1:]:
        for k in BATCH_KEYS:
            if s[k].shape != first[k].shape:
                raise DataError(
                    f"cannot batch frames of different sizes: {first['name']} has {k} {first[k].shape}, "
                    f"{s['name']} has {s[k].shape}; crop them to one size (data.height / data.width) "
                    f"or use batch_size=1")
    keys = BATCH_KEYS + tuple(k for k in OPTIONAL_KEYS if k in first)
    batch = {k: np.stack([s[k] for s in samples]).astype(np.float32, copy=False) for k in keys}
    batch["name"] = [s["name"] for s in samples]
    return batch


class _Plan:
    """The batch order (no reference to the iterator, so that the producer thread does
    not keep an abandoned iterator alive)."""

    def __init__(self, n, batch_size, seed, shuffle, drop_last, shard_index, shard_count, steps_per_epoch,
                 num_epochs):
        self.n, self.batch_size, self.seed, self.shuffle, self.drop_last = n, batch_size, seed, shuffle, drop_last
        self.shard_index, self.shard_count = shard_index, shard_count
        self.steps_per_epoch, self.num_epochs = steps_per_epoch, num_epochs

    def epoch_indices(self, epoch: int) -> np.ndarray:
        n = self.n
        if self.shuffle:
            perm = np.random.default_rng(np.random.SeedSequence([self.seed, int(epoch)])).permutation(n)
        else:
            perm = np.arange(n)
        if self.drop_last:
            perm = perm[: (n // self.shard_count) * self.shard_count]
        mine = perm[self.shard_index::self.shard_count]
        if self.drop_last:
            mine = mine[: self.steps_per_epoch * self.batch_size]
        return mine

    def schedule(self, epoch: int, position: int, one_epoch: bool = False):
        """(epoch, position, indices) of every batch from (epoch, position) on."""
        b = self.batch_size
        while self.num_epochs is None or epoch < self.num_epochs or one_epoch:
            idx = self.epoch_indices(epoch)
            for p in range(position, self.steps_per_epoch):
                yield epoch, p, idx[p * b:(p + 1) * b]
            if one_epoch:
                return
            epoch, position = epoch + 1, 0


def _put(q, stop, item) -> bool:
    while not stop.is_set():
        try:
            q.put(item, timeout=0.1)
            return True
        except queue.Full:
            continue
    return False


def _emit(q, stop, plan, item) -> bool:
    e, p, futs = item
    batch = stack_samples([f.result() for f in futs])
    nxt = (e, p + 1) if p + 1 < plan.steps_per_epoch else (e + 1, 0)
    return _put(q, stop, (nxt, batch))


def _produce(plan, get, pool, q, stop, epoch, position):
    """Producer thread: submits the samples of the next batches to the worker pool (one
    batch ahead of the one being assembled) and puts finished batches on ``q``."""
    pending = deque()
    try:
        for e, p, idx in plan.schedule(epoch, position):
            if stop.is_set():
                return
            pending.append((e, p, [pool.submit(get, int(i), e) for i in idx]))
            while len(pending) > 1:
                if not _emit(q, stop, plan, pending.popleft()):
                    return
        while pending:
            if not _emit(q, stop, plan, pending.popleft()):
                return
        _put(q, stop, (_SENTINEL_END, None))
    except BaseException as err:  # noqa: BLE001 - forwarded to the consumer
        for _, _, futs in pending:
            for f in futs:
                f.cancel()
        _put(q, stop, (_SENTINEL_ERR, err))


class BatchIterator:
    """Batches of a dataset with background prefetch, per-epoch shuffling, sharding and
    exact resume (see the module docstring)."""

    def __init__(self, dataset, batch_size: int, *, seed: int = 0, shuffle: bool = True, drop_last: bool = True,
                 prefetch: int = 2, num_workers: int = 1, shard_index: int = 0, shard_count: int = 1,
                 num_epochs: int | None = None):
        if batch_size <= 0:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        if not 0 <= shard_index < shard_count:
            raise ValueError(f"need 0 <= shard_index < shard_count, got {shard_index}, {shard_count}")
        self.dataset = dataset
        self.batch_size = int(batch_size)
        self.seed, self.shuffle, self.drop_last = int(seed), bool(shuffle), bool(drop_last)
        self.prefetch = max(1, int(prefetch))
        self.num_workers = max(1, int(num_workers))
        self.shard_index, self.shard_count = int(shard_index), int(shard_count)
        self.num_epochs = num_epochs
        n = len(dataset)
        per_shard = n // self.shard_count if drop_last else -(-(n - self.shard_index) // self.shard_count)
        self.steps_per_epoch = per_shard // self.batch_size if drop_last else -(-per_shard // self.batch_size)
        if self.steps_per_epoch <= 0:
            raise DataError(f"dataset of {n} samples gives no batch of {batch_size} "
                            f"(shard {shard_index}/{shard_count}, drop_last={drop_last})")
        self._plan = _Plan(n, self.batch_size, self.seed, self.shuffle, self.drop_last, self.shard_index,
                           self.shard_count, self.steps_per_epoch, num_epochs)
        self._epoch, self._position = 0, 0
        self._thread = None
        self._stop = None
        self._queue = None
        self._pool = None

    # ---- schedule
    def epoch_indices(self, epoch: int) -> np.ndarray:
        """This shard's sample indices of ``epoch``, in order (whole batches if drop_last)."""
        return self._plan.epoch_indices(epoch)

    def epoch_batches(self, epoch: int = 0):
        """Every batch of one epoch, produced synchronously in this thread (no prefetch)."""
        for _, _, idx in self._plan.schedule(epoch, 0, one_epoch=True):
            yield stack_samples([self.dataset.get(int(i), epoch) for i in idx])

    # ---- state
    def state(self) -> dict:
        """{"epoch", "position"} of the next batch (json-able)."""
        return {"epoch": int(self._epoch), "position": int(self._position)}

    def restore(self, state: dict) -> None:
        """Continue from a ``state()``: the next batch is the one that followed it."""
        self.close()
        epoch, position = int(state["epoch"]), int(state["position"])
        if position < 0 or epoch < 0:
            raise ValueError(f"bad iterator state {state}")
        epoch += position // self.steps_per_epoch
        position %= self.steps_per_epoch
        self._epoch, self._position = epoch, position

    # ---- threads
    def _start(self):
        self._stop = threading.Event()
        self._queue = queue.Queue(maxsize=self.prefetch)
        self._pool = cf.ThreadPoolExecutor(max_workers=self.num_workers, thread_name_prefix="prjax-data")
        self._thread = threading.Thread(
            target=_produce, args=(self._plan, self.dataset.get, self._pool, self._queue, self._stop,
                                   self._epoch, self._position), name="prjax-batches", daemon=True)
        self._thread.start()

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        if self.num_epochs is not None and self._epoch >= self.num_epochs:
            self.close()
            raise StopIteration
        if self._thread is None:
            self._start()
        tag, payload = self._queue.get()
        if tag == _SENTINEL_END:
            self.close()
            raise StopIteration
        if tag == _SENTINEL_ERR:
            self.close()
            raise payload
        self._epoch, self._position = tag
        return payload

    def close(self) -> None:
        """Stop the producer and the worker threads (idempotent)."""
        if self._thread is None:
            return
        self._stop.set()
        try:
            while True:
                self._queue.get_nowait()
        except queue.Empty:
            pass
        if self._thread.ident is not None:          # started (a signal can land inside Thread.start)
            self._thread.join(timeout=30)
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._thread = None
        self._pool = None
        self._queue = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
