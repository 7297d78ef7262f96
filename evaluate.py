"""Evaluate a PR-Net checkpoint next to its baselines (thin command line over prjax.evaluate).

    python evaluate.py --checkpoint runs/synthetic_tiny
    python evaluate.py --checkpoint runs/nyu --dataset nyu --data_path /data/nyudepthv2
    python evaluate.py --checkpoint runs/kitti --dataset kitti --data_path /data/kitti \
        --regression_checkpoint runs/kitti_regression
    python evaluate.py --baselines_only --dataset nyu --data_path /data/nyudepthv2

See ``python evaluate.py --help`` and the docstring of prjax/evaluate.py.
"""
import sys

from prjax.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
