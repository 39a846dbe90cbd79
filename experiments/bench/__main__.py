"""``python -m experiments.bench [flags]`` (see ``experiments.bench``)."""

import os
import sys

# One BLAS thread, as the agents run the kernel (``launch.processes.SINGLE_THREADED``), set
# before numpy loads: the kernel rows of --headline had run with two OpenBLAS threads, which
# on a loaded 2-core machine took the M = 16 correction from 30 ms to 0.4-5 s (2026-12-18,
# load 11: threads waiting for a core), in this tree and in the previous one alike.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from .cli import main  # noqa: E402

sys.exit(main())
