"""PR-Net (paper sec. 3.2-3.3) and the direct-regression baseline, Flax Linen, NHWC.

Architecture (the same layer sizes as the PyTorch yardstick in ../shared/bench):

    rgb (3)          -> conv3x3+BN+ReLU -> 48 ch  \
    plane mask (D)   -> conv3x3+BN+ReLU ->  8 ch   > concat, 64 ch, full resolution
    residual map (1) -> conv3x3+BN+ReLU ->  8 ch  /
    ResNet-18 encoder: 7x7/2 stem (64) [f0, 1/2], 3x3/2 max-pool, BasicBlocks [2,2,2,2]
                       64 [f1, 1/4], 128 [f2, 1/8], 256 [f3, 1/16], 512 [f4, 1/32]
    decoder P: 5 x (deconv 3x3/2 + BN + ReLU), widths 256,128,64,64,64; block k's output
               is summed with the encoder feature of the same size (f3, f2, f1, f0; none at
               full resolution), then conv3x3 -> D plane logits
    decoder R: the same blocks; block k's output is summed with decoder P's block-k output
               (before P's encoder skip: late fusion as in the reference), conv3x3 -> 1,
               r_pred = 0.5 tanh(.)  in [-0.5, 0.5]
    prior:     (``prior="pyramid"``, prjax's addition, prjax/prior.py) a dense push-pull interpolation
               of the sparse points in PR form (one-hot plane D, residual 1, support 1)
               -> conv3x3+BN+ReLU -> 8 ch, concatenated with the three inputs above (72 ch)
    guide:     conv3x3(3->32)+BN+ReLU, conv3x3(32->D)  on the RGB -> D-channel guide
    refined_logits = guided_filter(guide, logits, gf_radius, gf_eps)   (channel-wise, eq. 5)
    depth, probabilities, confidence, plane_index = depth.predict_depth(refined, r_pred, planes)

Any input size: rgb is edge-padded and the plane mask / residual map zero-padded
(bottom/right) to a multiple of 32, and every output is cropped back before the
guided filter and the depth read-out, so the filter's windows are clipped to the
real image and padding adds no fake measurement.

Precision: ``dtype`` is the compute dtype of every conv/BN (params always float32);
the heads are cast to float32 and the guided filter, softmax and depth run in float32.
``conv_impl`` (config.model.conv_impl) selects how the encoder's strided convs are computed:
"fast" (prjax.conv, default: ~0.9x train step time) or "xla" (nn.Conv); same function and parameters.

This module is the network, its loss and its forward pass; what inference does around it on the host
(prior fills, working size, the multi-size read-out, keeping measured points) is :mod:`prjax.readout`.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import flax.linen as nn
import jax.numpy as jnp

from prjax import depth as depth_lib
from prjax import guided_filter as gf_lib
from prjax import losses
from prjax import portable
from prjax import pr
from prjax import prior as prior_lib
from prjax.layers import ConvBNReLU, DeconvBNReLU, ResNet18Encoder, check_conv_impl, conv_init

OUTPUT_KEYS = ("depth", "logits", "refined_logits", "probabilities", "confidence", "plane_index", "residual",
               "plane_depth", "d_step")

STRIDE = 32                                   # total down-sampling of the encoder
DECODER_WIDTHS = (256, 128, 64, 64, 64)       # 1/16, 1/8, 1/4, 1/2, 1

PRIOR_LOGIT_SCALE = 6.0       # prior_skip: initial weight of the prior's plane in the logits (softmax ~0.98)
DEFAULT_CONV_IMPL = "fast"     # default of PRNet/RegressionNet and of configs without model.conv_impl (bench/RESULTS.md)

_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16, "float16": jnp.float16}


def _check_inputs(rgb, sparse, planes=None, num_planes=None):
    if rgb.ndim != 4 or rgb.shape[-1] != 3:
        raise ValueError(f"rgb must be (B,H,W,3), got {rgb.shape}")
    if sparse.shape != rgb.shape[:3] + (1,):
        raise ValueError(f"sparse must be (B,H,W,1) = {rgb.shape[:3] + (1,)}, got {sparse.shape}")
    if planes is not None:
        if planes.ndim != 2 or planes.shape[0] != rgb.shape[0]:
            raise ValueError(f"planes must be (B,D) with B = {rgb.shape[0]}, got {planes.shape}")
        if num_planes is not None and planes.shape[1] != num_planes:
            raise ValueError(f"planes has D = {planes.shape[1]} but the model has num_planes = {num_planes}")


def _pad_amount(n: int) -> int:
    return -n % STRIDE


def _pad(x, ph: int, pw: int, mode: str):
    if ph == 0 and pw == 0:
        return x
    if mode == "edge" and portable.enabled():
        return _edge_pad_concat(x, ph, pw)
    return jnp.pad(x, ((0, 0), (0, ph), (0, pw), (0, 0)), mode=mode)


def _edge_pad_concat(x, ph: int, pw: int):
    """Bottom/right edge padding as concatenations of the repeated last row / column (the export form,
    prjax/portable.py: ``jnp.pad(mode="edge")`` concatenates an empty top/left piece, whose ONNX Reshape to a
    shape with a 0 would mean "keep that dimension")."""
    if ph:
        x = jnp.concatenate([x, jnp.broadcast_to(x[:, -1:], (x.shape[0], ph) + x.shape[2:])], axis=1)
    if pw:
        x = jnp.concatenate([x, jnp.broadcast_to(x[:, :, -1:], x.shape[:2] + (pw, x.shape[3]))], axis=2)
    return x


def _conv(features: int, dtype, name: str, kernel: int = 3, use_bias: bool = True, zero_init: bool = False):
    p = kernel // 2
    return nn.Conv(features, (kernel, kernel), padding=((p, p), (p, p)), use_bias=use_bias, dtype=dtype,
                   param_dtype=jnp.float32, kernel_init=nn.initializers.zeros if zero_init else conv_init,
                   name=name)


def prepare_inputs(rgb, sparse, planes):
    """Network inputs padded (bottom/right) to a multiple of 32: (rgb, plane mask, residual map).

    The PR inputs are computed from the *unpadded* sparse depth and then zero-padded,
    so the padding carries no measurement; rgb is edge-padded (no artificial edge
    at the border for the first convolutions). All float32.
    """
    _check_inputs(rgb, sparse, planes)
    h, w = rgb.shape[1:3]
    ph, pw = _pad_amount(h), _pad_amount(w)
    plane_mask, residual_map = pr.sparse_to_inputs(sparse.astype(jnp.float32), planes.astype(jnp.float32))
    return (_pad(rgb.astype(jnp.float32), ph, pw, "edge"),
            _pad(plane_mask.astype(jnp.float32), ph, pw, "constant"),
            _pad(residual_map.astype(jnp.float32), ph, pw, "constant"))


def prior_inputs(sparse, planes, dense=None, with_depth: bool = False):
    """The dense prior of ``sparse`` (:func:`prjax.prior.pyramid_fill`) in PR form: one-hot plane (D),
    residual (1) and support (1) channels, (B, H, W, D + 2) float32 (a sample without points: zeros, support 1).
    ``dense`` (B, H, W, 1), if given, replaces the push-pull depth (``model.prior_fill="linear"``: the
    host's Delaunay interpolation, :func:`prjax.readout.prior_dense_for`); the support channel stays push-pull's.
    ``with_depth``: also return the prior's depth (B, H, W, 1)."""
    pushpull, support = prior_lib.pyramid_fill(sparse)
    dense = pushpull if dense is None else dense.astype(jnp.float32)
    mask, res = pr.sparse_to_inputs(dense, planes)
    x = jnp.concatenate([mask, res, support], axis=-1)
    return (x, dense) if with_depth else x


class Decoder(nn.Module):
    """Deconv blocks 1/32 -> 1; ``adds[k]`` (or None) is summed onto block k's output.

    Returns the list of the block outputs *before* the additions (for late fusion)
    and the final feature map *after* them.
    """
    widths: tuple = DECODER_WIDTHS
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x, adds, train: bool):
        raw = []
        for k, w in enumerate(self.widths):
            x = DeconvBNReLU(w, dtype=self.dtype, name=f"block{k}")(x, train)
            raw.append(x)
            if adds[k] is not None:
                x = x + adds[k]
        return raw, x


