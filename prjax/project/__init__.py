"""``python -m prjax.project``: the command :mod:`prjax.tools.project`; the library is :mod:`prjax.recording`."""
