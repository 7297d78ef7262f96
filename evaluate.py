"""Evaluate a PR-Net checkpoint next to its baselines: the thin command line of :mod:`prjax.tools.evaluate`.

    python evaluate.py --checkpoint runs/synthetic_tiny
    python evaluate.py --checkpoint runs/nyu --dataset nyu --data_path /data/nyudepthv2
    python evaluate.py --checkpoint runs/kitti --dataset kitti --data_path /data/kitti \
        --regression_checkpoint runs/kitti_regression
    python evaluate.py --baselines_only --dataset nyu --data_path /data/nyudepthv2

See ``python evaluate.py --help`` and the docstring of prjax/evaluate.py.
"""
import sys

from prjax.tools.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
