"""What every benchmark script shares.  Import it before anything that may load numpy: importing it
sets one BLAS thread for the script and for every process it starts (app.blas, style.md).

The scripts run as ``python benchmarks/X.py``, so this folder is ``sys.path[0]`` and ``import
_common`` finds this file; ``tests.support`` is importable because the editable install of the
project puts its root on ``sys.path``.
"""

import shutil
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from app.blas import one_blas_thread

one_blas_thread()

# the default response set, written by dae_engine.py and read by the scripts that need a full set
CACHE = Path(__file__).parent / ".cache" / "default-set.bfdrs"


def need_default_set() -> None:
    """Exit with a message if the default response set has not been written yet."""
    if not CACHE.exists():
        sys.exit(f"{CACHE} is missing: run benchmarks/dae_engine.py first")


def need_wrk() -> None:
    """Exit with a message if the load generator wrk is not installed."""
    if shutil.which("wrk") is None:
        sys.exit("wrk is needed: apt-get install wrk")


def percentile(values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile of ``values`` (numpy's linear interpolation); NaN if there are none."""
    import numpy as np  # here, not at the top: this module must load before numpy

    return float(np.percentile(np.asarray(values), q)) if len(values) else float("nan")


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median seconds of ``repeats`` calls of ``fn`` after one warm-up call (imports, caches)."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)
