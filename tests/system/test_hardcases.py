"""Hard cases: each ends in a correct result or a clear error, never NaN, a hang or a crash.

Trajectories are stepped on one thread; the multi-chunk code paths are checked by
evaluating forces on 1, 2 and 4 threads against ``dempar.reference.forces`` at
the start and at the end of each run.  (On a shared machine with few cores an
OpenMP team that has to wait for a descheduled thread at every barrier makes
multi-thread stepping hundreds of times slower: on a busy 2-core machine 400 steps
of 420 spheres can take 12.8 s instead of 0.012 s.)
"""

import math

import numpy as np
import pytest

import dempar
from dempar import (METHODS, Box, ContactModel, ParticleSystem, Periodic, SimulationError,
                    Walls, reference, schedule)
from dempar.scenes import SETTLE_CONTACT

THREADS = (1, 2, 4)


# --------------------------------------------------------------- helpers

def place(radii, lengths, periodic, seed=0, max_overlap=0.2, lo=None):
    """Random centres in a box, overlaps below ``max_overlap`` x the smaller radius.

    ``lengths``: box edge per axis; ``periodic``: minimum image per axis; on a
    non-periodic axis centres keep a radius from both faces (``lo`` per axis, 0).
    """
    rng = np.random.default_rng(seed)
    radii = np.asarray(radii, dtype=float)
    L = np.asarray(lengths, dtype=float)
    lo = np.zeros(3) if lo is None else np.asarray(lo, dtype=float)
    per = np.asarray(periodic, dtype=bool)
    x = np.empty((len(radii), 3))
    for i, r in enumerate(radii):
        for _ in range(20_000):
            c = lo + np.where(per, rng.uniform(0, 1, 3) * L,
                              r + rng.uniform(0, 1, 3) * np.maximum(L - 2 * r, 0))
            d = x[:i] - c
            d[:, per] -= L[per] * np.round(d[:, per] / L[per])
            ov = radii[:i] + r - np.sqrt((d * d).sum(axis=1))
            if not np.any(ov > max_overlap * np.minimum(radii[:i], r)):
                break
        else:
            raise RuntimeError("could not place the spheres; lower the fill")
        x[i] = c
    return x


def brute_contacts(s):
    """Touching pairs (overlap > 0) by all pairs, minimum image."""
    r = s.radii
    i, j, d = reference.pair_branches(s)
    return int(np.count_nonzero((d * d).sum(axis=1) < (r[i] + r[j]) ** 2))


def mechanical_energy(s):
    """Kinetic + rotational + gravitational + spring energy (pairs and walls)."""
    x, r, m, kn = s.positions, s.radii, s.masses, s.contact.kn
    e = s.kinetic_energy() + s.rotational_energy() - float((m[:, None] * x * s.gravity).sum())
    i, j, d = reference.pair_branches(s)
    ov = np.clip(r[i] + r[j] - np.sqrt((d * d).sum(axis=1)), 0, None)
    e += 0.5 * kn * float((ov**2).sum())
    for a, ax in enumerate(s.box.axes):
        if isinstance(ax, Walls):
            if ax.lo is not None:
                e += 0.5 * kn * float((np.clip(r - (x[:, a] - ax.lo), 0, None) ** 2).sum())
            if ax.hi is not None:
                e += 0.5 * kn * float((np.clip(r - (ax.hi - x[:, a]), 0, None) ** 2).sum())
    return e


def assert_forces_match_reference(s, methods=METHODS, threads=THREADS, rtol=1e-12):
    f_ref, t_ref = reference.forces(s)
    scale = max(np.abs(f_ref).max(), 1e-300)
    for m in methods:
        for t in threads:
            f = s.compute_forces(m, t)
            assert np.isfinite(f).all()
            err = np.abs(f - f_ref).max() / scale
            assert err < rtol, f"{m} T={t}: forces differ from the reference by {err:.3g}"
            if t_ref is not None:
                tq = s.torques
                terr = np.abs(tq - t_ref).max() / max(np.abs(t_ref).max(), 1e-300)
                assert terr < rtol, f"{m} T={t}: torques differ by {terr:.3g}"


