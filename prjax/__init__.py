"""prjax: depth completion with the Plane-Residual representation in JAX/Flax.

Lee, Lee, Kweon, "Depth Completion using Plane-Residual Representation",
CVPR 2021. See README.md for the layout.
"""

__version__ = "0.1.0"
