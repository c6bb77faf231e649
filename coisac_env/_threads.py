"""When the compiled loops may use numba's threads.

Large batches run the ``*_parallel`` variants of the kernels (numba ``prange``). On Linux
numba's threads come from GNU OpenMP, which is not fork-safe: a process forked after the
threads started is terminated by numba as soon as it launches a threaded loop ("fork() called
from a process already using GNU OpenMP"). So a child forked after threads started (e.g. by
``multiprocessing`` with the ``fork`` start method) runs the serial variants instead: the
same numbers, one core.
"""

from __future__ import annotations

import os

_started = False  # this process has run a threaded loop
_forked = False  # this process was forked after threads started (directly or further up)


def use_threads(size: int, threshold: int) -> bool:
    """True when a loop over ``size`` items should run threaded (``threshold``: the size from
    which threads pay for their start-up); never in a process forked after threads started."""
    global _started
    if size < threshold or _forked:
        return False
    _started = True
    return True


def _after_fork_in_child() -> None:
    global _forked
    _forked = _forked or _started


os.register_at_fork(after_in_child=_after_fork_in_child)