def every_method_one_trajectory(s, steps, tol=1e-10) -> dict:
    """Step a copy of s with each method (1 thread); they follow one trajectory.

    Returns the stepped copies by method.
    """
    runs = {}
    for m in METHODS:
        runs[m] = s.copy()
        runs[m].step(steps, m, 1)
        first = runs[METHODS[0]]
        assert np.abs(runs[m].positions - first.positions).max() < tol, m
    return runs


def fcc_crystal(contact, dt_fraction, cells=4, squeeze=0.999, seed=0, speed=0.05):
    """A periodic FCC crystal (12 contacts each, overlaps 1e-3), random velocities."""
    a = math.sqrt(2.0) * squeeze
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    cell = np.array([[i, j, k] for i in range(cells) for j in range(cells) for k in range(cells)])
    x = ((cell[:, None, :] + basis[None, :, :]).reshape(-1, 3) + 0.01) * a
    n = len(x)
    L = a * cells
    v = np.random.default_rng(seed).normal(scale=speed, size=(n, 3))
    v -= v.mean(axis=0)
    box = Box(Periodic(0, L), Periodic(0, L), Periodic(0, L))
    at_rest = ParticleSystem(x, np.full(n, 0.5), np.ones(n), box=box, contact=contact, dt=1e-7)
    return ParticleSystem(x, np.full(n, 0.5), np.ones(n), v, box=box, contact=contact,
                          dt=dt_fraction * at_rest.max_stable_dt())


# --------------------------------------------------------------- the stability limit

def documented_limit(contact, masses):
    """docs: min(t_c/10 of the stiffest contact, m_eff = m_min/2; 0.25/gamma_n)."""
    limit = contact.contact_time(0.5 * min(masses)) / 10.0
    if contact.gamma_n > 0:
        limit = min(limit, 0.25 / contact.gamma_n)
    return limit


@pytest.mark.parametrize("contact", [SETTLE_CONTACT, ContactModel(2000.0, 0.0),
                                     ContactModel(2000.0, 1000.0)],
                         ids=["settle", "elastic", "overdamped"])
def test_dt_above_the_limit_is_refused(contact):
    """max_stable_dt is the documented limit; a dt above it is refused and the limit
    itself is taken."""
    x = [[0, 0, 0], [1.0, 0, 0], [3, 0, 0]]
    masses = [1.0, 0.3, 2.0]
    limit = documented_limit(contact, masses)

    def make(dt):
        return ParticleSystem(x, [0.5, 0.5, 0.5], masses, contact=contact, dt=dt)

    assert make(limit).max_stable_dt() == pytest.approx(limit, rel=1e-14)
    if contact.gamma_n == 1000.0:
        assert limit == 0.25 / 1000.0     # the 0.25/gamma_n branch binds
    for bad in (limit * (1 + 1e-9), 2 * limit):
        with pytest.raises(ValueError, match="stable limit"):
            make(bad)
    make(limit)                           # the limit itself is accepted


def test_settle_bed_at_the_limit_stays_bounded():
    """settle law, dt = 0.99 x limit (0.25/gamma_n = 5e-3): 3,000 steps, energy never rises.

    Observed: mechanical energy falls from 316.8 to 209.4 and falls between every
    pair of checkpoints (before the limit change, at 0.99 x t_c/10 = 5.35e-3: to
    209.1, the largest rise 1e-13, round-off).
    """
    limit = dempar.settle(6, 4).max_stable_dt()
    s = dempar.settle(6, 4, dt=0.99 * limit)
    e = [mechanical_energy(s)]
    for _ in range(30):
        s.step(100, "multicolour", 1)
        e.append(mechanical_energy(s))
    assert np.isfinite(s.velocities).all()
    assert np.diff(e).max() < 1e-9 * e[0]
    assert e[-1] < 0.7 * e[0]


def test_crystal_at_the_limit_stays_bounded_settle_law():
    """FCC, 12 contacts per sphere, settle law at 0.99 x limit: energy only falls."""
    s = fcc_crystal(SETTLE_CONTACT, 0.99)
    e0 = mechanical_energy(s)
    s.step(500, "multicolour", 1)
    assert mechanical_energy(s) <= e0


