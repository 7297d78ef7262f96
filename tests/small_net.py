"""A stand-in for PR-Net in the data-parallel and multi-process tests: the same interface and
outputs, with a 2-conv body and BatchNorm, so that it compiles in seconds."""


def use_small_model():
    """Make ``prjax.model.build_model`` return the stand-in (call it before building a Task)."""
    import flax.linen as nn
    import jax.numpy as jnp

    from prjax import depth, pr
    from prjax import model as model_lib

    class SmallNet(nn.Module):
        """PR-Net's interface and outputs with a 2-conv body and BatchNorm (compiles in seconds)."""
        num_planes: int

        @nn.compact
        def __call__(self, rgb, sparse, planes, train):
            mask, res = pr.sparse_to_inputs(sparse, planes)
            x = jnp.concatenate([rgb, mask, res], -1)
            x = nn.Conv(8, (3, 3), use_bias=False)(x)
            x = nn.relu(nn.BatchNorm(use_running_average=not train, momentum=0.9)(x))
            logits = nn.Conv(self.num_planes, (3, 3))(x)
            r = 0.5 * jnp.tanh(nn.Conv(1, (3, 3))(x))
            d = depth.predict_depth(logits, r, planes)
            return dict(d, logits=logits, refined_logits=logits, residual=r)

    model_lib.build_model = lambda mc: SmallNet(int(mc.num_planes))
