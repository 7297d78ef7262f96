"""``python -m prjax.robustness``: the command :mod:`prjax.tools.robustness` (the command layer; docs/design.md)."""
import sys

from prjax.tools.robustness import main

sys.exit(main())