@pytest.mark.parametrize("gamma_n", [200.0, 1000.0])
def test_strongly_damped_crystal_at_the_limit_stays_bounded(gamma_n):
    """Physically the energy of a damped crystal without gravity can only fall.

    With the old limit min(t_c/10, 1/gamma_n), 0.99 x the limit diverged:
    gamma_n = 200 (t_c/10 = 4.97e-3 bound) blew up to a 50% overlap in 24 steps,
    gamma_n = 1000 (1/gamma_n) by step 153, and the energy of gamma_n = 400 rose
    from 2.5 to 397.  With 0.25/gamma_n every case from gamma_n = 100 to 10,000
    falls to the crystal's static 1.536.
    """
    s = fcc_crystal(ContactModel(2000.0, gamma_n), 0.99)
    e0 = mechanical_energy(s)
    s.step(300, "multicolour", 1)
    assert mechanical_energy(s) <= e0


# --------------------------------------------------------------- overlaps beyond 50%

def head_on(speed, skin):
    return ParticleSystem([[0, 0, 0], [1.2, 0, 0]], [0.5, 0.5], [1.0, 1.0],
                          [[speed, 0, 0], [-speed, 0, 0]], contact=SETTLE_CONTACT,
                          dt=1e-3, skin=skin)


def run_head_on(speed, skin, steps=200):
    """Step one at a time; (error or None, largest overlap seen at a step end)."""
    s = head_on(speed, skin)
    worst = 0.0
    for _ in range(steps):
        try:
            s.step(1, "multicolour", 1)
        except SimulationError as exc:
            return s, exc, max(worst, 1.0 - abs(np.diff(s.positions[:, 0])[0]))
        assert np.isfinite(s.positions).all() and np.isfinite(s.velocities).all()
        worst = max(worst, 1.0 - abs(np.diff(s.positions[:, 0])[0]))
    return s, None, worst


@pytest.mark.parametrize("speed,skin", [(60.0, 0.15), (30.0, 0.15), (60.0, 0.3)])
def test_violent_impact_is_a_clear_error(speed, skin):
    """A head-on impact too fast for the time step stops with an 'overlap' error naming the
    step and the pair, in a finite state."""
    s, exc, worst = run_head_on(speed, skin)
    assert exc is not None and exc.reason == "overlap"
    assert set(exc.particles) == {0, 1}
    assert exc.step == s.steps_done and f"step {exc.step}" in str(exc)
    assert "particles 0 and 1" in str(exc)
    # the system holds the state the error describes: finite, and overlapping > 50%
    assert np.isfinite(s.positions).all() and np.isfinite(s.velocities).all()
    assert worst > 0.25


@pytest.mark.parametrize("speed,skin", [(20.0, 0.3), (15.0, 0.3), (30.0, 2.0), (60.0, 2.0)])
def test_overlap_beyond_half_radius_never_passes_silently(speed, skin):
    """The overlap check runs in the force loop at every step, not only at list
    rebuilds: a head-on pair either stays within half a radius (and on its own side)
    or stops with an 'overlap' error, whatever the skin (these speeds and skins reach
    overlaps of 0.28-0.57 between rebuilds)."""
    s, exc, worst = run_head_on(speed, skin)
    if exc is None:
        assert worst <= 0.25, f"overlap {worst:.3f} (> half the radius) was never reported"
        x = s.positions[:, 0]
        assert x[0] < x[1], "the spheres passed through each other"
    else:
        assert exc.reason == "overlap" and set(exc.particles) == {0, 1}


# --------------------------------------------------------------- coincident centres

def test_construction_refuses_coincident_and_deep_overlaps():
    """Coincident centres and overlaps beyond half the smaller radius are refused at build,
    naming the pair; 49% is taken."""
    c = SETTLE_CONTACT
    for gap in (0.0, 1e-300, 0.2):   # centre distance; radii 0.5 and 0.5
        with pytest.raises(ValueError, match="overlap") as e:
            ParticleSystem([[1, 1, 1], [1 + gap, 1, 1]], [0.5, 0.5], [1, 1], contact=c, dt=1e-3)
        assert "particles 0 and 1" in str(e.value)
    # 49% of the smaller radius is allowed (radii 0.5 and 0.2: limit 0.1)
    ParticleSystem([[0, 0, 0], [0.7 - 0.098, 0, 0]], [0.5, 0.2], [1, 1], contact=c, dt=1e-3)
    with pytest.raises(ValueError, match="overlap"):
        ParticleSystem([[0, 0, 0], [0.7 - 0.102, 0, 0]], [0.5, 0.2], [1, 1], contact=c, dt=1e-3)
    # the setter refuses the same
    s = ParticleSystem([[0, 0, 0], [2, 0, 0]], [0.5, 0.5], [1, 1], contact=c, dt=1e-3)
    with pytest.raises(ValueError, match="overlap"):
        s.positions = [[0, 0, 0], [0, 0, 0]]


