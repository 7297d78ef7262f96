"""``python -m prjax.project``: the command :mod:`prjax.tools.project` (the command layer; docs/design.md)."""
import sys

from prjax.tools.project import main

sys.exit(main())