class PRNet(nn.Module):
    """PR-Net: plane classification (decoder P) + residual regression (decoder R)."""
    num_planes: int
    use_guided_filter: bool = True
    gf_radius: int = 4
    gf_eps: float = 1e-2
    dtype: Any = jnp.float32
    conv_impl: str = DEFAULT_CONV_IMPL  # strided convs: "xla" (nn.Conv) | "fast" (prjax.conv), see layers.py
    prior: str = "none"                 # "none" (the paper) | "pyramid" (prjax/prior.py)
    prior_skip: bool = False            # heads start from the prior: (filtered) logits + a * onehot(prior plane),
                                        # residual tanh(x + atanh(2 r_prior)) / 2, zero-initialised heads
    prior_gate: bool = False            # depth = prior + g (PR read-out - prior), g = sigmoid(head_g) per pixel,
                                        # head_g zero-initialised (g = 1/2): where to trust the read-out
    gate_spread: bool = False           # the gate also sees prior_spread (B, H, W, 1), the flatness of each pixel's
                                        # Delaunay triangle (prjax.baselines.spread_feature): a zero-initialised
                                        # head on [decoder R's features, an embedding of it] adds to head_g's logit

    @nn.compact
    def __call__(self, rgb, sparse, planes, train: bool, prior_dense=None, prior_spread=None):
        _check_inputs(rgb, sparse, planes, self.num_planes)
        b, h, w, _ = rgb.shape
        planes = planes.astype(jnp.float32)
        rgb_p, mask_p, res_p = prepare_inputs(rgb, sparse, planes)
        feats = [
            ConvBNReLU(48, dtype=self.dtype, name="rgb_in")(rgb_p, train),
            ConvBNReLU(8, dtype=self.dtype, name="plane_in")(mask_p, train),
            ConvBNReLU(8, dtype=self.dtype, name="residual_in")(res_p, train),
        ]
        if self.prior == "pyramid":
            prior_x, prior_depth = prior_inputs(sparse, planes, prior_dense, with_depth=True)
            feats.append(ConvBNReLU(8, dtype=self.dtype, name="prior_in")(
                _pad(prior_x, _pad_amount(h), _pad_amount(w), "constant"), train))
        x = jnp.concatenate(feats, axis=-1)
        f0, f1, f2, f3, f4 = ResNet18Encoder(dtype=self.dtype, conv_impl=self.conv_impl, name="encoder")(x, train)

        raw_p, feat_p = Decoder(dtype=self.dtype, name="decoder_p")(f4, (f3, f2, f1, f0, None), train)
        _, feat_r = Decoder(dtype=self.dtype, name="decoder_r")(f4, tuple(raw_p), train)

        skip = self.prior == "pyramid" and self.prior_skip
        logits = _conv(self.num_planes, self.dtype, "head_p", zero_init=skip)(feat_p).astype(jnp.float32)[:, :h, :w]
        r_x = _conv(1, self.dtype, "head_r", zero_init=skip)(feat_r).astype(jnp.float32)[:, :h, :w]

        if self.use_guided_filter:
            g = ConvBNReLU(32, dtype=self.dtype, name="guide_conv1")(rgb.astype(jnp.float32), train)
            guide = _conv(self.num_planes, self.dtype, "guide_conv2")(g).astype(jnp.float32)
            refined = gf_lib.guided_filter(guide, logits, self.gf_radius, self.gf_eps)
        else:
            refined = logits
        if skip:    # the network starts as the prior and learns corrections (prjax's option)
            scale = self.param("prior_logit_scale", nn.initializers.constant(PRIOR_LOGIT_SCALE), (1,), jnp.float32)
            prior_logits = scale * prior_x[..., :self.num_planes]
            logits, refined = logits + prior_logits, refined + prior_logits      # the filter refines the correction
            r_x = r_x + jnp.arctanh(jnp.clip(2.0 * prior_x[..., self.num_planes:self.num_planes + 1], -0.95, 0.95))
        r_pred = 0.5 * jnp.tanh(r_x)

        d = depth_lib.predict_depth(refined, r_pred, planes)
        out = dict(d, logits=logits, refined_logits=refined, residual=r_pred)
        if self.prior == "pyramid" and self.prior_gate:    # prjax's option: a per-pixel blend with the prior
            logit = _conv(1, self.dtype, "head_g", zero_init=True)(feat_r).astype(jnp.float32)
            if self.gate_spread:
                if prior_spread is None:
                    raise ValueError("model.gate_spread: the network needs prior_spread, the flatness of the "
                                     "points' triangles (prjax.readout.prior_spread_for)")
                t = _pad(prior_spread.astype(jnp.float32), _pad_amount(h), _pad_amount(w), "constant")
                emb = nn.relu(_conv(8, self.dtype, "gate_spread_in", kernel=1)(t))
                logit = logit + _conv(1, self.dtype, "head_gs", zero_init=True)(
                    jnp.concatenate([feat_r, emb.astype(feat_r.dtype)], axis=-1)).astype(jnp.float32)
            gate = nn.sigmoid(logit[:, :h, :w])
            out.update(pr_depth=d["depth"], gate=gate, depth=prior_depth + gate * (d["depth"] - prior_depth))
        return out


