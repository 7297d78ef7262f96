"""``python -m prjax.train``: the command :mod:`prjax.tools.train` (the command layer; docs/design.md)."""
import sys

from prjax.tools.train import main

sys.exit(main())
