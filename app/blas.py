"""One BLAS thread per process: the physics is many small matrix products, and on a 2-core machine
BLAS threads only thrash (style.md).

The variables are read when numpy loads its BLAS, so :func:`one_blas_thread` must run before
numpy is imported in the process it is meant for; child processes inherit them.  This module
imports nothing heavy, so that any entry point may call it first.  A value already set (by the
caller's shell, or the Makefile) is kept.
"""

import os

BLAS_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread() -> None:
    """Set every BLAS thread variable that is not set yet to 1."""
    for variable in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(variable, "1")