class RegressionNet(nn.Module):
    """Direct-regression baseline: same input convs and encoder, one decoder, depth = softplus(conv).

    Inputs: rgb -> 48 ch, the sparse depth itself (metres, 0 = none) -> 16 ch (no
    plane mask / residual map: the 48/16 split of Ma et al. keeps the encoder's 64
    input channels). The decoder is decoder P's structure (encoder summation skips);
    softplus keeps the depth positive without the dead gradient of a ReLU at init.
    ``planes`` is accepted for the common call signature and ignored.
    """
    dtype: Any = jnp.float32
    conv_impl: str = DEFAULT_CONV_IMPL

    @nn.compact
    def __call__(self, rgb, sparse, planes=None, train: bool = False):
        _check_inputs(rgb, sparse)
        b, h, w, _ = rgb.shape
        ph, pw = _pad_amount(h), _pad_amount(w)
        x = jnp.concatenate([
            ConvBNReLU(48, dtype=self.dtype, name="rgb_in")(_pad(rgb.astype(jnp.float32), ph, pw, "edge"), train),
            ConvBNReLU(16, dtype=self.dtype, name="depth_in")(
                _pad(sparse.astype(jnp.float32), ph, pw, "constant"), train),
        ], axis=-1)
        f0, f1, f2, f3, f4 = ResNet18Encoder(dtype=self.dtype, conv_impl=self.conv_impl, name="encoder")(x, train)
        _, feat = Decoder(dtype=self.dtype, name="decoder")(f4, (f3, f2, f1, f0, None), train)
        out = _conv(1, self.dtype, "head")(feat).astype(jnp.float32)[:, :h, :w]
        return {"depth": nn.softplus(out)}


