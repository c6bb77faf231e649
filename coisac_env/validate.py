"""One validation layer for every input boundary: scenarios, plans, ``--set`` values, paths.

Everything a user can hand to CoISAC (a plan or scenario file, a ``--set key=value``, an
API call such as ``Plan.from_dict``) passes through these checks, and bad input raises
:class:`~coisac_env.errors.InputError` only, with a one-line message naming the field and
showing the value. The rules (``docs/inputs.md`` is the user's page):

- **Strict types.** A number is a Python or numpy int or float, never a bool and never a
  string (``"0.5"`` is rejected, not parsed); a list is a list (or tuple, or numpy array), never
  a string (``"09"`` is not ``[0, 9]``); an integer may be written as ``40`` or ``40.0``.
- **Finite values.** NaN and +-infinity are rejected everywhere; an integer too large for a
  float (a 400-digit literal) is an error, not an ``OverflowError``.
- **Size limits** (below): they keep the largest arrays the physics builds under about 1e7
  float64 elements (80 MB), so a huge ``num_slots`` or codebook fails at once instead of
  exhausting memory.
- **Text and paths**: no NUL character, no lone surrogate (``"\\ud800"``), at most
  :data:`MAX_JSON_DEPTH` levels of JSON nesting, input files at most :data:`MAX_FILE_BYTES`.

>>> from coisac_env.validate import real, integer
>>> real("beta0", 2, low=0.0, low_open=True)
2.0
>>> integer("num_slots", 40.0, minimum=2, maximum=MAX_SLOTS)
40
>>> real("duration_s", "40")
Traceback (most recent call last):
...
coisac_env.errors.InputError: duration_s: expected a number, got '40'
"""

from __future__ import annotations

import functools
import json
import math
import os
import reprlib
import stat
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from coisac_env.errors import InputError

__all__ = [
    "MAX_SLOTS",
    "MAX_UAVS",
    "MAX_BS",
    "MAX_ARRAY_SIDE",
    "MAX_CODEBOOK_SIDE",
    "MAX_BEAMS",
    "MAX_PLAN_VALUES",
    "MAX_WORK_ELEMENTS",
    "MAX_MAGNITUDE",
    "NOISE_DBM_RANGE",
    "MAX_SPACING_WAVELENGTHS",
    "MAX_JSON_DEPTH",
    "MAX_FILE_BYTES",
    "boundary",
    "show",
    "is_real",
    "real",
    "integer",
    "text",
    "path",
    "real_array",
    "json_value",
    "loads",
    "read_text",
    "check_sizes",
    "safe_text",
    "sequence",
    "label",
]

# --- limits (docs/inputs.md lists them) ------------------------------------------------------
#: N, number of slots.
MAX_SLOTS = 10_000
#: K, number of UAVs (start/end points).
MAX_UAVS = 64
#: M, number of BSs.
MAX_BS = 64
#: Elements along one array axis (nx, ny).
MAX_ARRAY_SIDE = 1024
#: Codebook bins along one axis (q, l).
MAX_CODEBOOK_SIDE = 1024
#: B = Q * L.
MAX_BEAMS = 4096
#: N * M * B: the values of a plan's sensing powers (about 40 MB of JSON at the limit).
MAX_PLAN_VALUES = 2_000_000
#: N * M * M * B (sensing cross terms) and N * M * K * max(K, B) (comm gains, beam gains):
#: the largest float64 arrays the physics builds, 80 MB each at the limit.
MAX_WORK_ELEMENTS = 10_000_000
#: Largest magnitude of a scenario's real parameters (metres, seconds, watts, gains, bits):
#: squares and fourth powers of distances stay finite.
MAX_MAGNITUDE = 1e12
#: Noise powers in dBm (10^((dBm - 30)/10) W must be a finite, nonzero float).
NOISE_DBM_RANGE = (-300.0, 300.0)
#: Element spacing over wavelength: above it the steering phases are meaningless.
MAX_SPACING_WAVELENGTHS = 1e6
#: Nesting of any JSON document or value (a plan needs 5).
MAX_JSON_DEPTH = 32
#: Size of a plan or scenario file read from disk.
MAX_FILE_BYTES = 256 * 1024 * 1024

_SHOW = reprlib.Repr()
_SHOW.maxstring = 60
_SHOW.maxother = 60
_SHOW.maxlong = 60
_SHOW.maxlist = _SHOW.maxtuple = _SHOW.maxdict = 6
_SHOW.maxlevel = 3

F = TypeVar("F", bound=Callable[..., Any])


