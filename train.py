"""Train PR-Net: the thin command line of :mod:`prjax.tools.train` (``python train.py --help``).

    python train.py                                        # tiny synthetic run (a few minutes on CPU)
    python train.py --config configs/nyu.py --config.data.path /data/nyudepthv2
    python train.py --config.batch_size=8 --config.max_steps=100     # any field can be overridden

Re-running with the same --workdir (default runs/<config name>) resumes from its latest checkpoint.
"""
import sys

from prjax.tools.train import main

if __name__ == "__main__":
    sys.exit(main())
