"""Residual-branch diagnostics of a checkpoint on its synthetic validation frames (pretrained/RESEARCH.md).

    python pretrained/experiments/residual_diag.py WORKDIR

For BatchNorm in eval mode and in train mode (batch statistics): L_R, |r_gt - r|, the fraction of
pixels whose residual is saturated (|r| > 0.45 of the tanh's 0.5), the plane accuracy, the mean
confidence and the correlation of the predicted residual with r_gt (where the plane is right) and
with r* = (gt - planes-only depth) / d_step, the residual the read-out needs.
"""
import sys, numpy as np, jax, jax.numpy as jnp
import prjax
from prjax.checkpoint import load_checkpoint
from prjax.data import pipeline
from prjax import pr
prjax.enable_compilation_cache()
ck = load_checkpoint(sys.argv[1], None, "latest")
cfg = ck.config; mc = cfg.model
ds = pipeline.make_dataset(cfg.data, "val", cfg.seed)
batch = pipeline.stack_samples([ds.get(i) for i in range(min(8, len(ds)))])
rgb, sp, gt = (jnp.asarray(batch[k]) for k in ("rgb", "sparse", "gt"))
planes = pr.make_planes(sp, int(mc.num_planes), mc.plane_setup, float(mc.min_depth), float(mc.max_depth))
p_gt, r_gt = pr.encode(gt, planes)
valid = np.asarray(gt > 0)[..., 0]
for mode in (False, True):
    if mode:
        o, _ = ck.model.apply(ck.variables, rgb, sp, planes, train=True, mutable=["batch_stats"])
    else:
        o = ck.model.apply(ck.variables, rgb, sp, planes, train=False)
    r = np.asarray(o["residual"])[..., 0][valid]; rg = np.asarray(r_gt)[..., 0][valid]
    ph = np.asarray(o["plane_index"])[..., 0][valid]; pg = np.asarray(p_gt)[..., 0][valid]
    c = np.asarray(o["confidence"])[..., 0][valid]
    ok = ph == pg
    pe = np.sum(np.asarray(o["probabilities"]) * np.asarray(planes)[:, None, None, :], -1)[valid]
    step = np.asarray(pr.d_step(o["plane_index"], o["residual"], planes))[..., 0][valid]
    g = np.asarray(gt)[..., 0][valid]
    r_star = (g - pe) / step     # the residual that would make the soft read-out exact
    print(f"train_mode={mode}: L_R(c-weighted)={np.mean(c*np.abs(rg-r)):.3f} |r_gt-r|={np.mean(np.abs(rg-r)):.3f} "
          f"|r_gt|={np.mean(np.abs(rg)):.3f} sat(|r|>0.45)={np.mean(np.abs(r)>0.45):.3f} acc(p)={ok.mean():.3f} "
          f"mean conf={c.mean():.3f} corr(r,r_gt|p ok)={np.corrcoef(r[ok], rg[ok])[0,1]:.3f} "
          f"corr(r,r*)={np.corrcoef(r, np.clip(r_star,-0.5,0.5))[0,1]:.3f} |r*|>0.5 frac={np.mean(np.abs(r_star)>0.5):.3f} "
          f"mean|r|={np.mean(np.abs(r)):.3f}")
