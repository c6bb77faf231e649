"""How Python calls the compiled (numba) loops: arrays as contiguous rows, serial or threaded.

:func:`as_rows` hands the loops C-contiguous float64 batches, copying only when needed.
:func:`pick` chooses a kernel's serial or threaded (``*_parallel``, numba ``prange``) variant
per call, by a policy that cannot lose against one thread:

* **Batch size.** Below the kernel's threshold (where threads do not pay for their start-up
  and their barriers) the serial variant runs.
* **Free cores.** Threads only pay on cores nobody else uses: when another process keeps a
  core busy, the threads of a ``prange`` loop wait for each other at its barrier while the
  operating system runs the other process (issue 12 measured 256 batched environments 3-5x
  slower with two threads than with one on a busy 2-core machine). :func:`num_threads`
  therefore measures, every :data:`PROBE_S` seconds, how much CPU time the other processes
  took (the machine's busy time from ``/proc/stat`` minus this process's own CPU time, over
  the last window) and allows one thread per core of ``os.sched_getaffinity`` that they left
  free (a core counts as free when the others used less than :data:`BUSY_CORE_FRACTION` of
  it). Without ``/proc/stat`` it runs one thread. The first window starts at import, so the
  first calls after start-up run serially.
* **Override.** ``COISAC_NUM_THREADS=N`` in the environment (read at import) or
  :func:`threads` (a context manager) fixes the count: 1 is always serial, N > 1 threads
  wherever the batch is large enough, whatever the load (capped at numba's thread count).
* **Passive waiting.** At import, ``OMP_WAIT_POLICY`` is set to ``PASSIVE`` unless the
  environment sets it: numba's OpenMP threads then sleep between loops instead of spinning
  on a core another process could use (libgomp reads it when it starts; a libgomp loaded
  earlier, e.g. by torch, keeps its own setting).

On Linux numba's threads come from GNU OpenMP, which is not fork-safe: a process forked after
the threads started is terminated by numba as soon as it launches a threaded loop ("fork()
called from a process already using GNU OpenMP"). So a child forked after threads started
(e.g. by ``multiprocessing`` with the ``fork`` start method) runs the serial variants
instead: the same numbers, one core.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
import warnings
from collections.abc import Callable, Iterator

import numpy as np

from coisac_env.errors import InputError

__all__ = ["as_rows", "pick", "serial", "threads", "num_threads", "PROBE_S", "BUSY_CORE_FRACTION"]

#: Seconds between two measurements of the other processes' CPU use.
PROBE_S = 0.25
#: A core counts as busy when the other processes used at least this fraction of it.
BUSY_CORE_FRACTION = 0.5
#: The environment variable that fixes the thread count (an integer >= 1).
ENV_VAR = "COISAC_NUM_THREADS"

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_started = False  # this process has run a threaded loop
_forked = False  # this process was forked after threads started (directly or further up)
_fixed: int | None = None  # the override: COISAC_NUM_THREADS or threads()
_auto = 1  # the measured choice, refreshed every PROBE_S
_cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
_tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
_numba_threads: int | None = None  # numba.config.NUMBA_NUM_THREADS, read on first threaded call
_current = 0  # the count last given to numba.set_num_threads (0: never set)


def _parse_threads(value: str | None) -> int | None:
    """The override of ``COISAC_NUM_THREADS``; an unusable value warns and leaves the choice automatic."""
    if value is None or value.strip() == "":
        return None
    try:
        n = int(value)
    except ValueError:
        n = 0
    if n < 1:
        warnings.warn(f"{ENV_VAR}: expected an integer >= 1, got {value!r}; ignored", RuntimeWarning, stacklevel=2)
        return None
    return n


def _machine_busy_s() -> float | None:
    """Busy CPU seconds of the whole machine since boot (``/proc/stat``), or None."""
    try:
        with open("/proc/stat", "rb") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != b"cpu" or len(fields) < 5:
        return None
    ticks = [int(x) for x in fields[1:9]]
    idle = ticks[3] + (ticks[4] if len(ticks) > 4 else 0)  # idle + iowait
    return (sum(ticks) - idle) / _tick


def _own_s() -> float:
    t = os.times()
    return t.user + t.system


_window: tuple[float, float, float] | None = None  # (wall, machine busy, own) at the window's start


def _probe(now: float) -> None:
    """Refresh :data:`_auto` from the last window's CPU use of the other processes."""
    global _window, _auto
    busy, own = _machine_busy_s(), _own_s()
    if busy is None:
        _auto, _window = 1, None
        return
    if _window is not None:
        wall = now - _window[0]
        others = max((busy - _window[1]) - (own - _window[2]), 0.0) / max(wall, 1e-9)  # cores
        free = _cores - others
        _auto = max(1, min(_cores, math.floor(free + 1.0 - BUSY_CORE_FRACTION)))
    _window = (now, busy, own)


def num_threads() -> int:
    """Threads a large threaded loop would use now: the override, else one per free core
    (see the module docstring); 1 in a process forked after threads started."""
    if _forked:
        return 1
    if _fixed is not None:
        return _fixed
    now = time.monotonic()
    if _window is None or now - _window[0] >= PROBE_S:
        _probe(now)
    return _auto


def pick(serial: Callable, threaded: Callable, size: int, threshold: int) -> Callable:
    """``threaded`` for a loop over ``size`` items from ``threshold`` on (where threads pay for
    their start-up) when :func:`num_threads` allows more than one thread, which it then sets
    (``numba.set_num_threads``); else ``serial``. Both give the same numbers."""
    global _started, _current, _numba_threads
    if size < threshold:
        return serial
    n = num_threads()
    if n <= 1:
        return serial
    if _numba_threads is None:
        import numba

        _numba_threads = int(numba.config.NUMBA_NUM_THREADS)
    n = min(n, _numba_threads)
    if n <= 1:
        return serial
    if n != _current:
        import numba

        numba.set_num_threads(n)
        _current = n
    _started = True
    return threaded


@contextlib.contextmanager
def threads(n: int | None) -> Iterator[None]:
    """Fix the thread count inside the block (1: every compiled loop serial; None: the
    automatic choice), then restore the previous setting. Process-wide, not thread-safe."""
    global _fixed
    if n is not None and (isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1):
        raise InputError(f"threads: expected an integer >= 1 or None, got {n!r}")
    before = _fixed
    _fixed = None if n is None else int(n)
    try:
        yield
    finally:
        _fixed = before


def serial() -> contextlib.AbstractContextManager[None]:
    """Run every compiled loop serially inside the block (same numbers, one core): ``threads(1)``.

    The optimizer makes thousands of calls on mid-size batches; there numba's two threads
    mostly wait for each other at the barriers, and they collapse when another process keeps
    the second core busy (issue 12 measured the sensing-time block 7-13x faster with one
    thread).
    """
    return threads(1)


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


def _after_fork_in_child() -> None:
    global _forked
    _forked = _forked or _started


_fixed = _parse_threads(os.environ.get(ENV_VAR))
_probe(time.monotonic())
os.register_at_fork(after_in_child=_after_fork_in_child)
