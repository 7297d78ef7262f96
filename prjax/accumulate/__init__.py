"""``python -m prjax.accumulate``: the command :mod:`prjax.tools.accumulate`; the library is
:mod:`prjax.recording.accumulate`."""
