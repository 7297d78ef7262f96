"""``python -m prjax.ship``: the command :mod:`prjax.tools.ship` (the command layer; docs/design.md)."""
import sys

from prjax.tools.ship import main

sys.exit(main())