def parse_dtype(name) -> Any:
    if not isinstance(name, str):
        return name
    try:
        return _DTYPES[name]
    except KeyError:
        raise ValueError(f"model.dtype must be one of {sorted(_DTYPES)}, got {name!r}") from None


def _prnet(model_config, dtype, conv_impl) -> nn.Module:
    return PRNet(num_planes=int(model_config.num_planes), use_guided_filter=bool(model_config.guided_filter),
                 gf_radius=int(model_config.gf_radius), gf_eps=float(model_config.gf_eps), dtype=dtype,
                 conv_impl=conv_impl, prior=str(model_config.get("prior", "none")),
                 prior_skip=bool(model_config.get("prior_skip", False)),
                 prior_gate=bool(model_config.get("prior_gate", False)),
                 gate_spread=bool(model_config.get("gate_spread", False)))


def _prnet_loss(outputs, gt, planes, loss_config, model_config):
    pr_outputs = dict(outputs, depth=outputs["pr_depth"]) if "pr_depth" in outputs else outputs
    loss, terms = losses.pr_loss(pr_outputs, gt, planes, num_planes=int(model_config.num_planes),
                                 ce_weight=float(loss_config.ce_weight),
                                 use_confidence=bool(loss_config.use_confidence),
                                 residual_from_depth=str(loss_config.get("residual_from_depth", "all")),
                                 residual_target=str(loss_config.get("residual_target", "nearest_plane")))
    if "pr_depth" in outputs:           # model.prior_gate: the blend is trained by L1 on the final depth
        loss, terms = losses.add_gate_loss(loss, terms, outputs["depth"], gt)
    return loss, terms


