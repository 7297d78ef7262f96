"""prjax's command lines, one module each (thin: parse, call the library, report).

    prjax-train       python train.py, -m prjax.train  prjax.tools.train
    prjax-evaluate    python evaluate.py               prjax.tools.evaluate
    prjax-predict     python -m prjax.predict          prjax.tools.predict
    prjax-export      python -m prjax.export           prjax.tools.export
    prjax-study       python -m prjax.study            prjax.tools.study
    prjax-robustness  python -m prjax.robustness       prjax.tools.robustness
    prjax-ship        python -m prjax.ship             prjax.tools.ship

Shared arguments, config overrides, path handling and the error-to-exit-code mapping
are in :mod:`prjax.cli`.
"""
