"""The validation vocabulary of dempar's arguments, shared by the particle system, scene
files, the reference scenes and the benchmarks, so that a value is refused in the same
words wherever it is given.

Each check takes the name the caller knows the value by and puts it first in the
message (``"dt must be a finite number > 0, got ..."``).
"""

from __future__ import annotations

import math
import numbers

import numpy as np


def is_int(value) -> bool:
    """An int or numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def integer(name: str, value, lo: int) -> int:
    """``value`` as an int >= lo (numpy ints too), else a ValueError naming it."""
    if not is_int(value) or value < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
    return int(value)


#: magnitudes at or beyond this the step takes as overflowed (the kick's test): refused
#: in positions, velocities, gravity and walls
LOST = 1e300


def not_a_number(value) -> bool:
    """Whether ``value`` is something numpy or Python would take as a number but is not
    one here: a bool, a string, a date or time span (numpy's timedelta64 is an integer)."""
    return (isinstance(value, (bool, np.bool_, np.datetime64, np.timedelta64))
            or not isinstance(value, numbers.Real))


def finite_number(value) -> bool:
    """Whether ``value`` is a number (see :func:`not_a_number`) with a finite double value
    (an integer too large for a double is not)."""
    if not_a_number(value):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def real(name: str, value) -> float:
    """``value`` as a finite float: an int, float or numpy number (not a bool or a string)."""
    if not_a_number(value):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        x = float(value)
    except OverflowError:
        raise ValueError(f"{name} = {value!r} does not fit a double") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return x


def bool_mask(name: str, value, n: int) -> np.ndarray:
    """``value`` as an (n,) bool array (a copy); [] for n = 0."""
    refuse_masked(name, value)
    a = np.asarray(value)
    if a.size == 0 and a.shape == (n,):
        return np.zeros(n, dtype=bool)     # [] reads as float
    if a.dtype != np.bool_:
        raise ValueError(f"{name}: expected a boolean mask of shape ({n},), got dtype {a.dtype}"
                         " (for indices k use: mask = np.zeros(n, bool); mask[k] = True)")
    if a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    return a.copy()


def fixed_mask(fixed, n: int) -> np.ndarray | None:
    """The ``fixed`` argument as an (n,) bool array, or None when no sphere is fixed."""
    if fixed is None:
        return None
    a = bool_mask("fixed", fixed, n)
    return a if a.any() else None


def refuse_moving(held: np.ndarray | None, v: np.ndarray, w: np.ndarray | None,
                   setting: str | None) -> None:
    """Refuse a held sphere with a nonzero velocity or angular velocity, naming the
    array given (``setting`` None) or the setting that would hold it."""
    if held is None:
        return
    for name, arr in (("velocities", v), ("angular_velocities", w)):
        moving = np.flatnonzero(held & (arr != 0).any(axis=1)) if arr is not None else []
        if len(moving):
            k = int(moving[0])
            if setting is None:
                raise ValueError(f"{name}: particle {k} is fixed and must be at rest, got "
                                 f"{arr[k].tolist()}")
            raise ValueError(f"{setting}: particle {k} is moving ({name} {arr[k].tolist()}); "
                             f"set its {name} to zero first")


def refuse_masked(name: str, value) -> None:
    """A masked array's hidden entries would become values: refuse any masked one."""
    if np.ma.isMaskedArray(value) and np.ma.getmaskarray(value).any():
        k = np.argwhere(np.ma.getmaskarray(value))[0]
        raise ValueError(f"{name}[{', '.join(map(str, k))}] is masked: give every value "
                         "(np.ma.filled(a, v) fills the masked ones)")


#: whether each element of an object array is a bool (in a C loop)
_IS_BOOL = np.frompyfunc(lambda e: isinstance(e, (bool, np.bool_)), 1, 1)


def array(name: str, value, shape_tail: tuple[int, ...], n: int | None,
           scalar_ok: bool = False) -> np.ndarray:
    """``value`` as a C-contiguous, writable float64 array of shape (n,) + ``shape_tail``
    (``n`` None: any number of rows), finite and within +-LOST; with ``scalar_ok`` one
    number stands for every row.  Else a ValueError naming ``name``."""
    refuse_masked(name, value)
    try:
        raw = np.asarray(value)
        if scalar_ok and raw.ndim == 0 and not shape_tail and n is not None:
            # one value for every particle (radii=0.5)
            raw = np.full(n, raw)
        kind = raw.dtype.kind
        if kind == "O" and any(not_a_number(e) for e in raw.flat):
            kind = "O?"
        arr = np.ascontiguousarray(raw, dtype=np.float64) if kind in "iufO" else None
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name}: cannot be read as an array of floats") from None
    if arr is not None and kind in "iuf" and not isinstance(value, np.ndarray) and raw.size:
        # a list mixing True with numbers reads as numbers: look at its elements
        if np.asarray(_IS_BOOL(np.asarray(value, dtype=object)), dtype=bool).any():
            kind, arr = "b", None
    if arr is None:
        # numpy would take True as 1.0, "0.5" as 0.5 and a date as its count of
        # seconds, and drop an imaginary part with only a warning
        what = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes",
                "M": "dates", "m": "time spans", "O?": "objects that are not real numbers"}.get(
                    kind, f"values of type {raw.dtype}")
        raise ValueError(f"{name}: expected real numbers, got {what}")
    if not arr.flags.writeable:
        # the kernels take writable buffers; a read-only input is copied, never changed
        arr = arr.copy()
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        want = "(N, 3)" if shape_tail else "(N,)"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name}: expected {n} rows (one per particle), got {arr.shape[0]}")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = np.argwhere(bad)[0]
        raise ValueError(f"{name}[{', '.join(map(str, idx))}] is {arr[tuple(idx)]}, not finite")
    bad = np.abs(arr) >= LOST
    if bad.any():
        # the step takes a velocity or position this large as lost (overflowing)
        idx = np.argwhere(bad)[0]
        raise ValueError(f"{name}[{', '.join(map(str, idx))}] = {arr[tuple(idx)]:g} is beyond "
                         "+-1e300, which a step takes as overflowed; rescale the units")
    return arr


def vector3(name: str, value) -> np.ndarray:
    """Three finite real numbers (a (1, 3) or (3, 1) array is not taken as one)."""
    refuse_masked(name, value)
    try:
        raw = np.asarray(value, dtype=object)
    except ValueError:
        raw = None
    if raw is None or raw.shape != (3,):
        raise ValueError(f"{name}: expected 3 components, got {value!r}")
    g = np.array([real(f"{name}[{k}]", c) for k, c in enumerate(raw)])
    if (np.abs(g) >= LOST).any():
        raise ValueError(f"{name}: {g.tolist()} is beyond +-1e300; rescale the units")
    return g


def positive(name: str, arr: np.ndarray, limit: float) -> None:
    """Refuse an entry of ``arr`` that is <= 0 or outside [1 / limit, limit]."""
    bad = np.flatnonzero(arr <= 0)
    if bad.size:
        raise ValueError(f"{name}[{bad[0]}] = {arr[bad[0]]} must be > 0")
    # products such as m_i m_j or r^3 must stay finite and nonzero in double precision
    bad = np.flatnonzero((arr > limit) | (arr < 1.0 / limit))
    if bad.size:
        raise ValueError(f"{name}[{bad[0]}] = {arr[bad[0]]:g} is outside [{1.0 / limit:g}, "
                         f"{limit:g}]; rescale the units")