def _regression(model_config, dtype, conv_impl) -> nn.Module:
    return RegressionNet(dtype=dtype, conv_impl=conv_impl)


def _regression_loss(outputs, gt, planes, loss_config, model_config):
    return losses.regression_loss(outputs, gt)


@dataclasses.dataclass(frozen=True)
class ModelEntry:
    """One registered network: ``build(model_config, dtype, conv_impl) -> nn.Module`` and its training
    loss ``loss(outputs, gt, planes, loss_config, model_config) -> (loss, terms)``."""
    build: Callable
    loss: Callable


# The model registry: config.model.name -> its entry.
MODELS = {"prnet": ModelEntry(_prnet, _prnet_loss), "regression": ModelEntry(_regression, _regression_loss)}


def _entry(model_config) -> ModelEntry:
    name = model_config.name
    if name not in MODELS:
        raise ValueError(f"model.name must be one of {tuple(MODELS)}, got {name!r}")
    return MODELS[name]


def compute_loss(outputs: dict, gt, planes, loss_config, model_config):
    """The training loss of the network ``model_config.name`` names -> ``(loss, terms)``."""
    return _entry(model_config).loss(outputs, gt, planes, loss_config, model_config)


def build_model(model_config) -> nn.Module:
    """The network described by ``config.model`` (name, num_planes, guided_filter, gf_radius, gf_eps, dtype,
    conv_impl)."""
    entry = _entry(model_config)
    dtype = parse_dtype(model_config.get("dtype", "float32"))
    conv_impl = check_conv_impl(model_config.get("conv_impl", DEFAULT_CONV_IMPL))
    return entry.build(model_config, dtype, conv_impl)


# ============================================================================ the forward pass
def planes_for(sparse, model_config):
    """The depth planes ``(B, D)`` of each sample, from its sparse input (sec. 3.1, ``pr.make_planes``)."""
    return pr.make_planes(sparse, int(model_config.num_planes), model_config.plane_setup,
                          float(model_config.min_depth), float(model_config.max_depth))


def forward(model, model_config, variables, rgb, sparse, *, train: bool = False, mutable=False, prior_dense=None,
            prior_spread=None):
    """The one forward pass of prjax (training, validation, evaluation, prediction, export).

    The planes are computed inside from the sparse input (:func:`planes_for`); the outputs are the
    model's (``OUTPUT_KEYS`` for PR-Net, ``depth`` for the regression baseline) plus ``planes``.
    ``train=True`` normalises with batch statistics; with ``mutable=["batch_stats"]`` the result is
    ``(outputs, updated variables)`` as from ``Module.apply``. ``prior_dense`` (B, H, W, 1): a dense
    interpolation of the points computed outside (:func:`prjax.readout.prior_dense_for`) for the prior branch;
    ``prior_spread`` (B, H, W, 1): the flatness of their triangles for ``model.gate_spread``
    (:func:`prjax.readout.prior_spread_for`).
    """
    planes = planes_for(sparse, model_config) if model_config.name == "prnet" else None
    extra = {} if prior_dense is None else {"prior_dense": prior_dense}
    if prior_spread is not None:
        extra["prior_spread"] = prior_spread
    res = model.apply(variables, rgb, sparse, planes, train=train, mutable=mutable, **extra)
    outputs, new_vars = res if mutable else (res, None)
    outputs = dict(outputs)
    if planes is not None:
        outputs["planes"] = planes
    return (outputs, new_vars) if mutable else outputs


def init_extras(model_config, sparse) -> dict:
    """The inputs besides (rgb, sparse, planes) that initialising the network of ``model_config`` on the dummy
    ``sparse`` needs: ``prior_spread`` (zeros) with ``model.gate_spread``, nothing otherwise."""
    return {"prior_spread": jnp.zeros_like(sparse)} if model_config.get("gate_spread", False) else {}
