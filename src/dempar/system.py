"""The particle system: spheres, their box, their contact law, and the step loop.

Units are whatever the caller uses consistently; the reference scenes use reduced
units (diameter 1, mass 1, gravity 1).  The contact law and the integrator follow
LAMMPS ``pair_style gran/hooke``, ``fix wall/gran hooke`` and ``fix nve/sphere``
so a scene run in both codes is the same computation.
"""

from __future__ import annotations

import functools
import math
import numbers
import os
import threading
import time
import warnings
import weakref
from dataclasses import dataclass
from typing import Union

import numpy as np

from .build import kernels as _kernels
from .threads import resolve_threads

#: Force-accumulation methods, in the order of the study plus the two textbook fixes.
METHODS: tuple[str, ...] = (
    "critical",
    "full-list",
    "critical-boundary",
    "hybrid",
    "multicolour",
    "atomic",
    "private",
)

#: the most particles a system holds (list entries carry a particle index in 27 bits)
MAX_PARTICLES = 2**27 - 1

# step() hands the kernels batches of steps that take about _BATCH_SECONDS, so that
# Ctrl-C (seen only between batches) stops a run promptly; the kernels count in an int
_FIRST_BATCH = 16
_BATCH_SECONDS = 0.1
_MAX_BATCH = 1 << 30

# the kernels' Method enum by user name ("full-list" for FULL_LIST); "unprotected",
# action-reaction without protection, races on purpose (tests only) and is hidden
_CODES = {m.name.lower().replace("_", "-"): int(m) for m in _kernels.Method}
_ALIASES = {"1": "critical", "2": "full-list", "3": "critical-boundary", "4": "hybrid",
            "5": "multicolour", "multicolor": "multicolour"}


def method_name(method: Union[str, int]) -> str:
    """Canonical name of a method given by name or by the study's number 1-5."""
    key = str(method).strip().lower()
    key = _ALIASES.get(key, key)
    if key not in _CODES:
        raise ValueError(
            f"method: unknown method {method!r}; choose one of {', '.join(METHODS)} "
            "(or the study's numbers 1-5)"
        )
    return key


def step_method(method: Union[str, int]) -> str:
    """Canonical name of a method that :meth:`ParticleSystem.step` runs (every one but
    the racy test variant)."""
    _method_code(method)
    return method_name(method)


def _method_code(method: Union[str, int], racy_ok: bool = False) -> int:
    name = method_name(method)
    if name == "unprotected" and not racy_ok:
        raise ValueError("method: 'unprotected' races on purpose (it exists to show that the race "
                         f"checks catch it); choose one of {', '.join(METHODS)}")
    return _CODES[name]


