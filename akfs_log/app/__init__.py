"""The commands, as functions (the CLI calls them; so can Python code).

OpenBLAS (under NumPy and SciPy) starts a worker thread per core whose busy-waiting after each
call took ~7 % of a 2-core machine's CPU during ``process``; the commands only ever multiply
4x4 matrices, so one thread is set before NumPy loads, unless the user chose a number
(docs/PERFORMANCE.md).

May import evaluation, synthetic, sinks, selection, converters and the frame model; never click or
rich (docs/ARCHITECTURE.md).
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