def coincident_pair():
    """Two spheres whose centres coincide exactly after 2 steps, with no list rebuild.

    dt = 2**-8 and speed 128 move each sphere by exactly 0.5 per step: distance 2,
    1 (touching: no force), 0 (coincident), then apart.  A skin of 3 means no
    rebuild happens in between, so only a check in the force loop can see it.
    """
    return ParticleSystem([[-1.0, 0, 0], [1.0, 0, 0]], [0.5, 0.5], [1.0, 1.0],
                          [[128.0, 0, 0], [-128.0, 0, 0]], contact=SETTLE_CONTACT,
                          dt=2.0**-8, skin=3.0)


def test_pair_law_gives_zero_force_at_zero_distance():
    """At exactly zero distance no normal is defined: the pair law gives zero force.

    Whether or not the step also reports the overlap (see the next test), the force
    evaluated at the coincident state is exactly zero and nothing is NaN.
    """
    s = coincident_pair()
    try:
        s.step(2, "full-list", 1)
    except SimulationError as exc:
        assert exc.reason == "overlap" and set(exc.particles) == {0, 1}
    x = s.positions
    assert np.array_equal(x[0], x[1])                  # exactly coincident
    assert np.array_equal(s.forces, np.zeros((2, 3)))  # the evaluation at that state
    f_ref, _ = reference.forces(s)
    assert np.array_equal(f_ref, np.zeros((2, 3)))
    np.testing.assert_array_equal(s.velocities, [[128.0, 0, 0], [-128.0, 0, 0]])
    assert np.isfinite(s.positions).all() and np.isfinite(s.velocities).all()


def test_coincident_centres_between_rebuilds_are_an_overlap_error():
    """Centres that coincide between two list rebuilds stop the run as an overlap at that
    step."""
    s = coincident_pair()
    with pytest.raises(SimulationError) as e:
        s.step(4, "full-list", 1)
    assert e.value.reason == "overlap" and set(e.value.particles) == {0, 1}
    assert e.value.step == 2


# --------------------------------------------------------------- a clump in one cell

@pytest.mark.parametrize("friction", [0.0, 0.5])
def test_clump_in_one_cell(friction):
    """55 spheres in one cell (skin 3, cell edge 4): every method matches the reference."""
    n = 55
    x = place(np.full(n, 0.5), (4.8, 4.8, 4.8), (False,) * 3, seed=2, max_overlap=0.45)
    x = x - x.min(axis=0)
    rng = np.random.default_rng(3)
    c = ContactModel(2000.0, 50.0, friction=friction)
    w = rng.normal(size=(n, 3)) if friction else None
    s = ParticleSystem(x, np.full(n, 0.5), rng.uniform(0.5, 2.0, n), rng.normal(size=(n, 3)),
                       w, contact=c, gravity=(0, 0, -1), dt=2e-4, skin=3.0)
    assert s.engine.grid()[0] == (1, 1, 1)
    assert brute_contacts(s) > n          # it is dense
    assert_forces_match_reference(s)
    # multicolour has a single block: nothing to share out
    for t in (2, 4, 8):
        assert schedule.speedup_bound(s, "multicolour", t) == pytest.approx(1.0, abs=0.05)
        assert not schedule.check(s, "multicolour", t)
    # and every method follows one trajectory
    runs = every_method_one_trajectory(s, 200)
    ref = runs[METHODS[0]]
    # the team that builds the one block's sweep: more threads than blocks
    r8 = s.copy()
    r8.step(200, "multicolour", 8)
    assert np.array_equal(r8.positions, runs["multicolour"].positions)
    assert ref.engine.grid()[0] == (1, 1, 1)
    assert_forces_match_reference(ref)


# --------------------------------------------------------------- periodic crossings

