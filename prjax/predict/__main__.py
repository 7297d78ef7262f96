"""``python -m prjax.predict``: the command :mod:`prjax.tools.predict` (the command layer; docs/design.md)."""
import sys

from prjax.tools.predict import main

sys.exit(main())
