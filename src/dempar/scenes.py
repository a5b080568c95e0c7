"""Reference scenes (docs/benchmarks.md, "Reference scenes") and small verification set-ups."""

from __future__ import annotations

import math

import numpy as np

from ._checks import LOST, integer, is_int, real
from .model import Box, ContactModel, Periodic, Walls
from .placement import BATCH, Jammed, lattice, place_random
from .system import MAX_PARTICLES, ParticleSystem

#: settle sizes: name -> (nx, nz); N = nx * nx * nz
SIZES: dict[str, tuple[int, int]] = {"small": (25, 10), "large": (40, 40), "huge": (80, 80)}

#: the settle contact law: LAMMPS ``gran/hooke 2000.0 NULL 50.0 NULL 0.0 0``
SETTLE_CONTACT = ContactModel(kn=2000.0, gamma_n=50.0)
#: the friction variant: ``gran/hooke 2000.0 NULL 50.0 NULL 0.5 1``
SETTLE_FRICTION = ContactModel(kn=2000.0, gamma_n=50.0, friction=0.5, gamma_t=25.0)


def settle_positions(nx: int, nz: int, seed: int = 0, spacing: float = 1.1,
                     jitter: float = 0.01) -> np.ndarray:
    """Jittered simple-cubic lattice of the settle scene, (nx*nx*nz, 3).

    Row ``ix + nx * (iy + nx * iz)`` sits at ``0.55 + 1.1 * (ix, iy, iz)`` plus a
    uniform jitter in ``[-jitter, jitter)`` per coordinate from
    ``numpy.random.default_rng(seed)``.
    """
    nx, nz = integer("settle: nx", nx, 1), integer("settle: nz", nz, 1)
    integer("settle: seed", seed, 0)
    if nx * nx * nz > MAX_PARTICLES:
        raise ValueError(f"settle: nx * nx * nz = {nx * nx * nz} particles, above the "
                         f"{MAX_PARTICLES} a system holds")
    if not real("settle: spacing", spacing) > 0:
        raise ValueError(f"settle: spacing must be a finite number > 0, got {spacing!r}")
    if not real("settle: jitter", jitter) >= 0:
        raise ValueError(f"settle: jitter must be a finite number >= 0, got {jitter!r}")
    try:
        return lattice((nx, nx, nz), spacing, jitter=jitter, seed=seed)
    except ValueError as exc:
        raise ValueError(f"settle: jitter = {exc}") from None


def settle(nx: int = 25, nz: int = 10, *, size: str | None = None, seed: int = 0,
           friction: bool = False, dt: float = 0.001, skin: float | None = None) -> ParticleSystem:
    """The ``settle`` bed: unit spheres falling onto a floor in an x-y periodic box.

    ``size`` ("small", "large", "huge") overrides nx and nz.
    """
    if size is not None:
        if not isinstance(size, str) or size not in SIZES:
            raise ValueError(f"size: unknown settle size {size!r}; choose one of {', '.join(SIZES)}")
        nx, nz = SIZES[size]
    if not isinstance(friction, (bool, np.bool_)):
        raise ValueError(f"settle: friction is a flag (True: the friction variant, Coulomb "
                         f"0.5), got {friction!r}")
    # the x-y periodic box of 1.1 nx must hold 3 cells of a diameter plus the skin
    if skin is None and is_int(nx) and nx < 4:
        raise ValueError(f"settle: nx must be >= 4 (the periodic box needs 3 neighbour "
                         f"cells across), got {nx}")
    integer("settle: nx", nx, 1)
    x = settle_positions(nx, nz, seed)
    n = x.shape[0]
    length = 1.1 * nx
    box = Box(x=Periodic(0.0, length), y=Periodic(0.0, length), z=Walls(lo=0.0))
    contact = SETTLE_FRICTION if friction else SETTLE_CONTACT
    return ParticleSystem(x, np.full(n, 0.5), np.ones(n), box=box, contact=contact,
                          gravity=(0.0, 0.0, -1.0), dt=dt, skin=skin)