def _is_int(value) -> bool:
    """An int or numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _integer(name: str, value, lo: int) -> int:
    """``value`` as an int >= lo (numpy ints too), else a ValueError naming it."""
    if not _is_int(value) or value < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
    return int(value)


#: magnitudes at or beyond this the step takes as overflowed (the kick's test): refused
#: in positions, velocities, gravity and walls
LOST = 1e300


def _not_a_number(value) -> bool:
    """Whether ``value`` is something numpy or Python would take as a number but is not
    one here: a bool, a string, a date or time span (numpy's timedelta64 is an integer)."""
    return (isinstance(value, (bool, np.bool_, np.datetime64, np.timedelta64))
            or not isinstance(value, numbers.Real))


def _real(name: str, value) -> float:
    """``value`` as a finite float: an int, float or numpy number (not a bool or a string)."""
    if _not_a_number(value):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        x = float(value)
    except OverflowError:
        raise ValueError(f"{name} = {value!r} does not fit a double") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return x


@dataclass(frozen=True)
class Periodic:
    """A periodic axis spanning ``[lo, hi)``."""

    lo: float
    hi: float


@dataclass(frozen=True)
class Walls:
    """A non-periodic axis with an optional planar wall at ``lo`` and/or ``hi``.

    A side given as ``None`` is open.  Walls follow the pair law with the wall as a
    body of infinite mass (``m_eff = m_i``), as LAMMPS ``fix wall/gran hooke``,
    and like it a sphere feels only the nearer wall of an axis: in a slit
    narrower than its diameter it is pushed from one side at a time, not
    squeezed by both.
    """

    lo: float | None = None
    hi: float | None = None


Axis = Union[Periodic, Walls]


@dataclass(frozen=True)
class Box:
    """Boundaries per axis: :class:`Periodic` or :class:`Walls` (open by default)."""

    x: Axis = Walls()
    y: Axis = Walls()
    z: Axis = Walls()

    @property
    def axes(self) -> tuple[Axis, Axis, Axis]:
        return (self.x, self.y, self.z)


#: contact laws: LAMMPS gran/hooke and gran/hertz (ContactModel.law)
LAWS = ("hooke", "hertz")


def _omegas(kn, gamma_n, m_eff):
    """(omega_0, omega_d) of a linear spring-dashpot, numbers or arrays, without
    forming kn / m_eff (it over- or underflows for stiff or soft contacts of extreme
    masses); omega_d is 0 where the dashpot overdamps."""
    w0 = np.sqrt(kn) / np.sqrt(m_eff)
    with np.errstate(divide="ignore", over="ignore"):     # inf: overdamped
        q = np.where(w0 > 0, 0.5 * gamma_n / np.where(w0 > 0, w0, 1.0), np.inf)
    with np.errstate(invalid="ignore"):
        wd = np.where(q < 1.0, w0 * np.sqrt((1.0 - q) * (1.0 + q)), 0.0)
    return w0, wd


@dataclass(frozen=True)
class ContactModel:
    """Spring-dashpot contact, LAMMPS ``gran/hooke`` convention, or ``gran/hertz``.

    Normal force ``kn * delta - m_eff * gamma_n * v_n`` along the normal with
    ``m_eff = m_i m_j / (m_i + m_j)``.  With ``friction > 0`` (LAMMPS ``xmu``) a
    tangential force ``-m_eff * gamma_t * v_t`` capped at ``friction * |F_n|`` acts at
    the contact point and rotation is integrated.  ``gamma_t=None`` means
    ``gamma_n / 2``, LAMMPS's default for ``NULL``; a ``gamma_t`` given without
    friction is refused (it would act on nothing).

    ``law="hertz"`` multiplies the spring and both dashpots by ``sqrt(delta R_eff)``
    (``R_eff = r_i r_j / (r_i + r_j)``, a sphere's radius against a wall): a normal
    spring ``kn sqrt(R_eff) delta^(3/2)`` with ``kn`` in force per area (4/3 of the
    effective Young's modulus), as LAMMPS ``gran/hertz/history`` with ``kt = 0``.
    Its contact time depends on the impact speed, so a Hertz model has no
    :meth:`restitution`, and :meth:`contact_time` needs the speed and ``R_eff``.

    Mapping to LAMMPS: ``pair_style gran/hooke kn NULL gamma_n gamma_t friction 1``
    (``gran/hertz/history kn 0.0 ...`` for Hertz).
    """

    kn: float
    gamma_n: float
    friction: float = 0.0
    gamma_t: float | None = None
    law: str = "hooke"

    def __post_init__(self):
        for name in ("kn", "gamma_n", "friction") + (("gamma_t",) if self.gamma_t is not None else ()):
            # stored as floats: numpy scalars and ints compare and hash as the same model
            object.__setattr__(self, name, _real(f"ContactModel.{name}", getattr(self, name)))
        if self.law not in LAWS:
            raise ValueError(f"ContactModel.law must be one of {', '.join(map(repr, LAWS))}, "
                             f"got {self.law!r}")
        if self.kn <= 0:
            raise ValueError(f"ContactModel.kn must be > 0, got {self.kn}")
        if self.gamma_n < 0:
            raise ValueError(f"ContactModel.gamma_n must be >= 0, got {self.gamma_n}")
        if self.friction < 0:
            raise ValueError(f"ContactModel.friction must be >= 0, got {self.friction}")
        if self.gamma_t is not None and (not math.isfinite(self.gamma_t) or self.gamma_t < 0):
            raise ValueError(f"ContactModel.gamma_t must be finite and >= 0, got {self.gamma_t}")
        if self.gamma_t is not None and self.friction == 0:
            # gran/hooke's tangential force is capped at friction |F_n|: without friction
            # there is none, and a gamma_t given is a friction forgotten (as scene files say)
            raise ValueError(f"ContactModel.gamma_t = {self.gamma_t:g} is only used with "
                             "friction > 0: give friction > 0, or leave gamma_t out")
        if self.friction > 0 and self.tangential_damping == 0:
            # gran/hooke's tangential force is the dashpot capped at friction |F_n|: none
            # at all, while rotation would still be integrated and paid for
            raise ValueError(f"ContactModel.friction = {self.friction:g} with gamma_t = 0"
                             f"{' (gamma_n / 2, as gamma_t is not given)' if self.gamma_t is None else ''}"
                             " gives no tangential force: give gamma_t > 0, or friction = 0")

    @property
    def has_friction(self) -> bool:
        return self.friction > 0.0

    @property
    def tangential_damping(self) -> float:
        """gamma_t actually used (gamma_n / 2 when not given)."""
        return 0.5 * self.gamma_n if self.gamma_t is None else float(self.gamma_t)

    def _frequencies(self, m_eff) -> tuple[float, float]:
        """(omega_0, omega_d) for effective mass m_eff, without forming kn / m_eff (it
        over- or underflows for stiff or soft contacts of extreme masses)."""
        m = _real("m_eff", m_eff)
        if not m > 0:
            raise ValueError(f"m_eff must be > 0, got {m_eff!r}")
        w0, wd = _omegas(self.kn, self.gamma_n, m)
        return float(w0), float(wd)

    def _stable_dt(self, masses: np.ndarray, radii: np.ndarray,
                   fixed: np.ndarray | None) -> float:
        """The largest accepted dt of spheres ``masses``, ``radii`` (``fixed`` held).

        Hooke: :meth:`max_stable_dt` of the lightest moving sphere.  Hertz: every
        contact of a moving sphere i (a pair, a fixed sphere or a wall) has m_eff >=
        m_i / 2 and R_eff delta <= r_i^2 / 2 at the deepest overlap the kernels
        accept, so the bound is the worst over moving spheres of the linear law
        that stiff and damped (not the lightest mass with the largest radius of
        all, which a large fixed obstacle made 100 times too strict).
        """
        if masses.size == 0:
            return math.inf
        m, r = _moving(fixed, masses, radii)
        if not self.hertz:
            return self.max_stable_dt(float(m.min()))
        scale = r / math.sqrt(2.0)
        w0, wd = _omegas(1.5 * self.kn * scale, self.gamma_n * scale, 0.5 * m)
        # the damped frequency, or the undamped one where the dashpot overdamps
        limit = math.pi / float(np.where(wd > 0, wd, w0).max()) / 10.0
        if self.gamma_n > 0:
            limit = min(limit, 0.25 / (self.gamma_n * float(scale.max())))
        if self.has_friction:
            limit = min(limit, 1.0 / 3.5 / (self.tangential_damping * float(scale.max())))
        return limit

    @property
    def hertz(self) -> bool:
        return self.law == "hertz"

    def contact_time(self, m_eff: float, *, speed: float | None = None,
                     radius: float | None = None) -> float:
        """Duration of a head-on contact, pi / omega_d (pi / omega_0 when overdamped).

        Hertz: the undamped duration at impact ``speed`` (the relative normal
        speed) for effective radius ``radius`` (both needed), 2.9432 d / speed with
        d = (5 m_eff speed^2 / (4 kn sqrt(R_eff)))^(2/5) the deepest overlap.
        """
        if self.hertz:
            if speed is None or radius is None:
                raise ValueError("contact_time: a Hertz contact lasts a time that depends on "
                                 "the impact speed: give speed= and radius= (R_eff)")
            m, v, r = (_real(k, x) for k, x in (("m_eff", m_eff), ("speed", speed),
                                                ("radius", radius)))
            if not (m > 0 and v > 0 and r > 0):
                raise ValueError(f"contact_time: m_eff, speed and radius must be > 0, got "
                                 f"{m_eff!r}, {speed!r}, {radius!r}")
            deepest = (1.25 * m * v * v / (self.kn * math.sqrt(r))) ** 0.4
            # 2 (2/5) B(2/5, 1/2): twice the time to the deepest overlap, in its units
            return 0.8 * math.gamma(0.4) * math.sqrt(math.pi) / math.gamma(0.9) * deepest / v
        if speed is not None or radius is not None:
            raise ValueError("contact_time: speed and radius are for a Hertz model; a "
                             "linear contact lasts the same at every speed")
        w0, wd = self._frequencies(m_eff)
        w = wd if wd > 0 else w0
        return math.pi / w if w > 0 else math.inf

    def max_stable_dt(self, min_mass: float, max_radius: float | None = None) -> float:
        """Largest accepted time step for particles of at least ``min_mass``.

        min(t_c / 10, 0.25 / gamma_n), and with friction 1 / (3.5 gamma_t), with
        ``t_c`` the contact time of the stiffest contact (effective mass half the
        lightest particle's); see :meth:`ParticleSystem.max_stable_dt`.  Hertz
        (``max_radius`` the largest radius, needed): the same for the linear law of
        its deepest accepted overlap, half a radius, where the tangent stiffness is
        1.5 kn r / sqrt(2) and the dashpots are r / sqrt(2) times theirs.
        """
        if self.hertz:
            if max_radius is None:
                raise ValueError("max_stable_dt: a Hertz law stiffens with the overlap; "
                                 "give max_radius=, the largest radius")
            m, r = _real("min_mass", min_mass), _real("max_radius", max_radius)
            if not (m > 0 and r > 0):
                raise ValueError(f"min_mass and max_radius must be > 0, got {min_mass!r}, "
                                 f"{max_radius!r}")
            return self._stable_dt(np.array([m]), np.array([r]), None)
        m = _real("min_mass", min_mass)
        if not m > 0:
            raise ValueError(f"min_mass must be > 0, got {min_mass!r}")
        limit = self.contact_time(0.5 * m) / 10.0
        if self.gamma_n > 0:
            limit = min(limit, 0.25 / self.gamma_n)
        if self.has_friction:
            limit = min(limit, 1.0 / 3.5 / self.tangential_damping)     # 3.5 gamma_t may overflow
        return limit

    def restitution(self, m_eff: float) -> float:
        """Normal coefficient of restitution exp(-pi beta / omega_d) (0 when overdamped).

        A Hertz law's depends on the impact speed: a ValueError."""
        if self.hertz:
            raise ValueError("restitution: a Hertz contact's depends on the impact speed "
                             "(measure it: docs/accuracy.md)")
        _, wd = self._frequencies(m_eff)
        if wd == 0:
            return 0.0
        return math.exp(-math.pi * 0.5 * self.gamma_n / wd)


class SimulationError(RuntimeError):
    """A run stopped because the state became unphysical.

    ``step`` is the step after which it stopped (the system holds the consistent
    state at the end of that step), ``particles`` the caller ids involved, and
    ``reason`` one of ``"overlap"`` (a pair deeper than half the smaller radius),
    ``"wall overlap"`` (a sphere deeper than half its radius in a wall),
    ``"escaped"`` (a centre beyond a wall), ``"too fast"`` (a sphere moved more
    than the smallest diameter in one step, far enough for two spheres to pass
    through each other unseen) or ``"nonfinite"`` (a velocity or coordinate
    overflowed).  A step that runs out of memory raises MemoryError and leaves a
    failure of reason ``"out of memory"`` (the step stopped half done), which the
    next step reports as this error.
    """

    def __init__(self, message: str, step: int, particles: tuple[int, ...], reason: str):
        super().__init__(message)
        self.step = step
        self.particles = particles
        self.reason = reason

    def __reduce__(self):
        # pickled with its fields (a process pool hands a worker's failure back so)
        return (type(self), (str(self), self.step, self.particles, self.reason))


def _bool_mask(name: str, value, n: int) -> np.ndarray:
    """``value`` as an (n,) bool array (a copy); [] for n = 0."""
    _refuse_masked(name, value)
    a = np.asarray(value)
    if a.size == 0 and a.shape == (n,):
        return np.zeros(n, dtype=bool)     # [] reads as float
    if a.dtype != np.bool_:
        raise ValueError(f"{name}: expected a boolean mask of shape ({n},), got dtype {a.dtype}"
                         " (for indices k use: mask = np.zeros(n, bool); mask[k] = True)")
    if a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    return a.copy()


def _fixed_mask(fixed, n: int) -> np.ndarray | None:
    """The ``fixed`` argument as an (n,) bool array, or None when no sphere is fixed."""
    if fixed is None:
        return None
    a = _bool_mask("fixed", fixed, n)
    return a if a.any() else None


def _refuse_moving(held: np.ndarray | None, v: np.ndarray, w: np.ndarray | None,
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


def _refuse_masked(name: str, value) -> None:
    """A masked array's hidden entries would become values: refuse any masked one."""
    if np.ma.isMaskedArray(value) and np.ma.getmaskarray(value).any():
        k = np.argwhere(np.ma.getmaskarray(value))[0]
        raise ValueError(f"{name}[{', '.join(map(str, k))}] is masked: give every value "
                         "(np.ma.filled(a, v) fills the masked ones)")


#: whether each element of an object array is a bool (in a C loop)
_IS_BOOL = np.frompyfunc(lambda e: isinstance(e, (bool, np.bool_)), 1, 1)


def _array(name: str, value, shape_tail: tuple[int, ...], n: int | None,
           scalar_ok: bool = False) -> np.ndarray:
    _refuse_masked(name, value)
    try:
        raw = np.asarray(value)
        if scalar_ok and raw.ndim == 0 and not shape_tail and n is not None:
            # one value for every particle (radii=0.5)
            raw = np.full(n, raw)
        kind = raw.dtype.kind
        if kind == "O" and any(_not_a_number(e) for e in raw.flat):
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


def _vector3(name: str, value) -> np.ndarray:
    """Three finite real numbers (a (1, 3) or (3, 1) array is not taken as one)."""
    _refuse_masked(name, value)
    try:
        raw = np.asarray(value, dtype=object)
    except ValueError:
        raw = None
    if raw is None or raw.shape != (3,):
        raise ValueError(f"{name}: expected 3 components, got {value!r}")
    g = np.array([_real(f"{name}[{k}]", c) for k, c in enumerate(raw)])
    if (np.abs(g) >= LOST).any():
        raise ValueError(f"{name}: {g.tolist()} is beyond +-1e300; rescale the units")
    return g


def _positive(name: str, arr: np.ndarray, limit: float) -> None:
    bad = np.flatnonzero(arr <= 0)
    if bad.size:
        raise ValueError(f"{name}[{bad[0]}] = {arr[bad[0]]} must be > 0")
    # products such as m_i m_j or r^3 must stay finite and nonzero in double precision
    bad = np.flatnonzero((arr > limit) | (arr < 1.0 / limit))
    if bad.size:
        raise ValueError(f"{name}[{bad[0]}] = {arr[bad[0]]:g} is outside [{1.0 / limit:g}, "
                         f"{limit:g}]; rescale the units")


def _check_inside(name: str, box: "Box", x: np.ndarray, r: np.ndarray,
                  ids: np.ndarray | None = None) -> None:
    """Refuse a particle centre beyond a wall, or nearer to it than half its radius,
    or more than 2**30 box lengths from a periodic axis's box (``ids``: the numbers
    to name rows by, default their index).

    The second is an overlap deeper than a pair may have (the kernels stop a run
    there too); a centre on the wall would have no normal to be pushed back along.
    The third would overflow the box-crossing count (:attr:`ParticleSystem.images`).
    """
    for col, (axis, ax) in enumerate(zip("xyz", box.axes)):
        if isinstance(ax, Periodic) and x.shape[0]:
            far = np.flatnonzero(np.abs(x[:, col] - ax.lo) > 2.0**30 * (ax.hi - ax.lo))
            if far.size:
                k = int(far[0])
                raise ValueError(f"{name}[{k if ids is None else int(ids[k])}, {col}] = {x[k, col]} is more than 2**30 box "
                                 f"lengths from the periodic {axis} axis [{ax.lo}, {ax.hi}): its "
                                 "box crossings would not fit the image count; give a "
                                 "position nearer the box")
        if not isinstance(ax, Walls) or x.shape[0] == 0:
            continue
        for side, wall, sign in (("below", ax.lo, 1.0), ("above", ax.hi, -1.0)):
            if wall is None:
                continue
            d = sign * (x[:, col] - wall)
            k = int(np.argmin(d))
            if d[k] < 0:
                raise ValueError(f"{name}[{k if ids is None else int(ids[k])}, {col}] = {x[k, col]} is {side} the {axis} wall "
                                 f"at {wall}")
            # the kernels' test, d^2 < r^2 / 4, so that both sides agree to the last bit
            with np.errstate(over="ignore"):      # a far wall's d^2 is inf: not deep
                deep = np.flatnonzero(d * d < 0.25 * r * r)
            if deep.size:
                k = int(deep[0])
                raise ValueError(f"{name}[{k if ids is None else int(ids[k])}, {col}] = {x[k, col]} is {d[k]:.4g} from the {axis} "
                                 f"wall at {wall}, less than half its radius {r[k]:g}: a sphere "
                                 "may overlap a wall by at most half its radius, as a pair may")


class OverlapError(ValueError):
    """Positions refused because two spheres overlap by more than half the smaller radius.

    Raised by the constructor, the ``positions`` setter and :meth:`ParticleSystem.from_state`
    before anything changes.  ``particles`` is the pair (caller ids), ``depth`` the overlap.
    Such a pair is far past what the contact law is meant for (a pair that deep in a run
    stops it too): move the spheres apart or make them smaller.
    """

    def __init__(self, message: str, particles: tuple[int, int], depth: float):
        super().__init__(message)
        self.particles, self.depth = particles, depth

    def __reduce__(self):
        return (type(self), (str(self), self.particles, self.depth))

    @classmethod
    def of(cls, where: str, a: int, b: int, depth: float, advice: str) -> "OverlapError":
        """The refusal of pair (a, b) found in ``where``, lower id first."""
        a, b = min(a, b), max(a, b)
        return cls(f"{where}: particles {a} and {b} overlap by {depth:.4g}, more than half the "
                   f"smaller radius; {advice}", (a, b), depth)


#: what an OverlapError from a state says: no system can hold it
_FAILED_STATE = ("what a failed step (a SimulationError 'overlap') leaves, and it cannot be "
                 "restored; use a state from before the failure")


def _refuse_escaped(state: dict, box: "Box", n: int) -> None:
    """Refuse a state whose particles (now or at the last list build) lie beyond a wall:
    what a step that raised SimulationError 'escaped' leaves, and no system can hold."""
    ids = np.asarray(state.get("ids", ()))
    caller = ids.shape == (n,) and np.array_equal(np.sort(ids), np.arange(n))
    r = _array("state radius", state["radius"], (), n)
    if caller:
        r = r[np.argsort(ids)]
    for key in ("x", "x0"):
        x = _array(f"state {key}", state[key], (3,), n)
        if caller:
            # rows in the caller's order, so that a message names the caller's particle
            x = x[np.argsort(ids)]
        try:
            _check_inside(f"state {key}", box, x, r)
        except ValueError as exc:
            raise ValueError(f"{exc}; that is what a failed step (a SimulationError 'escaped' "
                             "or 'wall overlap') leaves, and it cannot be restored, "
                             "copied or checkpointed: use a state from before the failure") from None


def _serialised(method):
    """Run ``method`` holding the system's lock: the kernels release the GIL, and two
    threads' calls on one system must not overlap (they wait for each other)."""
    @functools.wraps(method)
    def locked(self, *args, **kwargs):
        with self._lock:
            if self._forked_mid_call:
                raise RuntimeError(
                    "dempar: this process was forked while another thread was in a call on "
                    "this system, which the child holds half done; it cannot be used here: "
                    "fork before the threads start, or use multiprocessing.get_context('spawn')")
            return method(self, *args, **kwargs)
    return locked


#: every live system, so that a forked child can tell those a thread was in when
#: the fork left that thread behind (their locks would never be released)
_SYSTEMS: "weakref.WeakSet[ParticleSystem]" = weakref.WeakSet()


def _after_fork_in_child() -> None:
    for system in list(_SYSTEMS):
        if system._lock.acquire(blocking=False):
            system._lock.release()
        else:
            system._lock = threading.RLock()
            system._forked_mid_call = True


os.register_at_fork(after_in_child=_after_fork_in_child)


def _contact_law(contact: "ContactModel", d: np.ndarray, radsum: np.ndarray, vr: np.ndarray,
                meff: np.ndarray, wr: np.ndarray | None = None,
                reff: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The kernels' contact law (LAMMPS gran/hooke) on M contacts, in numpy.

    ``d`` (M, 3) the branch vectors from the second body to the first, ``radsum``
    (M,) the distance at which they touch, ``vr`` (M, 3) the first's velocity minus
    the second's, ``meff`` (M,) the effective masses and, with friction, ``wr``
    (M, 3) the rotational term (r_1 w_1 + r_2 w_2) / |d|, and for Hertz ``reff`` (M,)
    the effective radii.  A wall is a second body at rest with radius 0 and
    infinite mass (R_eff the sphere's radius).  Returns the force on the first body
    (M, 3) and its tangential part (M, 3), zero without ``wr``.
    """
    rsq = np.einsum("ij,ij->i", d, d)
    rr = np.sqrt(rsq)
    vnnr = np.einsum("ij,ij->i", vr, d)
    ccel = contact.kn * (radsum - rr) / rr - meff * contact.gamma_n * vnnr / rsq
    ph = np.sqrt((radsum - rr) * reff) if contact.hertz else 1.0
    ccel = ccel * ph
    f = d * ccel[:, None]
    ft = np.zeros_like(d)
    if wr is not None:
        vt = vr - d * (vnnr / rsq)[:, None]
        vtr = vt - np.cross(wr, d)
        vrel = np.sqrt(np.einsum("ij,ij->i", vtr, vtr))
        cap = contact.friction * np.abs(ccel * rr)
        fs = meff * contact.tangential_damping * ph * vrel
        with np.errstate(invalid="ignore", divide="ignore"):
            k = np.where(vrel != 0, np.minimum(cap, fs) / vrel, 0.0)
        ft = -k[:, None] * vtr
    return f + ft, ft


def _moving(fixed: np.ndarray | None, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """The rows of ``arrays`` of the spheres that move (all of them when every one is
    fixed, as all are then at rest): what the stable time step follows."""
    if fixed is None or fixed.all():
        return arrays
    return tuple(a[~fixed] for a in arrays)


def _lightest_moving(masses: np.ndarray, fixed: np.ndarray | None) -> float:
    """The smallest mass of a sphere that moves: the stiffest contact's m_eff is half
    of it, whatever the fixed spheres weigh."""
    return float(_moving(fixed, masses)[0].min())


def _pair_meff(m: np.ndarray, fixed: np.ndarray | None, i: np.ndarray,
               j: np.ndarray) -> np.ndarray:
    """Effective masses of pairs (i, j): m_i m_j / (m_i + m_j), or against a fixed
    sphere the other's mass (the kernels' rule; two fixed spheres are at rest)."""
    meff = m[i] * m[j] / (m[i] + m[j])
    if fixed is not None:
        meff = np.where(fixed[i] & ~fixed[j], m[j], np.where(fixed[j] & ~fixed[i], m[i], meff))
    return meff


class ParticleSystem:
    """Spheres in a box under a contact law, advanced by velocity-Verlet.

    Parameters
    ----------
    positions : (N, 3) array
    radii : (N,) array, > 0, or one number for every sphere
    masses : (N,) array, > 0, or one number; or give ``density`` instead (mass =
        density * volume)
    velocities, angular_velocities : (N, 3) arrays, default zero (angular only with friction)
    box : :class:`Box`
    contact : :class:`ContactModel`
    gravity : acceleration 3-vector
    dt : time step; must not exceed :meth:`max_stable_dt`
    skin : neighbour-list skin (distance); default 0.3 x mean diameter
    fixed : (N,) boolean mask of spheres held in place (a rough base, an obstacle),
        as LAMMPS ``fix freeze``: they never move, other spheres feel them as a body
        of infinite mass (a pair's ``m_eff`` is the moving sphere's mass), and
        :attr:`forces` reports the total force on them (contacts, walls, gravity).
        They start and stay at rest: a nonzero velocity for one is refused.

    All arrays go in and come out in the caller's particle order; internally the
    particles are reordered by cell at each neighbour-list rebuild.  Calls on one
    system from several Python threads are serialised (each waits for the other);
    separate systems run in parallel.  ``copy.copy``, ``copy.deepcopy`` and pickle
    give independent systems that continue bit for bit (see :meth:`copy`).
    """

    # a misspelt or made-up attribute (``s.dT = 1e-5``, ``s.threads = 4``) raises
    # AttributeError instead of being stored and silently ignored
    __slots__ = ("_lock", "_box", "_contact", "_radii", "_masses", "_fixed", "_gravity", "_skin",
                 "_dt", "_time0", "_steps0", "_engine", "_forces_valid", "_kept", "_failure",
                 "_forked_mid_call", "__weakref__")

    def __setattr__(self, name: str, value) -> None:
        try:
            object.__setattr__(self, name, value)
        except AttributeError:
            if name.startswith("_") or hasattr(type(self), name):
                raise
            raise AttributeError(
                f"ParticleSystem has no attribute {name!r}: what can be set is positions, "
                "velocities, angular_velocities, fixed, gravity, contact and dt; method and threads "
                "are arguments of step(); the box, radii, masses and skin are fixed when the "
                "system is made") from None

    def __init__(self, positions, radii, masses=None, velocities=None,
                 angular_velocities=None, *, box: Box = Box(), contact: ContactModel,
                 gravity=(0.0, 0.0, 0.0), dt: float, skin: float | None = None,
                 density: float | None = None, fixed=None):
        self._lock = threading.RLock()
        self._forked_mid_call = False
        _SYSTEMS.add(self)
        x = _array("positions", positions, (3,), None)
        n = x.shape[0]
        if n > MAX_PARTICLES:
            raise ValueError(f"positions: at most {MAX_PARTICLES} particles are supported, got {n}")
        r = _array("radii", radii, (), n, scalar_ok=True)
        _positive("radii", r, 1e75)
        if (masses is None) == (density is None):
            raise ValueError("give exactly one of masses or density")
        if masses is None:
            if not (density := _real("density", density)) > 0:
                raise ValueError(f"density must be a finite number > 0, got {density!r}")
            m = density * (4.0 / 3.0) * math.pi * r**3
            _positive("masses (density x volume)", m, 1e150)
        else:
            m = _array("masses", masses, (), n, scalar_ok=True)
            _positive("masses", m, 1e150)
        v = np.zeros((n, 3)) if velocities is None else _array("velocities", velocities, (3,), n)
        held = _fixed_mask(fixed, n)
        if not isinstance(contact, ContactModel):
            raise ValueError(f"contact must be a ContactModel, got {type(contact).__name__}")
        if not isinstance(box, Box):
            raise ValueError(f"box must be a Box, got {type(box).__name__}")
        if angular_velocities is not None and not contact.has_friction:
            raise ValueError("angular_velocities: only meaningful with friction > 0 (a "
                             "frictionless scene carries no rotation)")
        w = None
        if contact.has_friction:
            w = np.zeros((n, 3)) if angular_velocities is None else _array(
                "angular_velocities", angular_velocities, (3,), n)
        _refuse_moving(held, v, w, None)
        g = _vector3("gravity", gravity)
        if skin is None:
            skin = 0.3 * float(2.0 * r.mean()) if n else 0.3
        if not (skin := _real("skin", skin)) > 0:
            raise ValueError(f"skin must be a finite number > 0, got {skin!r}")
        if n and skin > 10.0 * 2.0 * float(r.max()):
            # every pair within the skin is a list entry: N^2 / 2 of them for a skin
            # beyond the bed's extent (8,000 spheres: 0.6 GB)
            warnings.warn(f"skin = {skin:g} is more than 10 largest diameters: the neighbour "
                          "list holds every pair that close (memory and time grow as their "
                          "number); 0.1-1 diameter is usual", RuntimeWarning, stacklevel=2)
        self._box = box
        self._contact = contact
        self._radii = r.copy()
        self._masses = m.copy()
        self._fixed = held
        self._gravity = g
        self._skin = float(skin)
        dt = self._check_dt(dt)
        edge = 2.0 * (float(r.max()) if n else 0.0) + skin
        periodic, has_lo, has_hi, lo, hi = [], [], [], [], []
        for name, ax, col in zip("xyz", box.axes, range(3)):
            if isinstance(ax, Periodic):
                a_lo, a_hi = (_real(f"box.{name}.{k}", getattr(ax, k)) for k in ("lo", "hi"))
                # the length too: -1e308..1e308 overflows it, and contacts were then missed
                if not (a_hi > a_lo and math.isfinite(a_hi - a_lo)):
                    raise ValueError(f"box.{name}: periodic bounds need hi > lo and a finite "
                                     f"length hi - lo, got {ax}")
                if a_hi - a_lo < 3.0 * edge:
                    raise ValueError(
                        f"box.{name}: periodic length {a_hi - a_lo:g} is shorter than 3 cells of "
                        f"{edge:g} (largest diameter + skin); enlarge the box or reduce the skin")
                periodic.append(True); has_lo.append(False); has_hi.append(False)
                lo.append(a_lo); hi.append(a_hi)
            elif isinstance(ax, Walls):
                for side, val in (("lo", ax.lo), ("hi", ax.hi)):
                    if val is not None and abs(_real(f"box.{name}.{side} (or None)", val)) >= LOST:
                        raise ValueError(f"box.{name}.{side} = {val!r} is beyond +-1e300; "
                                         "rescale the units")
                if ax.lo is not None and ax.hi is not None and ax.hi <= ax.lo:
                    raise ValueError(f"box.{name}: wall hi={ax.hi} must be above lo={ax.lo}")
                periodic.append(False); has_lo.append(ax.lo is not None)
                has_hi.append(ax.hi is not None)
                lo.append(float(ax.lo) if ax.lo is not None else 0.0)
                hi.append(float(ax.hi) if ax.hi is not None else 0.0)
            else:
                raise ValueError(f"box.{name} must be Periodic or Walls, got {ax!r}")
        _check_inside("positions", box, x, r)
        if n:
            far = float(np.abs(x).max())
            if np.spacing(far) > 1e-8 * 2.0 * float(r.min()):
                # 1e15 away from the origin a unit sphere's position is kept to 1/8
                warnings.warn(f"coordinates reach {far:g}, where a double resolves only "
                              f"{np.spacing(far):.3g} ({np.spacing(far) / (2.0 * float(r.min())):.2g} "
                              "of the smallest diameter): positions and each step's small "
                              "displacements are rounded; put the origin near the spheres",
                              RuntimeWarning, stacklevel=2)
        self._dt = dt
        # time = _time0 + (steps - _steps0) dt: steps x dt until the dt setter is used
        self._time0, self._steps0 = 0.0, 0
        self._engine = _kernels.Engine(
            x, v, r, m, w, periodic, has_lo, has_hi, lo, hi,
            float(contact.kn), float(contact.gamma_n), float(contact.friction),
            contact.tangential_damping, g, dt, self._skin, held, contact.hertz)
        code, a, b, val = self._engine.pop_error()
        if code == _kernels.ERR_OVERLAP:
            # apart in the coordinates given, they may touch through a periodic face
            # (a lattice or region wider than the box): say so
            faces = [name for k, name in enumerate("xyz") if periodic[k]
                     and abs(x[a, k] - x[b, k]) > 0.5 * (hi[k] - lo[k])]
            across = (f" (they touch across the periodic {' and '.join(faces)} "
                      f"face{'s' * (len(faces) > 1)}: the spheres given span more than the box)"
                      if faces else "")
            raise OverlapError.of("positions", a, b, val,
                                  "move them apart (or make them smaller)" + across)
        self._forces_valid = False
        # the forces (and torques) the next step starts from, while compute_forces's
        # fresh ones are on show; None when the stored ones are those
        self._kept: tuple | None = None
        # the SimulationError of the last step, until a setter changes the state
        self._failure: SimulationError | None = None

    # ---------------------------------------------------------------- checks

    def max_stable_dt(self) -> float:
        """Largest accepted time step: min(t_c / 10, 0.25 / gamma_n), and with
        friction also 1 / (3.5 gamma_t).

        ``t_c`` is the contact time of the stiffest contact (the smallest effective
        mass, half the lightest moving particle's: against a fixed sphere m_eff is
        the moving one's mass), so every collision is resolved by at least 10
        steps.  The dashpot is explicit: a sphere with z contacts damps at a rate up to ~z gamma_n / 2 (about 4 gamma_n in a 12-contact crystal), and
        ``0.25 / gamma_n`` keeps that rate times dt well inside velocity-Verlet's
        stable range.  The tangential dashpot turns a sphere as well as sliding it,
        so it damps a contact's slip at 3.5 gamma_t (m_eff (1/m_i + 1/m_j) plus the
        two spins' r^2 / I = 2.5 / m); beyond dt = 1 / (3.5 gamma_t) the slip
        overshoots each step and, capped by friction |F_n|, flips sign every step
        without ever settling into rolling.  With the default gamma_t = gamma_n / 2
        this bound is looser than 0.25 / gamma_n.  Hertz: the same bounds for each
        moving sphere i of the linear law as stiff and as damped as the Hertz law at
        the deepest overlap accepted (R_eff delta <= r_i^2 / 2, m_eff >= m_i / 2),
        the worst of them.  Accuracy wants more: see docs/accuracy.md.
        """
        if self._masses.size == 0:
            return math.inf
        return self._contact._stable_dt(self._masses, self._radii, self._fixed)

    def _check_dt(self, dt, contact: "ContactModel | None" = None, fixed=False) -> float:
        """``dt`` as a float, refused beyond the stable limit (of ``contact`` and the
        fixed mask ``fixed`` if given)."""
        if _real("dt", dt) <= 0:
            raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
        held = self._fixed if fixed is False else fixed
        limit = (contact or self._contact)._stable_dt(self._masses, self._radii, held)
        if dt > limit:
            raise ValueError(
                f"dt = {float(dt)!r} exceeds the stable limit {float(limit)!r} (contact time / 10 of the "
                "stiffest contact, 0.25 / gamma_n, or with friction 1 / (3.5 gamma_t)"
                f"{'; Hertz: at an overlap of half a radius' if (contact or self._contact).hertz else ''}"
                "); use a smaller time step")
        return float(dt)

    # ---------------------------------------------------------------- state

    @property
    def n(self) -> int:
        """Number of particles."""
        return self._engine.n

    @property
    def box(self) -> Box:
        return self._box

    @property
    def contact(self) -> ContactModel:
        return self._contact

    @contact.setter
    @_serialised
    def contact(self, value: ContactModel) -> None:
        """A new contact law from the next step on (forces are recomputed first).

        Friction can change but not be turned on or off (that decides whether the
        system stores rotation: build a new system), and dt must be stable under it.
        """
        if not isinstance(value, ContactModel):
            raise ValueError(f"contact must be a ContactModel, got {type(value).__name__}")
        if value.has_friction != self._contact.has_friction:
            raise ValueError(f"contact: friction {self._contact.friction:g} -> {value.friction:g} "
                             "turns friction on or off, which decides whether rotation is "
                             "stored; build a new ParticleSystem for that")
        try:
            self._check_dt(self._dt, value)
        except ValueError as exc:
            raise ValueError(f"contact: {exc} (lower dt first)") from None
        self._set_model(value, self._gravity, self._dt)
        self._contact = value
        # a failed step's state stays refused: the new law does not undo the step
        self._forces_valid, self._kept = False, None

    @property
    def gravity(self) -> np.ndarray:
        return self._gravity.copy()

    @gravity.setter
    @_serialised
    def gravity(self, value) -> None:
        """A new gravity 3-vector from the next step on (forces are recomputed first)."""
        g = _vector3("gravity", value)
        self._set_model(self._contact, g, self._dt)
        self._gravity = g
        self._forces_valid, self._kept = False, None

    @property
    def dt(self) -> float:
        return self._dt

    @dt.setter
    @_serialised
    def dt(self, value) -> None:
        """A new time step from the next step on; :attr:`time` goes on from where it is."""
        dt = self._check_dt(value)
        self._set_model(self._contact, self._gravity, dt)
        self._time0, self._steps0 = self.time, self._engine.steps_total
        self._dt = dt

    def _set_model(self, contact: ContactModel, gravity: np.ndarray, dt: float) -> None:
        self._engine.set_model(float(contact.kn), float(contact.gamma_n), float(contact.friction),
                               contact.tangential_damping, gravity, dt, contact.hertz)

    @property
    def skin(self) -> float:
        return self._skin

    @property
    def time(self) -> float:
        """Simulated time advanced so far (steps x dt, whatever the split into calls;
        after a change of :attr:`dt`, the time then plus the steps since x dt)."""
        return self._time0 + (self._engine.steps_total - self._steps0) * self._dt

    @property
    def steps_done(self) -> int:
        """Steps advanced so far, counted by the engine as they are done."""
        return self._engine.steps_total

    @property
    @_serialised
    def positions(self) -> np.ndarray:
        """(N, 3) copy, periodic coordinates wrapped into the box."""
        return self._engine.positions()

    @positions.setter
    @_serialised
    def positions(self, value) -> None:
        x = _array("positions", value, (3,), self.n)
        _check_inside("positions", self._box, x, self._radii)
        if self._failure is not None:
            # a failed step's state (the new positions may be what fixes it) cannot be
            # rebuilt to undo a refusal or an error below: build the new state on a
            # new engine and swap it in whole, once it stands
            try:
                new = ParticleSystem(x, self._radii, self._masses, self._engine.velocities(),
                                     self._engine.angular_velocities(), box=self._box,
                                     contact=self._contact, gravity=self._gravity, dt=self._dt,
                                     skin=self._skin, fixed=self._fixed)
            except OverlapError as exc:
                raise OverlapError.of("positions", *exc.particles, exc.depth,
                                      "the positions were not changed") from None
            new._engine.set_steps_total(self._engine.steps_total)
            new._engine.set_counters(self._engine.counters())
            self._engine.take_state(new._engine)
            self._forces_valid, self._kept, self._failure = False, None, None
            return
        # an overlap is only found by the list build, after the copy: keep what
        # puts the old state back exactly (the engine's arrays, list and order, and
        # the forces on show if compute_forces replaced the stepping ones)
        before, counters = self._state(), self._engine.counters()
        shown = (self._engine.forces(), self._engine.torques()) if self._kept else None
        try:
            self._engine.set_positions(x)
            code, a, b, val = self._engine.pop_error()
        except BaseException:
            # out of memory, or Ctrl-C as the build returned: nothing half set
            self._undo(before, counters, shown)
            raise
        if code == _kernels.ERR_OVERLAP:
            self._undo(before, counters, shown)
            raise OverlapError.of("positions", a, b, val, "the positions were not changed")
        self._forces_valid, self._kept, self._failure = False, None, None

    @_serialised
    def remove(self, which) -> np.ndarray:
        """Take the spheres of the (N,) bool mask ``which`` out of the system.

        The others keep their order and are numbered 0..N'-1; the return value is
        their old indices, so that ``old_array[kept]`` lines up with the new
        numbering.  Positions, velocities, spins, image counts, fixed flags, the
        step count, time, dt and the settings carry on; the neighbour list and the
        forces are made afresh (the next step evaluates them), so from here the
        trajectory parts from the one the whole system would have followed.  For
        spheres that left the region of interest (LAMMPS ``delete_atoms``), also
        a sphere that a failed step ('escaped') put beyond a wall: once removed,
        the rest steps on.  A bad mask, or a rest that no system can hold (an
        overlap beyond half a radius left by a failed step), is refused with
        nothing changed.
        """
        n = self.n
        gone = _bool_mask("remove", which, n)
        kept = np.flatnonzero(~gone)
        if kept.size == n:
            return kept        # nothing to remove: the run goes on as it was
        x_all = self._engine.positions()
        if kept.size:
            # a sphere left beyond a wall (a failed step's), named by its number now
            try:
                _check_inside("positions", self._box, x_all[kept], self._radii[kept], kept)
            except ValueError as exc:
                raise ValueError(f"remove: the spheres left cannot make a system ({exc}); "
                                 "nothing was removed") from None
        v = self._engine.velocities()[kept]
        w = self._engine.angular_velocities()
        with np.errstate(invalid="ignore"):    # a non-finite sphere's count, dropped here
            images = self._engine.images()[kept]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                new = ParticleSystem(x_all[kept], self._radii[kept], self._masses[kept], v,
                                     None if w is None else w[kept], box=self._box,
                                     contact=self._contact, gravity=self._gravity, dt=self._dt,
                                     skin=self._skin,
                                     fixed=None if self._fixed is None else self._fixed[kept])
            except OverlapError as exc:
                a, b = (int(kept[k]) for k in exc.particles)
                raise OverlapError.of("remove: the spheres left", a, b, exc.depth,
                                      "nothing was removed") from None
            except ValueError as exc:
                # (a non-finite velocity a failed step left in a sphere kept)
                raise ValueError(f"remove: the spheres left cannot make a system ({exc}, "
                                 "numbered among the spheres left); nothing was removed") from None
        for c in caught:
            # what the spheres left make of the settings (a skin now wide for them)
            warnings.warn(f"remove: {c.message}", c.category, stacklevel=3)
        if images.any():
            # the new system counted none (its positions are wrapped): give it these
            st = new._engine.state_arrays()
            st["image"] = images[st["ids"]].astype(np.int32)
            new._engine.load_state_arrays(st)
        new._engine.set_steps_total(self._engine.steps_total)
        new._engine.set_counters(self._engine.counters())
        self._engine.take_state(new._engine)
        self._radii, self._masses, self._fixed = new._radii, new._masses, new._fixed
        self._forces_valid, self._kept, self._failure = False, None, None
        return kept

    def _undo(self, before: dict, counters: tuple, shown: tuple | None) -> None:
        """Put back the state, counters and forces on show from before a refused change."""
        self._restore(before, counters)
        if shown is not None:
            self._engine.set_forces(*shown)

    def _restore(self, state: dict, counters: tuple) -> None:
        """Put back a state of this system from :meth:`get_state` and its engine's
        counters (rebuilds, timings) after a refused change."""
        # into the same engine object, which callers of .engine may hold
        self._engine.take_state(ParticleSystem.from_state(state)._engine)
        self._engine.set_counters(counters)

    @property
    @_serialised
    def unwrapped_positions(self) -> np.ndarray:
        """(N, 3) positions as if no periodic axis had wrapped them, for displacements.

        :attr:`positions` plus :attr:`images` x the box length (the same as
        :attr:`positions` in a box without periodic axes).  Displacements over a run, such as a mean-squared displacement, are differences
        of these.  Setting :attr:`positions` sets them to the values given (positions
        outside a periodic box count as crossings).
        """
        return self._engine.unwrapped_positions()

    @property
    @_serialised
    def images(self) -> np.ndarray:
        """(N, 3) int64 net box crossings per periodic axis (LAMMPS's image flags).

        +1 for each pass out through ``hi``, -1 through ``lo``; 0 on other axes.

        ``positions + images * L`` is :attr:`unwrapped_positions` to rounding; for
        displacements use :attr:`unwrapped_positions`, which is rounded only when a
        build wraps a coordinate (x - L is kept, x - L + L may differ from x in its last
        digit).
        """
        return self._engine.images()

    @property
    @_serialised
    def velocities(self) -> np.ndarray:
        """(N, 3) copy."""
        return self._engine.velocities()

    @velocities.setter
    @_serialised
    def velocities(self, value) -> None:
        self._engine.set_velocities(_array("velocities", value, (3,), self.n))
        self._forces_valid, self._kept = False, None
        self._velocities_changed()

    def _velocities_changed(self) -> None:
        """Clear a failure that new velocities fix ('too fast', a NaN velocity); one
        of the positions (an overlap, a wall overlap, an escape) stays until they
        change: the state still holds it, and no copy or checkpoint could load it."""
        f = self._failure
        if f is not None and (f.reason in ("too fast", "out of memory") or (
                f.reason == "nonfinite" and (np.abs(self._engine.positions()) < LOST).all())):
            self._failure = None

    @property
    @_serialised
    def angular_velocities(self) -> np.ndarray | None:
        """(N, 3) copy, or None for a frictionless system (which stores no rotation)."""
        return self._engine.angular_velocities()

    @angular_velocities.setter
    @_serialised
    def angular_velocities(self, value) -> None:
        if not self._contact.has_friction:
            raise ValueError("angular_velocities: a frictionless system carries no rotation")
        self._engine.set_angular_velocities(_array("angular_velocities", value, (3,), self.n))
        self._forces_valid, self._kept = False, None
        self._velocities_changed()

    @property
    @_serialised
    def forces(self) -> np.ndarray:
        """(N, 3) total forces of the last evaluation (pairs, walls, gravity).

        Zero on a new system until its first :meth:`step` or :meth:`compute_forces`
        (as LAMMPS's forces before its first ``run``); after a setter they are still
        those of the last evaluation.  ``compute_forces`` evaluates them for the
        state as it is.
        """
        return self._engine.forces()

    @property
    @_serialised
    def torques(self) -> np.ndarray | None:
        return self._engine.torques()

    @property
    def radii(self) -> np.ndarray:
        return self._radii.copy()

    @property
    def masses(self) -> np.ndarray:
        return self._masses.copy()

    @property
    def fixed(self) -> np.ndarray:
        """(N,) bool copy: the spheres held in place (all False if none); set it to hold
        or release spheres (those held must be at rest).

        To settle a bed and then hold its bottom layer, say, set the
        velocities (and angular velocities) of the spheres to hold to zero first;
        a sphere given a nonzero one is refused, with nothing changed.  Released
        spheres move again from the next step.
        """
        return np.zeros(self.n, dtype=bool) if self._fixed is None else self._fixed.copy()

    @fixed.setter
    @_serialised
    def fixed(self, value) -> None:
        held = _fixed_mask(value, self.n)
        try:
            # a released sphere lighter than every moving one lowers the limit
            self._check_dt(self._dt, fixed=held)
        except ValueError as exc:
            raise ValueError(f"fixed: with these spheres released, {exc} first") from None
        _refuse_moving(held, self._engine.velocities(), self._engine.angular_velocities(),
                       "fixed")
        self._engine.set_fixed(held)
        self._fixed = held
        # m_eff against a sphere changes when it is held or let go: evaluate afresh
        self._forces_valid, self._kept = False, None

    @property
    @_serialised
    def rotation_state_bytes(self) -> int:
        """Bytes allocated for angular velocities and torques: 0 without friction."""
        return self._engine.rotation_state_bytes()

    @property
    @_serialised
    def threads_used(self) -> int:
        """Threads the OpenMP runtime actually gave the last force evaluation."""
        return self._engine.threads_used

    @property
    @_serialised
    def neighbour_builds(self) -> int:
        return self._engine.builds

    @property
    @_serialised
    def timings(self) -> dict[str, float]:
        """Seconds spent per phase: integrate (kicks, drift, walls, gravity), neighbour (check and rebuilds), force (pair loop and accumulation)."""
        return self._engine.timings()

    @property
    @_serialised
    def thread_timings(self) -> dict[str, np.ndarray]:
        """Busy seconds of each thread of the last team, per phase, since :meth:`reset_timings`.

        ``force`` (pair loop and accumulation) and ``integrate`` (kicks, drift,
        walls, gravity), one entry per thread; waits at barriers are left out, so
        the slowest thread's share against the mean shows the imbalance, and the
        mean against :attr:`timings` the time threads spend waiting.
        """
        return self._engine.thread_timings()

    @_serialised
    def reset_timings(self) -> None:
        """Set :attr:`timings` and :attr:`thread_timings` to zero."""
        self._engine.reset_timings()

    # ---------------------------------------------------------------- physics

    @_serialised
    def kinetic_energy(self) -> float:
        """Translational kinetic energy, sum of m v^2 / 2 (LAMMPS ``compute ke``)."""
        return 0.5 * self._engine.sums(0.0, 0.0, 0.0)[0]

    @_serialised
    def pressure_tensor(self, volume: float | None = None) -> dict:
        """The pressure tensor of the bed (virial stress, compression positive, as
        LAMMPS's ``compute pressure``), from its velocities and contacts.

        ``P = (sum_i m_i v_i v_i^T + sum_contacts d f^T) / V``, with ``d`` the branch
        vector from a pair's second sphere to its first and ``f`` the force on the
        first (:meth:`contact_list`, at the current velocities); friction makes the
        contact part unsymmetric.  The kinetic part takes the velocities as they are
        (subtract a mean flow first where the bed moves as a whole); wall contacts,
        whose partner has no position in the box, are left out.  ``V`` is the box
        volume (periodic lengths and the gaps between two walls); give ``volume``
        where an axis is open or has one wall.  Returns a dict: ``kinetic``,
        ``contact`` and ``total`` (3, 3), ``volume``, and ``pressure`` (a third of
        the total's trace).  In a periodic box the contact part is LAMMPS's
        ``compute pressure NULL virial`` (its xy, xz, yz the upper triangle here)
        and the kinetic part's diagonal its ``ke`` tensor, to 1e-12 with and
        without friction (tests/test_crosscheck_lammps.py).
        """
        if volume is None:
            volume = 1.0
            for a, ax in zip("xyz", self._box.axes):
                if isinstance(ax, Walls) and (ax.lo is None or ax.hi is None):
                    raise ValueError(f"pressure_tensor: the {a} axis is not closed (open, or "
                                     "one wall): give the volume the bed fills, volume=")
                volume *= ax.hi - ax.lo
            if not math.isfinite(volume):
                raise ValueError(f"pressure_tensor: the box volume overflows ({volume}); "
                                 "give the volume the bed fills, volume=")
        elif _real("pressure_tensor: volume", volume) <= 0:
            raise ValueError(f"pressure_tensor: volume must be a finite number > 0, got {volume!r}")
        v = self._engine.velocities()
        kinetic = np.einsum("i,ia,ib->ab", self._masses, v, v) / volume
        c = self._contacts()
        contact = np.einsum("ia,ib->ab", c["d"], c["force"]) / volume
        total = kinetic + contact
        return {"kinetic": kinetic, "contact": contact, "total": total,
                "volume": float(volume), "pressure": float(np.trace(total)) / 3.0}

    @_serialised
    def rotational_energy(self) -> float:
        """Rotational kinetic energy of solid spheres (0 without friction)."""
        return 0.5 * self._engine.sums(0.0, 0.0, 0.0)[1]

    @_serialised
    def elastic_energy(self) -> float:
        """Energy in the normal springs of the current contacts, ``kn / 2`` times the
        squared overlap summed over touching pairs and wall contacts (Hertz:
        ``(2/5) kn sqrt(R_eff) overlap^(5/2)`` each).

        gran/hooke (and gran/hertz here, with Kt = 0) has no tangential spring (its friction is a damper capped by
        Coulomb), so this is all the elastic energy the model stores.
        """
        _, _, sq_pair, sq_wall = self._engine.contacts()
        return 0.5 * self._contact.kn * (sq_pair + sq_wall)

    @_serialised
    def potential_energy(self) -> float:
        """:meth:`elastic_energy` plus the gravitational potential energy, ``-sum m g.x``
        (zero at the origin).

        Without damping (``gamma_n = 0``, no friction) kinetic + rotational + potential
        energy is conserved up to velocity Verlet's O(dt^2) error.  Gravity along a
        periodic axis has no potential (positions wrap): a ValueError.
        """
        along = self._gravity_along_periodic()
        if along:
            a, g = along
            raise ValueError(f"potential_energy: gravity has a component along the periodic "
                             f"{a} axis ({g:g}), where the positions wrap and no potential "
                             "exists; use elastic_energy() and kinetic_energy() there")
        return self.elastic_energy() - self._engine.sums(*self._gravity)[2]

    def _gravity_along_periodic(self) -> tuple[str, float] | None:
        """(axis, component) of gravity along a periodic axis, where it has no potential."""
        for a, ax, g in zip("xyz", self._box.axes, self._gravity):
            if isinstance(ax, Periodic) and g != 0.0:
                return a, g
        return None

    @_serialised
    def observables(self) -> dict:
        """The scalar observables of the current state, as :data:`dempar.output.SERIES_COLUMNS`
        names them, from one pass over the spheres and one over the contacts.

        ``step``, ``time``, ``kinetic_energy``, ``rotational_energy``, ``contacts``,
        ``wall_contacts``, ``elastic_energy`` and ``potential_energy`` (NaN where
        gravity runs along a periodic axis), each equal to what its own method
        returns.  These are the rows of a run's ``series.csv``.
        """
        npair, nwall, sq_pair, sq_wall = self._engine.contacts()
        mv2, iw2, mgx = self._engine.sums(*self._gravity)
        elastic = 0.5 * self._contact.kn * (sq_pair + sq_wall)
        return {"step": self.steps_done, "time": self.time, "kinetic_energy": 0.5 * mv2,
                "rotational_energy": 0.5 * iw2, "contacts": npair, "wall_contacts": nwall,
                "elastic_energy": elastic,
                "potential_energy": math.nan if self._gravity_along_periodic() else elastic - mgx}

    @_serialised
    def contacts(self) -> int:
        """Number of touching particle pairs (overlap > 0)."""
        return self._engine.contacts()[0]

    @_serialised
    def contact_list(self) -> dict:
        """The touching pairs of the current state (overlap > 0, as :meth:`contacts`).

        A dict of arrays, one row per pair, sorted by ``pairs``: ``pairs`` (M, 2)
        caller ids, lower first; ``normal`` (M, 3) the unit vector from the
        first sphere's centre to the second's (across the periodic boundary where
        they touch through it); ``overlap`` (M,); ``spring_force`` (M,) the
        normal spring's ``kn * overlap`` (Hertz: ``kn sqrt(R_eff overlap) overlap``);
        and the contact law at the current
        positions and velocities (as :meth:`compute_forces` evaluates it; a step's
        own dashpot saw half-step velocities): ``normal_force`` (M,) spring plus
        dashpot along the normal, positive where it pushes the pair apart,
        ``tangential_force`` (M, 3) the friction force on the first sphere (zero
        without friction) and ``force`` (M, 3) the whole force on the first
        sphere (the second gets minus it).  The coordination number of each
        sphere is ``np.bincount(pairs.ravel(), minlength=n)``.  Wall contacts (the
        nearer wall of each walled axis, touching included, as
        :meth:`wall_contacts` counts them): ``wall_particles`` (K,), ``wall_axes``
        (K,) 0, 1 or 2, ``wall_overlap`` (K,) and ``wall_force`` (K, 3) on the
        sphere, sorted by particle and axis.  With gravity these add up to
        :meth:`compute_forces`, to rounding.
        """
        c = self._contacts()
        normal = -c["d"] / c["dist"][:, None]
        return {"pairs": c["pairs"], "normal": normal, "overlap": c["overlap"],
                "spring_force": self._contact.kn * c["overlap"] * (
                    np.sqrt(c["overlap"] * c["reff"]) if self._contact.hertz else 1.0),
                "normal_force": -np.einsum("ij,ij->i", c["force"] - c["tangential"], normal),
                "tangential_force": c["tangential"], "force": c["force"],
                "wall_particles": c["wp"], "wall_axes": c["wa"],
                "wall_overlap": self._radii[c["wp"]] - np.abs(c["gap"]),
                "wall_force": c["wall_force"]}

    @_serialised
    def wall_forces(self) -> np.ndarray:
        """The force the spheres exert on each wall, (3, 2, 3): ``[axis, side]`` with
        side 0 the ``lo`` wall and 1 the ``hi`` one (zeros where there is no wall).

        The sum of :meth:`contact_list`'s ``wall_force`` over each wall's contacts,
        reversed (the force on the wall, not on the spheres), at the current
        positions and velocities.  A bed at rest on a floor presses it with its
        weight: ``wall_forces()[2, 0]`` is ``M g`` (``g`` pointing down), whose
        tangential part against the normal one gives a chute's basal friction.
        """
        c = self._contacts()
        out = np.zeros((3, 2, 3))
        np.add.at(out, (c["wa"], (c["gap"] < 0).astype(np.intp)), -c["wall_force"])
        return out

    def _contacts(self) -> dict:
        """contact_list()'s contacts, sorted, with their branch vectors ``d`` = x_first -
        x_second (M, 3) and lengths ``dist``, and the contact law's forces at the
        current velocities: ``force`` and ``tangential`` on the first of each pair,
        ``wall_force`` on each walled sphere (``wp``, ``wa``, signed ``gap``), and the
        pairs' effective radii ``reff``."""
        rows, d, overlap, wp, wa, gap = self._engine.contact_list()
        worder = np.lexsort((wa, wp))
        wp, wa, gap = wp[worder], wa[worder], gap[worder]
        # d = x_a - x_b for the kernels' (a, b): the pair's lower id goes first
        d[rows[:, 0] > rows[:, 1]] *= -1.0
        rows = np.sort(rows, axis=1)
        order = np.lexsort((rows[:, 1], rows[:, 0]))
        rows, d, overlap = rows[order], d[order], overlap[order]
        dist = np.linalg.norm(d, axis=1)
        v, w = self._engine.velocities(), self._engine.angular_velocities()
        r, m = self._radii, self._masses
        i, j = rows[:, 0], rows[:, 1]
        wr = None if w is None else (r[i, None] * w[i] + r[j, None] * w[j]) / dist[:, None]
        reff = r[i] * r[j] / (r[i] + r[j])
        force, tangential = _contact_law(self._contact, d, r[i] + r[j], v[i] - v[j],
                                         _pair_meff(m, self._fixed, i, j), wr, reff)
        # a wall: a partner at rest, radius 0, infinite mass, the gap its branch
        e = np.zeros((wp.size, 3))
        e[np.arange(wp.size), wa] = gap
        ww = None if w is None else r[wp, None] * w[wp] / np.abs(gap)[:, None]
        wall_force, _ = _contact_law(self._contact, e, r[wp], v[wp], m[wp], ww, r[wp])
        return {"pairs": rows, "d": d, "dist": dist, "overlap": overlap, "force": force,
                "tangential": tangential, "wp": wp, "wa": wa, "gap": gap,
                "wall_force": wall_force, "reff": reff}

    @_serialised
    def wall_contacts(self) -> int:
        """Number of sphere-wall contacts (a sphere in a corner touches, and counts,
        once per wall; a sphere exactly touching counts, as in LAMMPS, where a pair
        exactly touching does not)."""
        return self._engine.contacts()[1]

    @_serialised
    def compute_forces(self, method: str | int = "multicolour", threads: int | None = None) -> np.ndarray:
        """Evaluate all forces for the current positions and velocities and return them, (N, 3).

        A query: :attr:`forces` and :attr:`torques` show the result until the next
        :meth:`step`, which starts from the forces it would have used anyway (the
        last step's, whose dashpot saw half-step velocities), so calling this
        between steps leaves the trajectory bit for bit as it was.  Besides the
        ``METHODS`` it takes ``"unprotected"``, action-reaction with plain writes,
        which races on purpose: it shows what the other methods prevent (lost
        updates from 2 threads on); :meth:`step` refuses it.  On a state that a
        step would stop at (the one a failed step leaves: an overlap beyond half a
        radius, a sphere through a wall) it raises the same :class:`SimulationError`.
        """
        code = _method_code(method, racy_ok=True)
        t = resolve_threads(threads)
        if self._forces_valid and self._kept is None:
            self._kept = (self._engine.forces(), self._engine.torques())
        self._engine.compute_forces(code, t)
        err = self._engine.pop_error()
        if err[0] != _kernels.ERR_NONE:
            raise self._failed(err)
        f = self._engine.forces()
        bad = np.flatnonzero(~np.isfinite(f).all(axis=1))
        if bad.size:
            # a step would stop at the velocities it gives; a query says so at once
            raise ValueError(f"compute_forces: the force on particle {int(bad[0])} is not finite "
                             f"({f[bad[0]].tolist()}): kn, gamma_n, the masses and velocities "
                             "overflow double precision together; rescale the units")
        return f

    def _use_kept_forces(self) -> None:
        """Put back the forces the next step starts from, if compute_forces replaced them."""
        if self._kept is not None:
            self._engine.set_forces(*self._kept)
            self._kept = None

    @_serialised
    def step(self, steps: int = 1, method: str | int = "multicolour", threads: int | None = None) -> "ParticleSystem":
        """Advance ``steps`` velocity-Verlet steps with a force method and thread count.

        Raises :class:`SimulationError` when a particle leaves the box through a
        wall, two particles (or a particle and a wall) overlap by more than half the
        smaller radius, a particle moves more than the smallest diameter in one
        step, or a velocity becomes non-finite; the system then holds the state at the end of
        the step that failed, and is not stepped again until a setter changes its
        state (or use a state from before).  Ctrl-C (KeyboardInterrupt) stops a long call within
        about 0.1 s, between two whole steps; :attr:`steps_done` says how many ran.
        """
        _integer("steps", steps, 0)
        code = _method_code(method)
        t = resolve_threads(threads)
        f = self._failure
        if f is not None:
            # stepping on would carry a sphere further beyond its wall, or two through
            # each other, as if nothing had happened
            raise SimulationError(f"not stepped: the last step failed ({f}); restore a state "
                                  "from before the failure (a copy(), get_state() or "
                                  "checkpoint), with a smaller dt if that was the cause, or "
                                  "change the positions (or, for a sphere too fast or a "
                                  "non-finite velocity, the velocities; gravity, contact and "
                                  "dt alone do not undo the failed step)",
                                  f.step, f.particles, f.reason)
        self._use_kept_forces()
        if not self._forces_valid:
            # forces of the current state, as LAMMPS computes them in run setup
            self._engine.compute_forces(code, t)
            self._forces_valid = True
        left, batch, err = int(steps), _FIRST_BATCH, (_kernels.ERR_NONE,)
        try:
            while left > 0 and err[0] == _kernels.ERR_NONE:
                # the kernels run without the GIL, where Ctrl-C is not seen: batches of
                # about _BATCH_SECONDS keep a run interruptible (results do not depend
                # on the split, and a team start costs microseconds)
                batch = min(left, batch)
                t0 = time.perf_counter()
                self._engine.run(batch, code, t)
                left -= batch
                err = self._engine.pop_error()
                rate = batch / max(time.perf_counter() - t0, 1e-9)
                batch = int(min(max(rate * _BATCH_SECONDS, 1), 16 * batch, _MAX_BATCH))
        except MemoryError as exc:
            # the list build of a step ran out of memory (or past 2**31 entries) after
            # its drift: half a step done, its forces not computed; going on from it
            # would be wrong without a word
            s = self._engine.steps_total
            self._failure = SimulationError(
                f"step {s + 1}: {exc} (the step stopped after its drift, half done)",
                s + 1, (), "out of memory")
            raise
        except BaseException:
            # interrupted between batches: the state and steps_done agree; a failure
            # of the last batch would otherwise stay pending for the next call
            err = self._engine.pop_error()
            if err[0] == _kernels.ERR_NONE:
                raise
        if err[0] != _kernels.ERR_NONE:
            raise self._failed(err)
        return self

    def _failed(self, err) -> SimulationError:
        self._failure = self._error(err)
        return self._failure

    def _check_restorable(self, what: str) -> None:
        """Refuse to copy or checkpoint the state a failed step left (no system can
        hold an overlap beyond half a radius, a particle beyond a wall or a NaN)."""
        if self._failure is not None:
            raise ValueError(f"{what}: the last step failed ({self._failure}); that state "
                             "cannot be restored, copied or checkpointed: use a state from "
                             "before the failure, or step on once the cause is fixed")
        if self._engine.forced_outer_axis >= 0:
            # from_state rebuilds with the default cut, in which the saved order is not
            # a cell order: what it wrote could not be loaded
            raise ValueError(f"{what}: engine.force_outer_axis({self._engine.forced_outer_axis}) "
                             "is set, an experiment's setting that a restored state cannot "
                             "carry; call engine.force_outer_axis(-1) and step once first")

    def _error(self, err) -> SimulationError:
        code, a, b, val = err
        s = self._engine.steps_total
        if code == _kernels.ERR_OVERLAP:
            # lower id first: which of the two a method's loop saw first is not news
            a, b = min(a, b), max(a, b)
            return SimulationError(
                f"step {s}: particles {a} and {b} overlap by {val:.4g}, more than half the "
                "smaller radius; reduce dt or the impact speed, or raise kn", s, (a, b), "overlap")
        if code == _kernels.ERR_ESCAPED:
            axis = "xyz"[b]
            return SimulationError(
                f"step {s}: particle {a} crossed the {axis} wall (coordinate {val:.6g}); "
                "reduce dt or the impact speed", s, (a,), "escaped")
        if code == _kernels.ERR_WALL:
            return SimulationError(
                f"step {s}: particle {a} overlaps the {'xyz'[b]} wall by {val:.4g}, more than half "
                "its radius; reduce dt or the impact speed, or raise kn", s, (a,), "wall overlap")
        if code == _kernels.ERR_FAST:
            return SimulationError(
                f"step {s}: particle {a} moved {val:.4g} in one step, more than the smallest "
                f"diameter {2.0 * float(self._radii.min()):.4g}: spheres could pass through each "
                "other unseen; reduce dt", s, (a,), "too fast")
        if b > 0:
            return SimulationError(
                f"step {s}: particle {a}'s {'xyz'[b - 1]} coordinate {val:g} overflowed (beyond "
                "+-1e300); the time step is too large for this scene", s, (a,), "nonfinite")
        return SimulationError(
            f"step {s}: particle {a} has a non-finite velocity; the time step is too large "
            "for this scene", s, (a,), "nonfinite")

    def copy(self) -> "ParticleSystem":
        """An independent system with the same state, forces, time and step count.

        The copy continues bit for bit like the original would (forces, list and
        internal order are carried over), like LAMMPS ``run N pre no``.  Its forces
        are those the next step starts from: a :meth:`compute_forces` result on show
        in the original (a query) is not copied.
        """
        self._check_restorable("copy")
        return ParticleSystem.from_state(self.get_state())

    # the engine and the lock cannot be pickled or shared: every copy is a whole system
    def __copy__(self) -> "ParticleSystem":
        return self.copy()

    def __deepcopy__(self, memo) -> "ParticleSystem":
        return self.copy()

    def __reduce__(self):
        return (ParticleSystem.from_state, (self.get_state(),))

    @_serialised
    def get_state(self) -> dict:
        """Everything needed to continue this run bit for bit (see :meth:`from_state`).

        Arrays are in the kernels' internal (cell-sorted) order with ``ids`` mapping
        rows to caller indices; forces and the positions at the last list build are
        included, so a restored system neither recomputes forces nor rebuilds its
        list at a different step than the original would.  The state a failed step
        left is refused (ValueError), as by :meth:`copy`.
        """
        self._check_restorable("get_state")
        return self._state()

    def _state(self) -> dict:
        """get_state's dict, whatever the last step did."""
        st = self._engine.state_arrays()
        if self._kept is not None:
            # a checkpoint continues from the forces the next step would use
            st["f"] = self._kept[0][st["ids"]]
            if self._kept[1] is not None:
                st["torque"] = self._kept[1][st["ids"]]
        axes = np.array([[1 if isinstance(a, Periodic) else 0,
                          np.nan if isinstance(a, Walls) and a.lo is None else a.lo,
                          np.nan if isinstance(a, Walls) and a.hi is None else a.hi]
                         for a in self._box.axes], dtype=float)
        st.update(axes=axes, gravity=self._gravity.copy(),
                  # gamma_t as given (NaN: None, the default), so a copy's model is equal;
                  # then the law's index in LAWS
                  contact=np.array([self._contact.kn, self._contact.gamma_n,
                                    self._contact.friction,
                                    np.nan if self._contact.gamma_t is None
                                    else self._contact.gamma_t,
                                    LAWS.index(self._contact.law)]),
                  dt=np.float64(self._dt), skin=np.float64(self._skin),
                  steps=np.int64(self._engine.steps_total), time=np.float64(self.time),
                  time0=np.float64(self._time0), steps0=np.int64(self._steps0),
                  forces_valid=np.bool_(self._forces_valid))
        return st

    @classmethod
    def from_state(cls, state: dict) -> "ParticleSystem":
        """Rebuild a system from :meth:`get_state`; the continuation is bitwise identical."""
        required = ["x", "v", "f", "x0", "radius", "mass", "ids", "axes", "gravity", "contact",
                    "dt", "skin", "steps", "time", "forces_valid"]
        missing = [k for k in required if k not in state]
        if missing:
            raise ValueError(f"state: missing fields {', '.join(missing)}")
        try:
            ax = np.asarray(state["axes"], dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"state axes: cannot be read as numbers, got {state['axes']!r}") from None
        if ax.shape != (3, 3):
            raise ValueError(f"state axes: expected shape (3, 3), got {ax.shape}")
        if not np.isin(ax[:, 0], (0.0, 1.0)).all():
            raise ValueError(f"state axes: the first column flags periodic axes (1) or not (0), got {ax[:, 0]}")
        axes = []
        for p_, lo, hi in ax:
            if p_:
                axes.append(Periodic(float(lo), float(hi)))
            else:
                axes.append(Walls(None if np.isnan(lo) else float(lo),
                                  None if np.isnan(hi) else float(hi)))
        def field(key, size):
            try:
                if np.asarray(state[key]).dtype.kind not in "iuf":
                    raise ValueError       # "0.001" and True are not numbers here
                val = np.asarray(state[key], dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise ValueError(f"state {key}: cannot be read as numbers") from None
            if val.size != size:
                raise ValueError(f"state {key}: expected {size} number(s), got {val.size}")
            return val if size > 1 else float(val[0])

        # states from before the Hertz law hold 4 numbers (hooke)
        size = 5 if np.size(state["contact"]) == 5 else 4
        kn, gn, mu, gt, *law = (float(v) for v in field("contact", size))
        if law and law[0] not in range(len(LAWS)):
            raise ValueError(f"state contact: the law's index must be in 0..{len(LAWS) - 1}, "
                             f"got {law[0]!r}")
        # states saved before ContactModel refused gamma_t without friction may hold one
        contact = ContactModel(kn, gn, mu, None if math.isnan(gt) or mu == 0.0 else gt,
                               LAWS[int(law[0])] if law else "hooke")
        for key in ("steps", "ids") + (("steps0",) if "steps0" in state else ()):
            try:
                a = np.asarray(state[key])
            except (TypeError, ValueError):
                raise ValueError(f"state {key}: cannot be read as integers") from None
            if a.dtype.kind not in "iu":
                raise ValueError(f"state {key}: expected integers, got {a.dtype}"
                                 + (f" {state[key]!r}" if a.ndim == 0 else ""))
        def whole(key):
            # read as an integer: through a float, counts above 2**53 were rounded
            field(key, 1)
            return int(np.asarray(state[key]).reshape(-1)[0])

        steps = whole("steps")
        if not 0 <= steps < 2**62:
            raise ValueError(f"state steps: expected an integer in 0..2**62 - 1, got {steps}")
        dt, t = field("dt", 1), field("time", 1)
        # steps x dt, or after a change of dt the time then and the steps since x dt
        # (states written before the dt setter existed have neither key)
        t0, s0 = 0.0, 0
        if "time0" in state or "steps0" in state:
            if not ("time0" in state and "steps0" in state):
                raise ValueError("state: time0 and steps0 go together (one is missing)")
            t0, s0 = field("time0", 1), whole("steps0")
            if not (math.isfinite(t0) and t0 >= 0 and 0 <= s0 <= steps):
                raise ValueError(f"state time0, steps0: expected a time >= 0 and a step count "
                                 f"<= steps ({steps}), got {t0!r}, {s0!r}")
        if not math.isclose(t, t0 + (steps - s0) * dt, rel_tol=1e-12, abs_tol=0.0):
            raise ValueError(f"state time: {t!r} is not time0 + (steps - steps0) x dt "
                             f"({t0!r} + {steps - s0} x {dt!r})")
        fv = np.asarray(state["forces_valid"])
        if fv.dtype.kind != "b" or fv.ndim != 0:
            raise ValueError(f"state forces_valid: expected True or False, got {state['forces_valid']!r}")
        ids = np.asarray(state["ids"], dtype=np.int64)
        if ids.ndim != 1:
            raise ValueError(f"state ids: expected shape (N,), got {ids.shape}")
        n = ids.shape[0]
        if contact.has_friction and ("omega" not in state or "torque" not in state):
            raise ValueError("state: a frictional state needs omega and torque")
        _refuse_escaped(state, Box(*axes), n)
        for name in ("radius", "mass"):
            # one value per row, as get_state wrote it (the constructor would spread one number)
            _array(f"state {name}", state[name], (), n)
        skin = field("skin", 1)
        # optional: states from before fixed spheres have none
        fixed = _fixed_mask(state.get("fixed"), n)
        # build from the saved list positions in the saved order: the stable counting
        # sort then keeps that order and reproduces the saved neighbour list
        try:
            new = cls(state["x0"], state["radius"], state["mass"],
                      angular_velocities=state.get("omega") if contact.has_friction else None,
                      box=Box(*axes), contact=contact, gravity=state["gravity"],
                      dt=dt, skin=skin, fixed=fixed)
        except OverlapError as exc:
            a, b = (int(ids[k]) if 0 <= k < n else k for k in exc.particles)
            raise OverlapError.of("state x0", a, b, exc.depth, _FAILED_STATE) from None
        if new._engine.state_arrays()["ids"].tolist() != list(range(n)):
            raise ValueError("state: x0 is not in cell order; the state is corrupt")
        for name in ("x", "v", "f") + (("omega", "torque") if contact.has_friction else ()):
            _array(f"state {name}", state[name], (3,), n)
        # every step ends within half a skin of its list's build (a step that moves a
        # sphere further rebuilds): beyond it the saved list misses contacts
        d = np.asarray(state["x"], dtype=float) - np.asarray(state["x0"], dtype=float)
        far = np.flatnonzero(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
                             > 0.25 * skin * skin)
        if far.size:
            raise ValueError(f"state x: particle {int(ids[far[0]])} is more than half the skin "
                             f"({0.5 * skin:g}) from its x0, which no step leaves: x and x0 "
                             "do not belong together; the state is corrupt")
        new._engine.load_state_arrays(state)
        # the Python-side copies are kept in caller order
        new._radii = np.empty(n)
        new._radii[ids] = np.asarray(state["radius"], dtype=float)
        new._masses = np.empty(n)
        new._masses[ids] = np.asarray(state["mass"], dtype=float)
        if fixed is not None:
            new._fixed = np.empty(n, dtype=bool)
            new._fixed[ids] = fixed
        # the current positions too: a failed step's 'overlap' leaves them deeper than
        # x0 (the kernels' test, on the list the state carries)
        pairs, branch = new._engine.contact_list()[:2]
        ra, rb = new._radii[pairs[:, 0]], new._radii[pairs[:, 1]]
        deep = ra + rb - 0.5 * np.minimum(ra, rb)
        bad = np.flatnonzero(np.einsum("ij,ij->i", branch, branch) < deep * deep)
        if bad.size:
            k = bad[0]
            raise OverlapError.of("state x", int(pairs[k, 0]), int(pairs[k, 1]),
                                  float(ra[k] + rb[k] - np.linalg.norm(branch[k])), _FAILED_STATE)
        new._engine.set_steps_total(int(steps))
        new._time0, new._steps0 = t0, s0
        new._forces_valid = bool(state["forces_valid"])
        return new

    # ---------------------------------------------------------------- views for tools

    @property
    def engine(self):
        """The compiled engine (schedules, lists, grid); an expert interface."""
        return self._engine

    @_serialised
    def to_scene(self) -> dict:
        """The current state as a plain scene dict (see :mod:`dempar.lammps`); refused
        (ValueError) for the state a failed step left, as by :meth:`copy`."""
        self._check_restorable("to_scene")
        axes = []
        for ax in self._box.axes:
            if isinstance(ax, Periodic):
                axes.append({"kind": "periodic", "lo": float(ax.lo), "hi": float(ax.hi)})
            else:
                axes.append({"kind": "walls", "lo": ax.lo, "hi": ax.hi})
        return {
            "positions": self.positions, "images": self.images, "velocities": self.velocities,
            "omega": self.angular_velocities, "radii": self.radii, "masses": self.masses,
            "axes": axes, "kn": self._contact.kn, "gamma_n": self._contact.gamma_n,
            "friction": self._contact.friction,
            # None where there is no friction (a frictionless model holds no gamma_t)
            "gamma_t": self._contact.tangential_damping if self._contact.has_friction else None,
            "law": self._contact.law,
            "gravity": tuple(self._gravity), "dt": self._dt, "skin": self._skin,
            **({"fixed": self._fixed.copy()} if self._fixed is not None else {}),
        }
