"""How Python calls the compiled (numba) loops: arrays as contiguous rows, serial or threaded.

:func:`as_rows` hands the loops C-contiguous float64 batches, copying only when needed.
:func:`pick` chooses a kernel's serial or threaded variant: large batches run the
``*_parallel`` variants (numba ``prange``). On Linux numba's threads come from GNU OpenMP,
which is not fork-safe: a process forked after the threads started is terminated by numba as
soon as it launches a threaded loop ("fork() called from a process already using GNU
OpenMP"). So a child forked after threads started (e.g. by ``multiprocessing`` with the
``fork`` start method) runs the serial variants instead: the same numbers, one core.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator

import numpy as np

_started = False  # this process has run a threaded loop
_forked = False  # this process was forked after threads started (directly or further up)
_serial_depth = 0  # > 0 inside :func:`serial`


def as_rows(x: np.ndarray, shape: tuple[int, ...], rows: tuple[int, ...]) -> np.ndarray:
    """x as a C-contiguous float64 array of ``shape`` (broadcast, copied only when needed),
    viewed as ``rows``: the loops take flat batches, and their callers' arrays usually already
    are (a numpy call costs about a microsecond on the per-step path)."""
    x = np.asarray(x)
    if x.shape != shape:
        x = np.broadcast_to(x, shape)
    if x.dtype != np.float64 or not x.flags.c_contiguous:
        x = np.ascontiguousarray(x, dtype=np.float64)
    return x.reshape(rows)


def pick(serial: Callable, threaded: Callable, size: int, threshold: int) -> Callable:
    """``threaded`` for a loop over ``size`` items from ``threshold`` on (where threads pay for
    their start-up), else ``serial``; always ``serial`` in a process forked after threads
    started."""
    global _started
    if size < threshold or _forked or _serial_depth:
        return serial
    _started = True
    return threaded


@contextlib.contextmanager
def serial() -> Iterator[None]:
    """Run every compiled loop serially inside the block (same numbers, one core).

    The optimizer makes thousands of calls on mid-size batches; there numba's two threads
    mostly wait for each other at the barriers, and they collapse when another process keeps
    the second core busy (issue 12 measured the sensing-time block 7-13x faster with one
    thread). Not thread-safe to nest from several Python threads (a process-wide counter).
    """
    global _serial_depth
    _serial_depth += 1
    try:
        yield
    finally:
        _serial_depth -= 1


def _after_fork_in_child() -> None:
    global _forked
    _forked = _forked or _started


os.register_at_fork(after_in_child=_after_fork_in_child)
