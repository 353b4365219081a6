"""One thread for the numeric benchmarks: imported first by a benchmark module, before NumPy loads.

The thread counts of the BLAS and OpenMP libraries and of numba are read when they load, so the variables are
set on import (a value already in the environment wins); :func:`one_thread` also holds an already loaded BLAS
to one thread while a benchmark runs. One thread gives numbers that do not depend on how many cores a shared
machine happens to have free.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield


__all__ = ["one_thread"]