def show(value: Any) -> str:
    """A short one-line ``repr`` of ``value`` for error messages (long values are cut with ``...``)."""
    if isinstance(value, np.ndarray):
        return f"<array of shape {list(value.shape)}, dtype {value.dtype}>"
    try:
        return _SHOW.repr(value).replace("\n", " ")
    except ValueError:  # an int with more digits than Python prints
        return f"<{value.bit_length()}-bit integer>" if isinstance(value, int) else f"<{type(value).__name__}>"
    except Exception:  # noqa: BLE001 (a user's object whose __repr__ fails: still name its type)
        return f"<{type(value).__name__}>"


def label(key: str) -> str:
    """A user-chosen key as it should appear in a message: itself when plainly printable, else quoted."""
    if isinstance(key, str) and key and len(key) <= 60 and key.isprintable() and not any(c.isspace() for c in key):
        return key
    return show(key)


def boundary(what: str) -> Callable[[F], F]:
    """Decorator for a public entry point that reads user input.

    The errors that malformed input can provoke deep inside parsing (a ``RecursionError``
    from absurd nesting, an ``OverflowError`` from a huge integer, a ``UnicodeError`` from a
    lone surrogate, a ``MemoryError`` from an absurd size) become :class:`InputError` naming
    ``what``. Other exceptions pass through: they are bugs and must surface.
    """

    def wrap(func: F) -> F:
        @functools.wraps(func)
        def inner(*args: Any, **kwargs: Any) -> Any:
            try:
                return func(*args, **kwargs)
            except RecursionError:
                raise InputError(f"{what}: nested too deeply (at most {MAX_JSON_DEPTH} levels)") from None
            except OverflowError as exc:
                raise InputError(f"{what}: a value is too large ({exc})") from None
            except UnicodeError as exc:
                raise InputError(f"{what}: invalid text ({exc.__class__.__name__})") from None
            except MemoryError:
                raise InputError(f"{what}: too large to hold in memory") from None

        return inner  # type: ignore[return-value]

    return wrap