def random_dense(n: int, *, seed: int = 0, box_length: float | None = None,
                 radius_range: tuple[float, float] = (0.3, 0.6), periodic=(True, True, True),
                 friction: float = 0.0, velocity_scale: float = 0.5, fill: float = 0.45,
                 skin: float = 0.2) -> ParticleSystem:
    """Random polydisperse spheres with many contacts (overlaps kept below 50%).

    Used to compare every method with the serial reference.  Placement is
    random and sequential, as for scene files' random groups but with overlaps: a
    candidate is rejected when it would overlap an earlier sphere by more than a
    third of the smaller radius, and centres keep 0.6 r from a wall.  How dense that gets
    depends on the radii: at n = 300, fill 0.48 places the default range and 0.55
    equal radii, while (0.1, 0.6) stops between 0.45 and 0.5 as the seed goes; a
    fill it cannot reach is a ValueError naming fill after 50 n + 200 batches of
    32 candidates.  Masses are uniform in [0.5, 2],
    velocities (and with friction spins) normal with ``velocity_scale``, and
    gravity is tilted, (0.1, -0.2, -1), so that no symmetry hides an error: in a
    box periodic along a gravity component the momentum grows and
    :meth:`~dempar.ParticleSystem.potential_energy` is refused; set
    ``system.gravity`` to change it.
    """
    n = integer("random_dense: n", n, 0)
    integer("random_dense: seed", seed, 0)
    if n > MAX_PARTICLES:
        raise ValueError(f"random_dense: n = {n} is above the {MAX_PARTICLES} particles a "
                         "system holds")
    try:
        if any(isinstance(r, (bool, np.bool_)) for r in radius_range):
            raise TypeError     # not taken as 1.0, as no other number here takes them
        rmin, rmax = (float(r) for r in radius_range)
    except (TypeError, ValueError):
        raise ValueError(f"random_dense: radius_range must be two numbers, got {radius_range!r}") from None
    if not (math.isfinite(rmin) and math.isfinite(rmax) and 0 < rmin <= rmax):
        raise ValueError(f"random_dense: radius_range needs 0 < min <= max, got {radius_range!r}")
    def number(x) -> bool:
        # numpy's scalars as well as Python's; not True/False
        return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(
            x, (bool, np.bool_))
    if not (number(fill) and 0 < fill <= 0.6):
        raise ValueError(f"random_dense: fill (volume fraction) must be in (0, 0.6], got {fill!r}")
    if not (number(skin) and 0 < skin < LOST):
        raise ValueError(f"random_dense: skin must be a finite number > 0, got {skin!r}")
    if not rmax < 1e100:
        # a box of such spheres would overflow its volume
        raise ValueError(f"random_dense: radius_range {radius_range!r} is beyond 1e100; "
                         "rescale the units")
    if box_length is not None and not (number(box_length) and 0 < box_length <= LOST):
        # beyond 1e300 a position is taken as overflowed
        raise ValueError(f"random_dense: box_length must be a number in (0, 1e300], got "
                         f"{box_length!r}")
    if not (number(velocity_scale) and 0 <= velocity_scale < LOST):
        raise ValueError(f"random_dense: velocity_scale must be a finite number >= 0, got "
                         f"{velocity_scale!r}")
    try:
        flags = tuple(periodic)
    except TypeError:
        flags = ()
    if len(flags) != 3 or not all(isinstance(p, (bool, np.bool_)) for p in flags):
        raise ValueError(f"random_dense: periodic needs 3 flags True/False (x, y, z), got "
                         f"{periodic!r}")
    periodic = tuple(bool(p) for p in flags)
    rng = np.random.default_rng(seed)
    radii = rng.uniform(rmin, rmax, size=n)
    if box_length is None:
        vol = (4.0 / 3.0) * np.pi * np.sum(radii**3) / fill
        # the fill of what centres may reach: a walled axis loses 0.6 r at each wall
        # (below), about 1.2 r_mean / 3 of length for each walled axis
        walled = 3 - sum(periodic)
        box_length = max(vol ** (1.0 / 3.0) + 0.4 * walled * float(radii.mean() if n else 0.0),
                         3.2 * (2 * rmax + skin))
    L = float(box_length)
    frac = (4.0 / 3.0) * np.pi * np.sum(radii**3) / L / L / L     # L**3 may overflow
    # fill = 0.6 gives a box whose fraction rounds a hair above 0.6
    if frac > 0.6 * (1.0 + 1e-12):
        raise ValueError(f"random_dense: {n} spheres in a box of {L:g} would fill {frac:.3g} "
                         "of it, above the 0.6 that fill allows; enlarge box_length or lower n")
    # overlaps up to a third of the smaller radius give many contacts; a wall
    # overlap of at most 0.4 radius is up to half of it (the kernels' limit), as a
    # sphere placed there and moving in failed in its first steps
    # (the grid capped at ~8 cells per sphere: tiny spheres in a box set by the skin)
    try:
        pos = place_random(rng, radii, np.zeros(3), np.full(3, L),
                           [L if p else None for p in periodic], overlap=1.0 / 3.0,
                           wall_margin=0.6, max_cells=int(2.0 * max(n, 1) ** (1.0 / 3.0) + 3))
    except Jammed as exc:
        raise ValueError(f"random_dense: fill = {fill:g} is beyond what random "
                         f"placement reaches for radius_range {radius_range!r}: "
                         f"{exc.placed} of {n} spheres placed in {exc.batches} batches of "
                         f"{BATCH} candidates; lower fill (0.45 is the default)") from None
    axes = [Periodic(0.0, L) if p else Walls(0.0, L) for p in periodic]
    contact = ContactModel(kn=2000.0, gamma_n=50.0, friction=friction)
    vel = rng.normal(scale=velocity_scale, size=(n, 3))
    masses = rng.uniform(0.5, 2.0, size=n)
    omega = rng.normal(scale=velocity_scale, size=(n, 3)) if friction > 0 else None
    return ParticleSystem(pos, radii, masses, vel, omega, box=Box(*axes), contact=contact,
                          gravity=(0.1, -0.2, -1.0), dt=0.0005, skin=skin)
