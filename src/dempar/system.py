"""The particle system: spheres, their box, their contact law, and the step loop.

Units are whatever the caller uses consistently; the reference scenes use reduced
units (diameter 1, mass 1, gravity 1).  The contact law and the integrator follow
LAMMPS ``pair_style gran/hooke``, ``fix wall/gran hooke`` and ``fix nve/sphere``
so a scene run in both codes is the same computation.
"""

from __future__ import annotations

import math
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

_CODES = {
    "critical": _kernels.M_CRITICAL,
    "full-list": _kernels.M_FULL,
    "critical-boundary": _kernels.M_BOUNDARY,
    "hybrid": _kernels.M_HYBRID,
    "multicolour": _kernels.M_COLOUR,
    "atomic": _kernels.M_ATOMIC,
    "private": _kernels.M_PRIVATE,
    # hidden: action-reaction without protection; races on purpose (tests only)
    "unprotected": _kernels.M_UNPROTECTED,
}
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


def _method_code(method: Union[str, int]) -> int:
    return _CODES[method_name(method)]


@dataclass(frozen=True)
class Periodic:
    """A periodic axis spanning ``[lo, hi)``."""

    lo: float
    hi: float


@dataclass(frozen=True)
class Walls:
    """A non-periodic axis with an optional planar wall at ``lo`` and/or ``hi``.

    A side given as ``None`` is open.  Walls follow the pair law with the wall as a
    body of infinite mass (``m_eff = m_i``), as LAMMPS ``fix wall/gran hooke``.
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


@dataclass(frozen=True)
class ContactModel:
    """Linear spring-dashpot contact, LAMMPS ``gran/hooke`` convention.

    Normal force ``kn * delta - m_eff * gamma_n * v_n`` along the normal with
    ``m_eff = m_i m_j / (m_i + m_j)``.  With ``friction > 0`` (LAMMPS ``xmu``) a
    tangential force ``-m_eff * gamma_t * v_t`` capped at ``friction * |F_n|`` acts at
    the contact point and rotation is integrated.  ``gamma_t=None`` means
    ``gamma_n / 2``, LAMMPS's default for ``NULL``.

    Mapping to LAMMPS: ``pair_style gran/hooke kn NULL gamma_n gamma_t friction 1``.
    """

    kn: float
    gamma_n: float
    friction: float = 0.0
    gamma_t: float | None = None

    def __post_init__(self):
        for name in ("kn", "gamma_n", "friction"):
            val = getattr(self, name)
            if not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ValueError(f"ContactModel.{name} must be a finite number, got {val!r}")
        if self.kn <= 0:
            raise ValueError(f"ContactModel.kn must be > 0, got {self.kn}")
        if self.gamma_n < 0:
            raise ValueError(f"ContactModel.gamma_n must be >= 0, got {self.gamma_n}")
        if self.friction < 0:
            raise ValueError(f"ContactModel.friction must be >= 0, got {self.friction}")
        if self.gamma_t is not None and (not math.isfinite(self.gamma_t) or self.gamma_t < 0):
            raise ValueError(f"ContactModel.gamma_t must be finite and >= 0, got {self.gamma_t}")

    @property
    def has_friction(self) -> bool:
        return self.friction > 0.0

    @property
    def tangential_damping(self) -> float:
        """gamma_t actually used (gamma_n / 2 when not given)."""
        return 0.5 * self.gamma_n if self.gamma_t is None else float(self.gamma_t)

    def contact_time(self, m_eff: float) -> float:
        """Duration of a head-on contact, pi / omega_d (pi / omega_0 when overdamped)."""
        w0sq = self.kn / m_eff
        beta = 0.5 * self.gamma_n
        if beta * beta < w0sq:
            return math.pi / math.sqrt(w0sq - beta * beta)
        return math.pi / math.sqrt(w0sq)

    def restitution(self, m_eff: float) -> float:
        """Normal coefficient of restitution exp(-pi beta / omega_d) (0 when overdamped)."""
        w0sq = self.kn / m_eff
        beta = 0.5 * self.gamma_n
        if beta * beta >= w0sq:
            return 0.0
        return math.exp(-math.pi * beta / math.sqrt(w0sq - beta * beta))


class SimulationError(RuntimeError):
    """A run stopped because the state became unphysical.

    ``step`` is the step after which it stopped (the system holds the consistent
    state at the end of that step), ``particles`` the caller ids involved.
    """

    def __init__(self, message: str, step: int, particles: tuple[int, ...], reason: str):
        super().__init__(message)
        self.step = step
        self.particles = particles
        self.reason = reason


def _array(name: str, value, shape_tail: tuple[int, ...], n: int | None) -> np.ndarray:
    try:
        arr = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: cannot be read as an array of floats") from None
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        want = "(N, 3)" if shape_tail else "(N,)"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name}: expected {n} rows (one per particle), got {arr.shape[0]}")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = np.argwhere(bad)[0]
        raise ValueError(f"{name}[{', '.join(map(str, idx))}] is {arr[tuple(idx)]}, not finite")
    return arr


def _positive(name: str, arr: np.ndarray) -> None:
    bad = np.flatnonzero(arr <= 0)
    if bad.size:
        raise ValueError(f"{name}[{bad[0]}] = {arr[bad[0]]} must be > 0")


def _sum_weighted(weights: np.ndarray, vectors: np.ndarray) -> float:
    """sum_i weights_i |vectors_i|^2, without BLAS.

    np.dot on long vectors runs OpenBLAS's thread pool, whose workers then spin
    for ~0.1 s and take a core from the kernels' next parallel run (benchmarks
    call this between timed segments).
    """
    return float(np.sum(weights * np.einsum("ij,ij->i", vectors, vectors)))


class ParticleSystem:
    """Spheres in a box under a contact law, advanced by velocity-Verlet.

    Parameters
    ----------
    positions : (N, 3) array
    radii : (N,) array, > 0
    masses : (N,) array, > 0; or give ``density`` instead (mass = density * volume)
    velocities, angular_velocities : (N, 3) arrays, default zero (angular only with friction)
    box : :class:`Box`
    contact : :class:`ContactModel`
    gravity : acceleration 3-vector
    dt : time step; must not exceed :meth:`max_stable_dt`
    skin : neighbour-list skin (distance); default 0.3 x mean diameter

    All arrays go in and come out in the caller's particle order; internally the
    particles are reordered by cell at each neighbour-list rebuild.
    """

    def __init__(self, positions, radii, masses=None, velocities=None,
                 angular_velocities=None, *, box: Box = Box(), contact: ContactModel,
                 gravity=(0.0, 0.0, 0.0), dt: float, skin: float | None = None,
                 density: float | None = None):
        x = _array("positions", positions, (3,), None)
        n = x.shape[0]
        if n >= 2**27:
            raise ValueError(f"positions: at most {2**27 - 1} particles are supported, got {n}")
        r = _array("radii", radii, (), n)
        _positive("radii", r)
        if (masses is None) == (density is None):
            raise ValueError("give exactly one of masses or density")
        if masses is None:
            if not (isinstance(density, (int, float)) and math.isfinite(density) and density > 0):
                raise ValueError(f"density must be a finite number > 0, got {density!r}")
            m = density * (4.0 / 3.0) * math.pi * r**3
        else:
            m = _array("masses", masses, (), n)
            _positive("masses", m)
        v = np.zeros((n, 3)) if velocities is None else _array("velocities", velocities, (3,), n)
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
        g = _array("gravity", np.asarray(gravity, dtype=float).reshape(1, 3), (3,), 1)[0]
        if skin is None:
            skin = 0.3 * float(2.0 * r.mean()) if n else 0.3
        if not (isinstance(skin, (int, float)) and math.isfinite(skin) and skin > 0):
            raise ValueError(f"skin must be a finite number > 0, got {skin!r}")
        self._box = box
        self._contact = contact
        self._radii = r.copy()
        self._masses = m.copy()
        self._gravity = g
        self._skin = float(skin)
        dt = self._check_dt(dt)
        edge = 2.0 * (float(r.max()) if n else 0.0) + skin
        periodic, has_lo, has_hi, lo, hi = [], [], [], [], []
        for name, ax, col in zip("xyz", box.axes, range(3)):
            if isinstance(ax, Periodic):
                a_lo, a_hi = float(ax.lo), float(ax.hi)
                if not (math.isfinite(a_lo) and math.isfinite(a_hi) and a_hi > a_lo):
                    raise ValueError(f"box.{name}: periodic bounds must be finite with hi > lo, got {ax}")
                if a_hi - a_lo < 3.0 * edge:
                    raise ValueError(
                        f"box.{name}: periodic length {a_hi - a_lo:g} is shorter than 3 cells of "
                        f"{edge:g} (largest diameter + skin); enlarge the box or reduce the skin")
                periodic.append(True); has_lo.append(False); has_hi.append(False)
                lo.append(a_lo); hi.append(a_hi)
            elif isinstance(ax, Walls):
                for side, val in (("lo", ax.lo), ("hi", ax.hi)):
                    if val is not None and not math.isfinite(val):
                        raise ValueError(f"box.{name}.{side} must be finite or None, got {val}")
                if ax.lo is not None and ax.hi is not None and ax.hi <= ax.lo:
                    raise ValueError(f"box.{name}: wall hi={ax.hi} must be above lo={ax.lo}")
                if ax.lo is not None and n:
                    k = int(np.argmin(x[:, col]))
                    if x[k, col] < ax.lo:
                        raise ValueError(f"positions[{k}, {col}] = {x[k, col]} is below the "
                                         f"{name} wall at {ax.lo}")
                if ax.hi is not None and n:
                    k = int(np.argmax(x[:, col]))
                    if x[k, col] > ax.hi:
                        raise ValueError(f"positions[{k}, {col}] = {x[k, col]} is above the "
                                         f"{name} wall at {ax.hi}")
                periodic.append(False); has_lo.append(ax.lo is not None)
                has_hi.append(ax.hi is not None)
                lo.append(float(ax.lo) if ax.lo is not None else 0.0)
                hi.append(float(ax.hi) if ax.hi is not None else 0.0)
            else:
                raise ValueError(f"box.{name} must be Periodic or Walls, got {ax!r}")
        self._dt = dt
        self._engine = _kernels.Engine(
            x, v, r, m, w, periodic, has_lo, has_hi, lo, hi,
            float(contact.kn), float(contact.gamma_n), float(contact.friction),
            contact.tangential_damping, g, dt, self._skin)
        code, a, b, val = self._engine.pop_error()
        if code == _kernels.ERR_OVERLAP:
            raise ValueError(
                f"positions: particles {a} and {b} overlap by {val:.4g}, more than half the "
                "smaller radius (coincident or nearly coincident centres)")
        self._forces_valid = False
        self._steps = 0

    # ---------------------------------------------------------------- checks

    def max_stable_dt(self) -> float:
        """Largest accepted time step: min(t_c / 10, 0.25 / gamma_n).

        ``t_c`` is the contact time of the stiffest contact (the smallest effective
        mass, half the lightest particle's), so every collision is resolved by at
        least 10 steps.  The dashpot is explicit: a sphere with z contacts damps at
        a rate up to ~z gamma_n / 2 (about 4 gamma_n in a 12-contact crystal), and
        ``0.25 / gamma_n`` keeps that rate times dt well inside velocity-Verlet's
        stable range.  Accuracy wants more: see docs/accuracy.md.
        """
        if self._masses.size == 0:
            return math.inf
        t_c = self._contact.contact_time(0.5 * float(self._masses.min()))
        limit = t_c / 10.0
        if self._contact.gamma_n > 0:
            limit = min(limit, 0.25 / self._contact.gamma_n)
        return limit

    def _check_dt(self, dt) -> float:
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
        limit = self.max_stable_dt()
        if dt > limit:
            raise ValueError(
                f"dt = {dt:g} exceeds the stable limit {limit:.4g} (contact time / 10 of the "
                "stiffest contact, or 0.25 / gamma_n); use a smaller time step")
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

    @property
    def gravity(self) -> np.ndarray:
        return self._gravity.copy()

    @property
    def dt(self) -> float:
        return self._dt

    @property
    def skin(self) -> float:
        return self._skin

    @property
    def time(self) -> float:
        """Simulated time advanced so far (steps x dt, whatever the split into calls)."""
        return self._steps * self._dt

    @property
    def steps_done(self) -> int:
        return self._steps

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) copy, periodic coordinates wrapped into the box."""
        return self._engine.positions()

    @positions.setter
    def positions(self, value) -> None:
        x = _array("positions", value, (3,), self.n)
        self._engine.set_positions(x)
        code, a, b, val = self._engine.pop_error()
        if code == _kernels.ERR_OVERLAP:
            raise ValueError(f"positions: particles {a} and {b} overlap by {val:.4g}")
        self._forces_valid = False

    @property
    def velocities(self) -> np.ndarray:
        """(N, 3) copy."""
        return self._engine.velocities()

    @velocities.setter
    def velocities(self, value) -> None:
        self._engine.set_velocities(_array("velocities", value, (3,), self.n))
        self._forces_valid = False

    @property
    def angular_velocities(self) -> np.ndarray | None:
        """(N, 3) copy, or None for a frictionless system (which stores no rotation)."""
        return self._engine.angular_velocities()

    @angular_velocities.setter
    def angular_velocities(self, value) -> None:
        if not self._contact.has_friction:
            raise ValueError("angular_velocities: a frictionless system carries no rotation")
        self._engine.set_angular_velocities(_array("angular_velocities", value, (3,), self.n))
        self._forces_valid = False

    @property
    def forces(self) -> np.ndarray:
        """(N, 3) total forces of the last evaluation (pairs, walls, gravity)."""
        return self._engine.forces()

    @property
    def torques(self) -> np.ndarray | None:
        return self._engine.torques()

    @property
    def radii(self) -> np.ndarray:
        return self._radii.copy()

    @property
    def masses(self) -> np.ndarray:
        return self._masses.copy()

    @property
    def rotation_state_bytes(self) -> int:
        """Bytes allocated for angular velocities and torques: 0 without friction."""
        return self._engine.rotation_state_bytes()

    @property
    def threads_used(self) -> int:
        """Threads the OpenMP runtime actually gave the last force evaluation."""
        return self._engine.threads_used

    @property
    def neighbour_builds(self) -> int:
        return self._engine.builds

    @property
    def timings(self) -> dict[str, float]:
        """Seconds spent per phase: integrate (kicks, drift, walls, gravity), neighbour (check and rebuilds), force (pair loop and accumulation)."""
        return self._engine.timings()

    @property
    def thread_timings(self) -> dict[str, np.ndarray]:
        """Busy seconds of each thread of the last team, per phase, since :meth:`reset_timings`.

        ``force`` (pair loop and accumulation) and ``integrate`` (kicks, drift,
        walls, gravity), one entry per thread; waits at barriers are left out, so
        the slowest thread's share against the mean shows the imbalance, and the
        mean against :attr:`timings` the time threads spend waiting.
        """
        return self._engine.thread_timings()

    def reset_timings(self) -> None:
        """Set :attr:`timings` and :attr:`thread_timings` to zero."""
        self._engine.reset_timings()

    # ---------------------------------------------------------------- physics

    def kinetic_energy(self) -> float:
        """Translational kinetic energy, sum of m v^2 / 2 (LAMMPS ``compute ke``)."""
        v = self._engine.velocities()
        return 0.5 * _sum_weighted(self._masses, v)

    def rotational_energy(self) -> float:
        """Rotational kinetic energy of solid spheres (0 without friction)."""
        w = self._engine.angular_velocities()
        if w is None:
            return 0.0
        return 0.5 * _sum_weighted(0.4 * self._masses * self._radii**2, w)

    def contacts(self) -> int:
        """Number of touching particle pairs (overlap > 0)."""
        return self._engine.contacts()[0]

    def wall_contacts(self) -> int:
        """Number of particles touching a wall."""
        return self._engine.contacts()[1]

    def compute_forces(self, method: str | int = "multicolour", threads: int | None = None) -> np.ndarray:
        """Evaluate all forces once for the current state and return them, (N, 3)."""
        code = _method_code(method)
        t = resolve_threads(threads)
        self._engine.compute_forces(code, t)
        self._forces_valid = True
        err = self._engine.pop_error()
        if err[0] != _kernels.ERR_NONE:
            raise self._error(err)
        return self._engine.forces()

    def step(self, steps: int = 1, method: str | int = "multicolour", threads: int | None = None) -> "ParticleSystem":
        """Advance ``steps`` velocity-Verlet steps with a force method and thread count.

        Raises :class:`SimulationError` when a particle leaves the box through a
        wall, two particles overlap by more than half the smaller radius, or a
        velocity becomes non-finite; the system then holds the state at the end of
        the step that failed.
        """
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValueError(f"steps must be an integer >= 0, got {steps!r}")
        code = _method_code(method)
        t = resolve_threads(threads)
        if not self._forces_valid:
            # forces of the current state, as LAMMPS computes them in run setup
            self._engine.compute_forces(code, t)
            self._forces_valid = True
        done = self._engine.run(int(steps), code, t)
        self._steps += done
        err = self._engine.pop_error()
        if err[0] != _kernels.ERR_NONE:
            if err[0] in (_kernels.ERR_NOMEM, _kernels.ERR_LISTSIZE):
                # the step stopped before its forces: recompute them before going on
                self._forces_valid = False
            raise self._error(err)
        return self

    def _error(self, err) -> SimulationError:
        code, a, b, val = err
        s = self._steps
        if code == _kernels.ERR_OVERLAP:
            return SimulationError(
                f"step {s}: particles {a} and {b} overlap by {val:.4g}, more than half the "
                "smaller radius; reduce dt or the impact speed, or raise kn", s, (a, b), "overlap")
        if code == _kernels.ERR_ESCAPED:
            axis = "xyz"[b]
            return SimulationError(
                f"step {s}: particle {a} crossed the {axis} wall (coordinate {val:.6g}); "
                "reduce dt or the impact speed", s, (a,), "escaped")
        return SimulationError(
            f"step {s}: particle {a} has a non-finite velocity; the time step is too large "
            "for this scene", s, (a,), "nonfinite")

    def copy(self) -> "ParticleSystem":
        """An independent system with the same state, forces, time and step count.

        The copy continues bit for bit like the original would (forces, list and
        internal order are carried over), like LAMMPS ``run N pre no``.
        """
        return ParticleSystem.from_state(self.get_state())

    def get_state(self) -> dict:
        """Everything needed to continue this run bit for bit (see :meth:`from_state`).

        Arrays are in the kernels' internal (cell-sorted) order with ``ids`` mapping
        rows to caller indices; forces and the positions at the last list build are
        included, so a restored system neither recomputes forces nor rebuilds its
        list at a different step than the original would.
        """
        st = self._engine.state_arrays()
        axes = np.array([[1 if isinstance(a, Periodic) else 0,
                          np.nan if isinstance(a, Walls) and a.lo is None else a.lo,
                          np.nan if isinstance(a, Walls) and a.hi is None else a.hi]
                         for a in self._box.axes], dtype=float)
        st.update(axes=axes, gravity=self._gravity.copy(),
                  contact=np.array([self._contact.kn, self._contact.gamma_n,
                                    self._contact.friction, self._contact.tangential_damping]),
                  dt=np.float64(self._dt), skin=np.float64(self._skin),
                  steps=np.int64(self._steps), time=np.float64(self.time),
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
        ax = np.asarray(state["axes"], dtype=float)
        if ax.shape != (3, 3):
            raise ValueError(f"state axes: expected shape (3, 3), got {ax.shape}")
        axes = []
        for p_, lo, hi in ax:
            if p_:
                axes.append(Periodic(float(lo), float(hi)))
            else:
                axes.append(Walls(None if np.isnan(lo) else float(lo),
                                  None if np.isnan(hi) else float(hi)))
        kn, gn, mu, gt = (float(v) for v in np.asarray(state["contact"], dtype=float))
        contact = ContactModel(kn, gn, mu, gt if mu > 0 else None)
        ids = np.asarray(state["ids"], dtype=np.int64)
        n = ids.shape[0]
        if contact.has_friction and ("omega" not in state or "torque" not in state):
            raise ValueError("state: a frictional state needs omega and torque")
        # build from the saved list positions in the saved order: the stable counting
        # sort then keeps that order and reproduces the saved neighbour list
        new = cls(state["x0"], state["radius"], state["mass"],
                  angular_velocities=state.get("omega") if contact.has_friction else None,
                  box=Box(*axes), contact=contact, gravity=state["gravity"],
                  dt=float(state["dt"]), skin=float(state["skin"]))
        if new._engine.state_arrays()["ids"].tolist() != list(range(n)):
            raise ValueError("state: x0 is not in cell order; the state is corrupt")
        for name in ("x", "v", "f") + (("omega", "torque") if contact.has_friction else ()):
            _array(f"state {name}", state[name], (3,), n)
        new._engine.load_state_arrays(state)
        # the Python-side copies are kept in caller order
        new._radii = np.empty(n)
        new._radii[ids] = np.asarray(state["radius"], dtype=float)
        new._masses = np.empty(n)
        new._masses[ids] = np.asarray(state["mass"], dtype=float)
        new._steps = int(state["steps"])
        new._forces_valid = bool(state["forces_valid"])
        return new

    # ---------------------------------------------------------------- views for tools

    @property
    def engine(self):
        """The compiled engine (schedules, lists, grid); an expert interface."""
        return self._engine

    def to_scene(self) -> dict:
        """The current state as a plain scene dict (see :mod:`dempar.lammps`)."""
        axes = []
        for ax in self._box.axes:
            if isinstance(ax, Periodic):
                axes.append({"kind": "periodic", "lo": float(ax.lo), "hi": float(ax.hi)})
            else:
                axes.append({"kind": "walls", "lo": ax.lo, "hi": ax.hi})
        return {
            "positions": self.positions, "velocities": self.velocities,
            "omega": self.angular_velocities, "radii": self.radii, "masses": self.masses,
            "axes": axes, "kn": self._contact.kn, "gamma_n": self._contact.gamma_n,
            "friction": self._contact.friction, "gamma_t": self._contact.tangential_damping,
            "gravity": tuple(self._gravity), "dt": self._dt, "skin": self._skin,
        }