# --- scalars --------------------------------------------------------------------------------
def is_real(value: Any) -> bool:
    """True for a Python or numpy int or float (never a bool, a string or a complex)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def real(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
) -> float:
    """A finite real number, as a float, within ``[low, high]`` (``(low, high]`` with ``low_open``).

    Raises:
        InputError: not a number (strings and bools included), not finite, too large for a
            float, or out of range; the message names ``name`` and shows the value.
    """
    if not is_real(value):
        raise InputError(f"{name}: expected a number, got {show(value)}")
    try:
        out = float(value)
    except OverflowError:
        raise InputError(f"{name}: must be finite, got {show(value)} (too large for a float)") from None
    if not math.isfinite(out):
        raise InputError(f"{name}: must be finite, got {show(value)}")
    if low is not None:
        if low_open and not out > low:
            raise InputError(f"{name}: must be > {low:g}, got {show(value)}")
        if not low_open and not out >= low:
            raise InputError(f"{name}: must be >= {low:g}, got {show(value)}")
    if high is not None and not out <= high:
        raise InputError(f"{name}: must be <= {high:g}, got {show(value)}")
    return out


def integer(name: str, value: Any, *, minimum: int, maximum: int) -> int:
    """An integer in ``[minimum, maximum]`` (``40`` and ``40.0`` are accepted; ``"40"``, ``True``, ``2.5`` not)."""
    if not is_real(value):
        raise InputError(f"{name}: expected an integer, got {show(value)}")
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(value) or value != math.floor(value):
            raise InputError(f"{name}: expected an integer, got {show(value)}")
    out = int(value)
    if out < minimum:
        raise InputError(f"{name}: must be >= {minimum}, got {show(value)}")
    if out > maximum:
        raise InputError(f"{name}: must be <= {maximum} (the size limit, docs/inputs.md), got {show(value)}")
    return out


def _bad_char(value: str) -> str | None:
    if "\x00" in value:
        return "a NUL character"
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        return "a lone surrogate"
    return None


def text(name: str, value: Any) -> str:
    """A string holding neither NUL nor a lone surrogate."""
    if not isinstance(value, str):
        raise InputError(f"{name}: expected a string, got {show(value)}")
    bad = _bad_char(value)
    if bad:
        raise InputError(f"{name}: {bad} is not allowed, got {show(value)}")
    return value


def path(name: str, value: Any) -> Path:
    """A file-system path that the OS can take: no NUL, encodable (argv's surrogate escapes are fine)."""
    if isinstance(value, Path):
        raw = str(value)
    elif isinstance(value, str):
        raw = value
    else:
        raise InputError(f"{name}: expected a path, got {show(value)}")
    if "\x00" in raw:
        raise InputError(f"{name}: a NUL character is not allowed in a path, got {show(raw)}")
    if not raw:
        raise InputError(f"{name}: empty path")
    try:
        os.fsencode(raw)
    except UnicodeEncodeError:
        raise InputError(f"{name}: the path is not valid text for this system, got {show(raw)}") from None
    return Path(raw)


def safe_text(value: Any) -> str:
    """``str(value)`` with anything UTF-8 cannot print (surrogate escapes) as backslash escapes."""
    return str(value).encode("utf-8", "backslashreplace").decode("utf-8")


# --- arrays ---------------------------------------------------------------------------------
_MAX_ARRAY_DEPTH = 8


def _real_type(t: type) -> bool:
    return issubclass(t, (int, float, np.integer, np.floating)) and not issubclass(t, (bool, np.bool_))


def real_array(name: str, value: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Nested lists (or tuples, or a numeric numpy array) of real numbers -> a float64 array.

    No coercion: a string, bool, complex or ``None`` anywhere is an error, as are ragged
    lists. Values are NOT checked for finiteness here (the caller words that check).

    Args:
        name: the field, for messages.
        value: the input.
        shape: the expected shape, quoted in messages (checked by the caller).

    Raises:
        InputError: naming ``name``.
    """
    want = f" of shape {list(shape)}" if shape is not None else ""
    if isinstance(value, np.ndarray) and value.dtype.kind in "iuf":
        return np.array(value, dtype=float)
    if isinstance(value, np.ndarray):
        if value.dtype.kind != "O":
            raise InputError(f"{name}: expected a numeric array{want}, got an array of dtype {value.dtype}")
        value = value.tolist()
    dims: list[int] = []
    level: list[Any] = [value]
    while level:
        seqs = [isinstance(x, (list, tuple)) or (isinstance(x, np.ndarray) and x.ndim > 0) for x in level]
        if not any(seqs):
            break
        if not all(seqs):
            raise InputError(f"{name}: expected a numeric array{want}, got ragged nested lists")
        if len(dims) >= _MAX_ARRAY_DEPTH:
            raise InputError(f"{name}: expected a numeric array{want}, got lists nested too deeply")
        items = [x.tolist() if isinstance(x, np.ndarray) else x for x in level]
        sizes = {len(x) for x in items}
        if len(sizes) != 1:
            raise InputError(f"{name}: expected a numeric array{want}, got ragged nested lists")
        dims.append(sizes.pop())
        level = [y for x in items for y in x]
    if not all(_real_type(t) for t in set(map(type, level))):
        i = next(i for i, x in enumerate(level) if not is_real(x))
        where = list(np.unravel_index(i, dims)) if dims else []
        at = f" at {[int(w) for w in where]}" if where else ""
        raise InputError(f"{name}: expected a numeric array{want}, got {show(level[i])}{at}")
    try:
        arr = np.array(level, dtype=float)
    except OverflowError:
        raise InputError(f"{name}: expected a numeric array{want}, got an integer too large for a float") from None
    return arr.reshape(dims)


# --- JSON -----------------------------------------------------------------------------------
def json_value(name: str, value: Any) -> None:
    """Check that ``value`` is plain, strict JSON: finite numbers, clean strings, bounded depth.

    Dict keys are strings; values are None, bools, ints (at most a float's range), finite
    floats, strings (no NUL, no lone surrogate), lists, tuples and dicts of those, nested at
    most :data:`MAX_JSON_DEPTH` deep. The walk is iterative (no recursion limit).

    Raises:
        InputError: naming the first bad entry (``name.key[3]``).
    """
    stack: list[tuple[str, Any, int]] = [(name, value, 0)]
    while stack:
        where, item, depth = stack.pop()
        if item is None or isinstance(item, (bool, np.bool_)):
            continue
        if isinstance(item, str):
            bad = _bad_char(item)
            if bad:
                raise InputError(f"{where}: {bad} is not allowed, got {show(item)}")
        elif isinstance(item, (float, np.floating)):
            if not math.isfinite(item):
                raise InputError(f"{where}: must be finite, got {float(item)}")
        elif isinstance(item, (int, np.integer)):
            if abs(int(item)).bit_length() > 1023:
                raise InputError(f"{where}: integer too large, got {show(item)}")
        elif isinstance(item, (list, tuple, Mapping)):
            if depth >= MAX_JSON_DEPTH:
                raise InputError(f"{where}: nested too deeply (at most {MAX_JSON_DEPTH} levels)")
            if isinstance(item, Mapping):
                children = []
                for key, child in item.items():
                    if not isinstance(key, str):
                        raise InputError(f"{where}: keys must be strings, got {show(key)}")
                    bad = _bad_char(key)
                    if bad:
                        raise InputError(f"{where}: {bad} is not allowed in a key, got {show(key)}")
                    children.append((f"{where}.{label(key)}", child, depth + 1))
            else:
                children = [(f"{where}[{i}]", child, depth + 1) for i, child in enumerate(item)]
            stack.extend(reversed(children))
        else:
            raise InputError(f"{where}: not a JSON value, got {show(item)}")


def loads(name: str, raw: str, check: bool = True) -> Any:
    """``json.loads`` that fails only with :class:`InputError` (or ``JSONDecodeError``), then :func:`json_value`.

    Python's parser accepts the non-JSON tokens ``NaN`` and ``Infinity``; with ``check`` the
    walk refuses them naming the field (``name.delta[0]: must be finite``), as it refuses bad
    strings and deep nesting. ``check=False`` leaves that to the caller (a plan's arrays are
    checked with their indices by :func:`real_array` and the plan's own rules).

    Raises:
        json.JSONDecodeError: the text is not JSON (callers decide what that means).
        InputError: JSON that CoISAC refuses (too deep, a huge integer, a bad string...).
    """
    try:
        data = json.loads(raw)
    except json.JSONDecodeError:
        raise
    except RecursionError:
        raise InputError(f"{name}: nested too deeply (at most {MAX_JSON_DEPTH} levels)") from None
    except ValueError as exc:  # e.g. an integer with more than 4300 digits
        raise InputError(f"{name}: {exc}") from None
    if check:
        json_value(name, data)
    return data


def read_text(name: str, file: str | Path) -> str:
    """The UTF-8 text of a regular file of at most :data:`MAX_FILE_BYTES` (a FIFO or device is refused).

    Raises:
        FileNotFoundError: no such file (callers word it).
        InputError: not a regular file, too large, unreadable, not UTF-8.
    """
    p = path(name, file)
    shown = show(safe_text(p))
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise InputError(f"{name}: cannot read {shown} ({exc.__class__.__name__}: {exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{name}: cannot read {shown} ({_kind(st.st_mode)}, not a regular file)")
    if st.st_size > MAX_FILE_BYTES:
        raise InputError(f"{name}: {shown} is {st.st_size} bytes, above the {MAX_FILE_BYTES}-byte limit")
    try:
        with open(p, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise InputError(f"{name}: cannot read {shown} ({exc.__class__.__name__}: {exc.strerror})") from None
    if len(data) > MAX_FILE_BYTES:
        raise InputError(f"{name}: {shown} is above the {MAX_FILE_BYTES}-byte limit")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{name}: cannot read {shown} (not UTF-8 text: {exc.reason} at byte {exc.start})") from None


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


# --- sizes ----------------------------------------------------------------------------------
def check_sizes(num_slots: int, num_uavs: int, num_bs: int, num_beams: int, prefix: str = "") -> None:
    """The joint size limits (each dimension's own limit is checked where it is read).

    Raises:
        InputError: naming the product that is too large and the sizes.
    """
    n, k, m, b = num_slots, num_uavs, num_bs, num_beams
    sizes = f"N={n}, K={k}, M={m}, B={b}"
    if n * m * b > MAX_PLAN_VALUES:
        raise InputError(
            f"{prefix}num_slots: N * M * B = {n * m * b} sensing powers is above the limit of "
            f"{MAX_PLAN_VALUES} ({sizes}; docs/inputs.md)"
        )
    work = max(n * m * m * b, n * m * k * max(k, b))
    if work > MAX_WORK_ELEMENTS:
        raise InputError(
            f"{prefix}num_slots: the physics would build arrays of {work} elements, above the limit of "
            f"{MAX_WORK_ELEMENTS} ({sizes}; docs/inputs.md)"
        )


def sequence(name: str, value: Any) -> Sequence[Any]:
    """A list, tuple or 1-D+ numpy array (never a string or a mapping)."""
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (Sequence, np.ndarray)):
        raise InputError(f"{name}: expected a list, got {show(value)}")
    if isinstance(value, np.ndarray) and value.ndim == 0:
        raise InputError(f"{name}: expected a list, got {show(value)}")
    return value
