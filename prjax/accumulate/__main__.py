"""``python -m prjax.accumulate``: the command :mod:`prjax.tools.accumulate` (the command layer; docs/design.md)."""
import sys

from prjax.tools.accumulate import main

sys.exit(main())