def test_many_periodic_crossings_keep_positions_wrapped_and_momentum():
    """Drift (40, -25, 15) through an 8^3 periodic box: ~50 crossings in x in 5,000 steps.

    No gravity, no walls: total momentum is conserved to round-off (< 1e-12 of
    the sum of |m v|; observed ~1e-15), positions stay in [0, L), and Galilean
    invariance holds: the drifting bed minus the drift equals the resting bed (to
    1e-9 over 300 steps; the list-build times differ).
    """
    L, n = 8.0, 150
    rng = np.random.default_rng(7)
    radii = rng.uniform(0.35, 0.5, n)
    x = place(radii, (L, L, L), (True,) * 3, seed=8)
    box = Box(Periodic(0, L), Periodic(0, L), Periodic(0, L))
    drift = np.array([40.0, -25.0, 15.0])
    v = rng.normal(scale=0.5, size=(n, 3))
    m = rng.uniform(0.5, 2.0, n)
    moving = ParticleSystem(x, radii, m, v + drift, box=box, contact=SETTLE_CONTACT, dt=2e-3)
    resting = ParticleSystem(x, radii, m, v, box=box, contact=SETTLE_CONTACT, dt=2e-3)
    p0 = (m[:, None] * moving.velocities).sum(axis=0)
    scale = np.abs(m[:, None] * moving.velocities).sum()
    moving.step(300, "multicolour", 1)
    resting.step(300, "multicolour", 1)
    shifted = (moving.positions - drift * moving.time) % L
    d = shifted - resting.positions
    d -= L * np.round(d / L)
    assert np.abs(d).max() < 1e-9
    for _ in range(4):
        moving.step(1175, "multicolour", 1)
        xs = moving.positions
        assert np.isfinite(xs).all() and xs.min() >= 0.0 and xs.max() < L
        p = (m[:, None] * moving.velocities).sum(axis=0)
        assert np.abs(p - p0).max() < 1e-12 * scale
    assert moving.time * drift[0] / L > 45         # crossings in x
    assert brute_contacts(moving) == moving.contacts()


# --------------------------------------------------------------- degenerate sizes and boxes

def test_no_particles():
    """A system of no spheres builds, steps and evaluates (shape (0, 3)) on every method."""
    s = ParticleSystem(np.zeros((0, 3)), [], [], box=Box(z=Walls(lo=0.0)),
                       contact=SETTLE_CONTACT, gravity=(0, 0, -1), dt=1e-3)
    assert s.n == 0 and s.max_stable_dt() == math.inf
    for m in METHODS:
        for t in (1, 2):
            assert s.compute_forces(m, t).shape == (0, 3)
            s.step(10, m, t)
    assert s.positions.shape == (0, 3) and s.velocities.shape == (0, 3)
    assert s.kinetic_energy() == 0.0 and s.contacts() == 0 and s.wall_contacts() == 0
    assert s.copy().n == 0 and s.to_scene()["positions"].shape == (0, 3)
    assert s.steps_done == 10 * 2 * len(METHODS)
    p = ParticleSystem(np.zeros((0, 3)), [], [], box=Box(Periodic(0, 5), Periodic(0, 5), Walls()),
                       contact=ContactModel(2000.0, 50.0, friction=0.5), dt=1e-3)
    p.step(5)
    assert p.angular_velocities.shape == (0, 3)


def test_one_particle():
    """A single sphere falls onto the floor and comes to rest at overlap m g / kn."""
    s = ParticleSystem([[1.0, 1.0, 2.0]], [0.5], [1.0], box=Box(z=Walls(lo=0.0)),
                       contact=SETTLE_CONTACT, gravity=(0, 0, -1), dt=1e-3)
    for m in METHODS:
        c = s.copy()
        c.step(5000, m, 1)
        assert c.positions[0, 2] == pytest.approx(0.5 - 1.0 / 2000.0, abs=1e-9)
        assert c.contacts() == 0 and c.wall_contacts() == 1
    # alone in a periodic box: no interaction with its own images
    p = ParticleSystem([[0.3, 4.0, 1.0]], [0.5], [1.0], [[3.0, -2.0, 0.0]],
                       box=Box(Periodic(0, 4), Periodic(0, 4), Periodic(0, 4)),
                       contact=SETTLE_CONTACT, dt=1e-3)
    p.step(2000, "multicolour", 1)
    np.testing.assert_allclose(p.positions, [[(0.3 + 6.0) % 4.0, (4.0 - 4.0) % 4.0, 1.0]],
                               atol=1e-12)
    np.testing.assert_array_equal(p.velocities, [[3.0, -2.0, 0.0]])


