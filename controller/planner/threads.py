"""One BLAS thread while the planner works on a whole log or move.

The planner's arrays are long and thin ((K, 3), (K, 4) against 3x3 and 4x4 matrices): numpy hands
their products to OpenBLAS, whose second thread gains nothing on them and, at times, spins between
calls, so a plan took twice the CPU time it needs (measured once: a 313 s MAVLink log, 0.45 s CPU
with two BLAS threads, 0.24 s with one, the same wall time) and `validate --jobs N` workers took
each other's cores. `one_blas_thread()` limits the BLAS libraries numpy loaded to one thread
(threadpoolctl; about 15 us to enter and leave) and restores what it found (nested, the inner
context finds one thread and leaves one).
"""
from __future__ import annotations

from contextlib import contextmanager

__all__ = ["one_blas_thread"]

_controller = None


@contextmanager
def one_blas_thread():
    """Context: numpy's BLAS runs on one thread inside, as it was set before outside."""
    global _controller
    if _controller is None:
        from threadpoolctl import ThreadpoolController

        _controller = ThreadpoolController()   # the libraries loaded now (numpy's BLAS is)
    with _controller.limit(limits=1, user_api="blas"):
        yield
