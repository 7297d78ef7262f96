"""``python -m prjax.study``: the command :mod:`prjax.tools.study` (the command layer; docs/design.md)."""
import sys

from prjax.tools.study import main

sys.exit(main())
