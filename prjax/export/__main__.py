"""``python -m prjax.export``: the command :mod:`prjax.tools.export` (the command layer; docs/design.md)."""
import sys

from prjax.tools.export import main

sys.exit(main())