def test_single_cell_along_an_axis():
    """A slab between walls 1.2 apart holds one cell in z; x, y periodic."""
    L, n = 10.0, 70
    x = place(np.full(n, 0.5), (L, L, 1.0), (True, True, False), seed=4,
              max_overlap=0.3, lo=(0, 0, 0.1))
    rng = np.random.default_rng(5)
    s = ParticleSystem(x, np.full(n, 0.5), np.ones(n), rng.normal(size=(n, 3)),
                       box=Box(Periodic(0, L), Periodic(0, L), Walls(0.0, 1.2)),
                       contact=SETTLE_CONTACT, gravity=(0, 0, -1), dt=1e-3)
    assert s.engine.grid()[0][2] == 1
    assert_forces_match_reference(s)
    ref = every_method_one_trajectory(s, 300)[METHODS[0]]
    assert ref.engine.grid()[0][2] == 1
    assert_forces_match_reference(ref)


@pytest.mark.parametrize("cells", [3, 4, 5])
def test_periodic_axis_of_three_to_five_cells(cells):
    """Exactly 3 cells (coloured mod 3), 4, and 5 (reduced to 4 for colouring)."""
    edge = 1.0 + 0.3                              # diameter + skin
    L = cells * edge
    n = int(0.4 * L**3 / (math.pi / 6))          # 40% solid fraction
    x = place(np.full(n, 0.5), (L, L, L), (True,) * 3, seed=cells, max_overlap=0.3)
    rng = np.random.default_rng(cells)
    s = ParticleSystem(x, np.full(n, 0.5), np.ones(n), rng.normal(size=(n, 3)),
                       box=Box(Periodic(0, L), Periodic(0, L), Periodic(0, L)),
                       contact=SETTLE_CONTACT, dt=1e-3, skin=0.3)
    assert s.engine.grid()[0] == ((4, 4, 4) if cells == 5 else (cells,) * 3)
    assert_forces_match_reference(s)
    for t in (2, 3, 4):
        assert not schedule.check(s, "multicolour", t)


def test_periodic_axis_shorter_than_three_cells_is_refused():
    """A periodic axis shorter than three cells is refused."""
    edge = 1.0 + 0.3
    kw = dict(contact=SETTLE_CONTACT, dt=1e-3, skin=0.3)
    for L in (3 * edge * (1 - 1e-9), 2 * edge, 1.0):
        with pytest.raises(ValueError, match="3 cells"):
            ParticleSystem([[0.5 * L, 0.5, 0.5]], [0.5], [1.0],
                           box=Box(x=Periodic(0, L)), **kw)
    # the skin counts: shrinking it makes the same box acceptable
    ParticleSystem([[1.0, 0.5, 0.5]], [0.5], [1.0], box=Box(x=Periodic(0, 3.4)),
                   contact=SETTLE_CONTACT, dt=1e-3, skin=0.1)


# --------------------------------------------------------------- extreme polydispersity

def polydisperse_bed(seed=0, periodic_z=False, friction=0.0):
    """Radius ratio 10 (0.5 and 0.05, one small sphere in three by number), one density."""
    L, n = 7.0, 420
    radii = np.where(np.arange(n) % 3 == 0, 0.05, 0.5)
    radii = radii[np.random.default_rng(seed).permutation(n)]
    x = place(radii, (L, L, L), (True, True, periodic_z), seed=seed, max_overlap=0.3)
    rng = np.random.default_rng(seed + 1)
    zax = Periodic(0, L) if periodic_z else Walls(0.0, L)
    c = ContactModel(2000.0, 50.0, friction=friction)
    w = rng.normal(size=(n, 3)) if friction else None
    s = ParticleSystem(x, radii, None, rng.normal(scale=0.5, size=(n, 3)), w,
                       box=Box(Periodic(0, L), Periodic(0, L), zax), contact=c,
                       gravity=(0, 0, 0) if periodic_z else (0, 0, -1), dt=1e-4,
                       density=6 / math.pi, skin=0.1)
    return s


