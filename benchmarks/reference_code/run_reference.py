"""Run the EDAIL reference code (``lipengcheng-nudt/EDAIL``, checked at dcb2649) unchanged on this project's envs,
with the run-time patches of :mod:`refpatches` (applied when it is imported, here and in spawned workers).

Usage: ``REF_DIR=<checkout> python run_reference.py <reference flags>`` (``run_seed.sh`` sets the rest).
"""
import os
import runpy
import sys

import refpatches

if __name__ == "__main__":
    main = os.path.join(refpatches.REF, "edail", "main.py")
    sys.argv = [main] + sys.argv[1:]
    runpy.run_path(main, run_name="__main__")
