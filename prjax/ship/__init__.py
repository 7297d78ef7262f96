"""``python -m prjax.ship`` (``prjax-ship``): a training run written as a slim, shippable model folder. The command
is :mod:`prjax.tools.ship`; what it writes and reads back is :mod:`prjax.checkpoint` (shipped models:
``prjax.checkpoint.layout``). This package holds only the ``python -m`` entry point, as every command has one."""