@pytest.mark.parametrize("friction", [0.0, 0.5])
def test_extremely_polydisperse_bed(friction):
    """A bed of radius ratio 10 (mass ratio 1000): cells sized by the largest sphere, the
    stable dt by the lightest, forces the reference's."""
    s = polydisperse_bed(friction=friction)
    m = s.masses
    assert m.max() / m.min() == pytest.approx(1000.0)
    counts, _, widths = s.engine.grid()
    assert all(w >= 2 * 0.5 + s.skin for w in widths)     # cells sized by the largest
    assert s.max_stable_dt() == pytest.approx(
        s.contact.contact_time(m.min() / 2) / 10, rel=1e-14)
    assert brute_contacts(s) == s.contacts()
    assert_forces_match_reference(s)
    ref = every_method_one_trajectory(s, 400)[METHODS[0]]
    assert brute_contacts(ref) == ref.contacts()
    assert_forces_match_reference(ref)


def test_extremely_polydisperse_momentum_in_closed_periodic_box():
    """A periodic polydisperse bed keeps its momentum over 2,000 steps, to 1e-12."""
    s = polydisperse_bed(seed=3, periodic_z=True)
    m = s.masses[:, None]
    p0 = (m * s.velocities).sum(axis=0)
    scale = np.abs(m * s.velocities).sum()
    s.step(2000, "multicolour", 1)
    assert np.abs((m * s.velocities).sum(axis=0) - p0).max() < 1e-12 * scale
    assert brute_contacts(s) == s.contacts()


# --------------------------------------------------------------- a long run

def long_settle(nx, nz, steps, every):
    s = dempar.settle(nx, nz)
    n = s.n
    top = s.positions[:, 2].max()
    energies = [mechanical_energy(s)]
    for _ in range(steps // every):
        s.step(every, "multicolour", 1)
        energies.append(mechanical_energy(s))
    x, v = s.positions, s.velocities
    assert s.n == n and s.steps_done == steps
    assert np.isfinite(x).all() and np.isfinite(v).all()
    assert x[:, 2].min() > 0.45 and x[:, 2].max() < top          # nobody lost or sunk
    L = 1.1 * nx
    assert x[:, :2].min() >= 0 and x[:, :2].max() < L
    e = np.array(energies)
    assert np.diff(e).max() < 1e-9 * e[0], "mechanical energy rose"
    return s, e


def test_long_run_ends_at_rest():
    """100,000 steps of settle nx=10, nz=5 (500 spheres, ~3 s at 1 thread).

    Observed at aef203e: mechanical energy 1374.94 -> 878.78, never rising between the
    5,000-step checkpoints; kinetic energy at the end 8.5e-7 (1.7e-9 per sphere);
    mean height 1.754.
    """
    s, e = long_settle(10, 5, 100_000, 5_000)
    assert s.kinetic_energy() / s.n < 1e-6
    assert np.abs(s.velocities).max() < 0.01
    assert e[-1] == pytest.approx(e[-2], rel=1e-6)                # no more change


@pytest.mark.slow
def test_long_run_small_ends_at_rest():
    """100,000 steps of settle "small" (6,250 spheres; 85-250 s on one thread here).

    A frictionless bed ten layers deep keeps creeping: observed kinetic energy
    1.1e-4 per sphere at the end (3e-3 at step 10,000), mechanical energy 34,375 ->
    21,455 and still falling by a few units per 10,000 steps; lowest centre 0.484.
    """
    s, e = long_settle(25, 10, 100_000, 10_000)
    assert s.kinetic_energy() / s.n < 1e-3


@pytest.mark.parametrize("seed", [7, 12])
def test_random_dense_in_a_closed_box_survives_its_first_steps(seed):
    """random_dense keeps centres 0.6 r from a wall (the kernels stop at 0.5 r), so a
    closed box with velocities pointing in survives its first steps (seeds 7 and 12
    start spheres close to a wall)."""
    s = dempar.random_dense(300, seed=seed, periodic=(False, False, False))
    r, x, lo, hi = s.radii, s.positions, 0.0, s.box.x.hi
    assert (np.minimum(x - lo, hi - x) >= 0.6 * r[:, None] - 1e-12).all()
    s.step(50, "private", 1)
