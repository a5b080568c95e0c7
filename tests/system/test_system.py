"""Forces of every method against the numpy reference; physics invariants; determinism."""

import dataclasses
import math
import pickle
import re

import numpy as np
import pytest

import dempar
from dempar import reference
from dempar.methods import method_code

from tests.helpers import max_rel_err

THREADS = [1, 2, 3, 4, 8, 16]   # 8 and 16 are oversubscribed on a 2-core machine


@pytest.mark.parametrize("method", dempar.METHODS)
@pytest.mark.parametrize("threads", THREADS)
def test_forces_match_reference(dense, method, threads):
    """Every method at every thread count gives the numpy reference's forces, to 1e-12
    relative, on a dense polydisperse periodic bed."""
    ref, _ = reference.forces(dense)
    f = dense.compute_forces(method, threads)
    assert max_rel_err(f, ref) < 1e-12


@pytest.mark.parametrize("method", dempar.METHODS)
@pytest.mark.parametrize("threads", [1, 2, 5, 16])
def test_friction_forces_and_torques_match_reference(dense_friction, method, threads):
    """With friction, every method's forces and torques are the reference's to 1e-12."""
    ref, tref = reference.forces(dense_friction)
    f = dense_friction.compute_forces(method, threads)
    assert max_rel_err(f, ref) < 1e-12
    assert max_rel_err(dense_friction.torques, tref) < 1e-12


@pytest.mark.parametrize("method", dempar.METHODS)
@pytest.mark.parametrize("threads", [1, 3])
def test_hertz_forces_and_torques_match_reference(dense_hertz, method, threads):
    """Under the Hertz law with friction and walls, every method's forces and torques are
    the reference's to 1e-12."""
    ref, tref = reference.forces(dense_hertz)
    assert max_rel_err(dense_hertz.compute_forces(method, threads), ref) < 1e-12
    assert max_rel_err(dense_hertz.torques, tref) < 1e-12
    assert dense_hertz.contacts() > 300 and dense_hertz.wall_contacts() > 10


@pytest.mark.parametrize("method", dempar.METHODS)
@pytest.mark.parametrize("threads", [1, 3, 16])
def test_walled_forces_match_reference(dense_walled, method, threads):
    """With walls on two axes (odd and even cell counts), every method's forces are the
    reference's to 1e-12."""
    ref, _ = reference.forces(dense_walled)
    assert max_rel_err(dense_walled.compute_forces(method, threads), ref) < 1e-12


def test_reference_sees_contacts(dense):
    """The comparison scene is dense: more contacts than spheres, so the force checks are
    not vacuous."""
    # guard against a vacuous comparison: the scene must be dense
    assert dense.contacts() > dense.n


def test_pair_forces_sum_to_zero():
    """Pair forces cancel: the total force is gravity's alone, to round-off."""
    s = dempar.random_dense(400, seed=9)
    f = s.compute_forces("multicolour", 2)
    external = s.masses[:, None] * s.gravity[None, :]
    assert np.abs((f - external).sum(axis=0)).max() < 1e-9 * np.abs(f).max()


def test_momentum_conserved_in_periodic_box_without_gravity():
    """Without gravity or walls, 500 steps keep the total momentum to round-off."""
    s0 = dempar.random_dense(300, seed=2)
    s = dempar.ParticleSystem(s0.positions, s0.radii, s0.masses, s0.velocities,
                              box=s0.box, contact=s0.contact, dt=0.0005, skin=0.2)
    p0 = (s.masses[:, None] * s.velocities).sum(axis=0)
    s.step(500, "hybrid", 2)
    p1 = (s.masses[:, None] * s.velocities).sum(axis=0)
    assert np.abs(p1 - p0).max() < 1e-11 * np.abs(s.masses[:, None] * s.velocities).sum()


@pytest.mark.parametrize("method", ["full-list", "multicolour"])
def test_bitwise_identical_across_thread_counts(method):
    """The deterministic methods give the same bits at 1, 2, 3 and 8 threads over 200
    steps."""
    runs = []
    for t in (1, 2, 3, 8):
        s = dempar.random_dense(400, seed=11, skin=0.1)
        s.step(200, method, t)
        runs.append((s.positions, s.velocities))
    for x, v in runs[1:]:
        assert np.array_equal(x, runs[0][0]) and np.array_equal(v, runs[0][1])


@pytest.mark.parametrize("scene", ["dense", "dense_walled"])
def test_rebuild_is_the_same_on_any_team(scene, request):
    """The order, list and chunks a rebuild leaves do not depend on the team that built it.

    Rebuilds are shared by the team (sort, list offsets, bands); any difference in
    the stable sort or the offsets would show here as a different list.
    """
    base = request.getfixturevalue(scene)
    code = method_code("private")
    runs = []
    for t in (1, 2, 3, 8):
        s = base.copy()
        s.engine.rebuild(t)
        runs.append((s.engine.half_list(), s.engine.work_counts(code, 4), s.positions))
    for lists, work, x in runs[1:]:
        for a, b in zip(lists, runs[0][0]):
            assert np.array_equal(a, b)
        assert np.array_equal(work, runs[0][1])
        assert np.array_equal(x, runs[0][2])


@pytest.mark.parametrize("method", ["full-list", "hybrid", "multicolour", "private"])
def test_lock_free_methods_reproducible_at_fixed_threads(method):
    """The lock-free methods give the same bits on a rerun at a fixed thread count."""
    out = []
    for _ in range(2):
        s = dempar.random_dense(400, seed=12, skin=0.1)
        s.step(200, method, 3)
        out.append(s.positions)
    assert np.array_equal(out[0], out[1])


def test_methods_agree_over_a_run():
    """All methods follow the same trajectory to round-off over a short run."""
    base = dempar.settle(10, 6)
    base.step(300, "full-list", 1)
    ref = None
    for m in dempar.METHODS:
        s = base.copy()
        s.step(200, m, 2)
        if ref is None:
            ref = s.positions
        assert np.abs(s.positions - ref).max() < 1e-9


def test_frictionless_system_allocates_no_rotation_state():
    """A frictionless system stores no angular velocities or torques; a frictional one
    stores both, (N, 3) each."""
    s = dempar.settle(5, 2)
    assert s.rotation_state_bytes == 0
    assert s.angular_velocities is None and s.torques is None
    f = dempar.settle(5, 2, friction=True)
    assert f.rotation_state_bytes == 2 * 3 * 8 * f.n
    assert f.angular_velocities.shape == (f.n, 3)


def test_threads_used_is_reported():
    """threads_used is the team size of the last evaluation."""
    s = dempar.settle(6, 3)
    s.compute_forces("private", 2)
    assert s.threads_used == 2
    s.compute_forces("private", 1)
    assert s.threads_used == 1


@pytest.mark.parametrize("method", dempar.METHODS)
@pytest.mark.parametrize("threads", [1, 3])
def test_thread_timings_cover_every_thread_within_the_phase(method, threads):
    """Every thread's busy time is clocked, and none exceeds the phase it is part of."""
    s = dempar.settle(8, 4)
    s.step(200, method, threads)
    s.reset_timings()
    assert all((v == 0).all() for v in s.thread_timings.values())
    s.step(100, method, threads)
    busy, phase = s.thread_timings, s.timings
    for key in ("force", "integrate"):
        assert busy[key].shape == (s.threads_used,)
        assert (busy[key] > 0).all(), (key, busy[key])
        assert busy[key].max() <= 1.05 * phase[key] + 1e-4, (key, busy[key], phase[key])


def test_neighbour_list_is_reused_and_rebuilt():
    """Over 1,000 steps of a settling bed the neighbour list is rebuilt at least once and
    not every step."""
    s = dempar.settle(8, 4)
    b0 = s.neighbour_builds
    s.step(1000)
    builds = s.neighbour_builds - b0
    assert 1 <= builds < 1000


def test_user_order_is_kept_through_reordering():
    """Arrays come back in the user's order however the kernels reorder spheres internally."""
    s = dempar.settle(6, 3)
    r = np.linspace(0.45, 0.5, s.n)
    x = s.positions
    t = dempar.ParticleSystem(x, r, np.ones(s.n), box=s.box, contact=s.contact,
                              gravity=(0, 0, -1), dt=0.001)
    t.step(50)
    assert np.array_equal(t.radii, r)
    # the particle with the smallest radius stays where it started, within the motion bound
    assert np.abs(t.positions - x).max() < 0.2


def test_method_aliases():
    """Methods are named by the study's numbers 1-5 as ints or strings; METHODS lists the
    seven in order."""
    assert dempar.method_name(5) == "multicolour"
    assert dempar.method_name("3") == "critical-boundary"
    assert dempar.METHODS == ("critical", "full-list", "critical-boundary", "hybrid",
                              "multicolour", "atomic", "private")


@pytest.mark.parametrize("friction", [False, True])
def test_state_round_trip_continues_bitwise(friction):
    """A system rebuilt from get_state() continues bit for bit, also on another thread
    count (multicolour), with and without friction."""
    a = dempar.settle(8, 4, friction=friction)
    a.step(700, "multicolour", 2)
    b = dempar.ParticleSystem.from_state(a.get_state())
    a.step(700, "multicolour", 2)
    b.step(700, "multicolour", 1)
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.velocities, b.velocities)
    assert a.steps_done == b.steps_done == 1400


def test_unknown_attribute_is_refused_not_stored():
    """Setting an attribute a system does not have is an AttributeError that points to
    step()'s arguments; read-only ones have no setter."""
    # `s.threads = 4` or a misspelt `s.dT = ...` would otherwise be stored and ignored
    s = dempar.settle(5, 4)
    before = s.positions
    for name in ("threads", "method", "dT"):
        with pytest.raises(AttributeError, match=rf"no attribute '{name}'.*arguments of step\(\)"):
            setattr(s, name, 1)
        assert not hasattr(s, name)
    with pytest.raises(AttributeError, match="'n'.*no setter"):
        s.n = 5
    with pytest.raises(AttributeError, match="'box'.*no setter"):
        s.box = dempar.Box()
    np.testing.assert_array_equal(s.positions, before)
    s.velocities = s.velocities  # the state setters still work
    import weakref
    assert weakref.ref(s)() is s

    class Tagged(dempar.ParticleSystem):
        pass

    t = Tagged.from_state(s.get_state())
    t.label = "a subclass may add its own attributes"
    assert t.step(2).label.startswith("a subclass")


def test_copy_deepcopy_and_pickle_continue_bitwise():
    """copy.deepcopy and pickle raised TypeError (the system's lock), so a system could
    not go to another process; each now gives a whole system that runs on bit for bit."""
    import copy
    import pickle
    a = dempar.settle(6, 4, friction=True)
    a.step(300, "private", 2)
    others = [copy.copy(a), copy.deepcopy(a), pickle.loads(pickle.dumps(a))]
    a.step(300, "private", 2)
    for b in others:
        assert b is not a and b.engine is not a.engine
        b.step(300, "private", 2)
        assert np.array_equal(a.positions, b.positions)
        assert np.array_equal(a.angular_velocities, b.angular_velocities)
        assert b.steps_done == a.steps_done


def test_one_radius_or_mass_for_every_sphere():
    """A scalar radius or mass applies to every sphere."""
    x = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]]
    c = dempar.ContactModel(2000.0, 50.0)
    a = dempar.ParticleSystem(x, 0.5, 2.0, contact=c, dt=1e-3)
    b = dempar.ParticleSystem(x, [0.5] * 3, [2.0] * 3, contact=c, dt=1e-3)
    assert np.array_equal(a.radii, b.radii) and np.array_equal(a.masses, b.masses)
    with pytest.raises(ValueError, match="radii.*> 0"):
        dempar.ParticleSystem(x, -0.5, 1.0, contact=c, dt=1e-3)
    # a state is never filled out from one number
    st = a.get_state()
    st["radius"] = 0.5
    with pytest.raises(ValueError, match="radius"):
        dempar.ParticleSystem.from_state(st)


def test_submodules_come_with_the_package():
    """api.md presents dempar.schedule, dempar.lammps, ... as parts of the package; they
    needed an import of their own."""
    import subprocess
    import sys
    code = ("import dempar; print(dempar.schedule.speedup_bound.__name__, "
            "dempar.scenefile.load_scene.__name__, dempar.output.read_vtp.__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.stdout.split() == ["speedup_bound", "load_scene", "read_vtp"], out.stderr
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        dempar.nothing


def _bouncing_box(dt):
    """36 polydisperse spheres thrown about in a closed-bottom walled box under gravity,
    no damping: kinetic + potential energy is conserved up to velocity Verlet's error."""
    rng = np.random.default_rng(1)
    g = np.stack(np.meshgrid(np.arange(3), np.arange(3), np.arange(4), indexing="ij"),
                 -1).reshape(-1, 3) * 1.3 + 0.8
    g = g + rng.uniform(-0.1, 0.1, g.shape)
    box = dempar.Box(x=dempar.Walls(0.0, 4.2), y=dempar.Walls(0.0, 4.2), z=dempar.Walls(lo=0.0))
    return dempar.ParticleSystem(g, rng.uniform(0.4, 0.5, len(g)), density=1.9,
                                 velocities=rng.normal(0.0, 1.0, g.shape), box=box,
                                 contact=dempar.ContactModel(2000.0, 0.0), gravity=(0, 0, -1),
                                 dt=dt)


def test_energy_is_conserved_without_damping_to_second_order():
    """Without the springs' energy the total drifts by ~5% at every contact; with it the
    drift is velocity Verlet's and shrinks as dt^2 (by 21x from dt = 2e-3 to 5e-4)."""
    worst = {}
    for dt in (2e-3, 5e-4):
        s = _bouncing_box(dt)
        e0 = s.kinetic_energy() + s.potential_energy()
        drift = []
        for _ in range(20):
            s.step(round(0.2 / dt), "private", 2)
            drift.append(abs(s.kinetic_energy() + s.potential_energy() - e0) / e0)
            assert s.contacts() + s.wall_contacts() <= 36 * 6
        worst[dt] = max(drift)
    assert worst[2e-3] < 2e-3
    assert worst[5e-4] < worst[2e-3] / 6


def test_elastic_energy_of_two_overlapping_spheres_and_a_wall():
    """elastic_energy is the springs' energy of pair and wall overlaps; potential_energy
    adds gravity's."""
    c = dempar.ContactModel(2000.0, 50.0)
    s = dempar.ParticleSystem([[0.0, 0.0, 0.45], [0.95, 0.0, 0.45]], 0.5, 1.0,
                              box=dempar.Box(z=dempar.Walls(lo=0.0)), contact=c,
                              gravity=(0.0, 0.0, -2.0), dt=1e-4)
    spring = 0.5 * 2000.0 * 3 * 0.05**2                  # the pair, and each on the floor
    assert s.elastic_energy() == pytest.approx(spring, rel=1e-12)
    assert s.potential_energy() == pytest.approx(spring + 2.0 * (0.45 + 0.45), rel=1e-12)
    periodic = dempar.settle(4, 2)
    periodic.potential_energy()                           # gravity along z, a wall axis
    tilted = dempar.ParticleSystem.from_state({**periodic.get_state(),
                                               "gravity": np.array([0.1, 0.0, -1.0])})
    with pytest.raises(ValueError, match="periodic x axis"):
        tilted.potential_energy()
    assert math.isnan(tilted.observables()["potential_energy"])


@pytest.mark.parametrize("friction", [0.0, 0.5])
def test_observables_are_each_method_s_value_in_one_call(friction):
    """observables() feeds series.csv: each entry is exactly what its own method says,
    and the energies are those of the state (checked against numpy sums)."""
    s = dempar.random_dense(300, seed=4, friction=friction, periodic=(True, True, False))
    s.gravity = (0.0, 0.0, -1.0)
    s.step(200, "private", 1)
    obs = s.observables()
    from dempar.output import SERIES_COLUMNS
    assert tuple(obs) == SERIES_COLUMNS
    assert obs["step"] == 200 and obs["time"] == s.time
    for key in SERIES_COLUMNS[2:]:
        assert obs[key] == getattr(s, key)(), key
    m, v, x = s.masses, s.velocities, s.positions
    assert obs["kinetic_energy"] == pytest.approx(0.5 * np.sum(m * (v**2).sum(1)), rel=1e-12)
    w = s.angular_velocities
    rot = 0.0 if w is None else 0.2 * np.sum(m * s.radii**2 * (w**2).sum(1))
    assert obs["rotational_energy"] == pytest.approx(rot, rel=1e-12, abs=0.0)
    assert (obs["rotational_energy"] > 0) == (friction > 0)
    assert obs["potential_energy"] == pytest.approx(obs["elastic_energy"] + np.sum(m * x[:, 2]),
                                                    rel=1e-12)


def test_gravity_contact_and_dt_can_change_between_steps(tmp_path):
    """gravity, contact and dt set between steps act from the next step on: the first
    half kick uses forces of the new model, and time goes on from where it was."""
    C = dempar.ContactModel(2000.0, 50.0)
    s = dempar.ParticleSystem([[0, 0, 10.0]], 0.5, 1.0, contact=C, gravity=(0, 0, -1), dt=1e-3)
    s.step(10)
    s.gravity = (0, 0, -2.0)
    v0 = s.velocities[0, 2]
    s.step(1)
    assert s.velocities[0, 2] - v0 == pytest.approx(-2e-3, rel=1e-12)
    assert np.array_equal(s.gravity, [0, 0, -2.0])
    # time goes on from where it was, and a copy and a checkpoint state keep it
    s.dt = 5e-4
    t0 = s.time
    s.step(1000)
    assert s.time == pytest.approx(t0 + 0.5, rel=1e-12) and s.steps_done == 1011
    c = s.copy()
    assert c.time == s.time and c.dt == 5e-4
    from dempar.output import load_checkpoint, save_checkpoint
    k = load_checkpoint(save_checkpoint(tmp_path / "c.npz", s)).system()
    for x in (s, c, k):
        x.step(7)
    assert c.time == s.time == k.time and np.array_equal(c.positions, s.positions)
    assert np.array_equal(k.positions, s.positions)
    # a stiffer contact acts at once on a resting sphere: the same as a system built so
    rest = dict(positions=[[0, 0, 0.49]], radii=0.5, masses=1.0,
                box=dempar.Box(z=dempar.Walls(0.0, None)), gravity=(0, 0, -1), dt=1e-3)
    a = dempar.ParticleSystem(contact=C, **rest)
    a.contact = dempar.ContactModel(4000.0, 50.0)
    b = dempar.ParticleSystem(contact=dempar.ContactModel(4000.0, 50.0), **rest)
    a.step(5)
    b.step(5)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.velocities, b.velocities)
    assert a.contact == dempar.ContactModel(4000.0, 50.0)


@pytest.mark.parametrize("name, value, words", [
    ("dt", 0.1, "stable limit"),
    ("dt", -1.0, "dt"),
    ("gravity", (0, 0), "3 components"),
    ("gravity", [[0, 0, -1]], "3 components"),
    ("gravity", (0, 0, np.nan), "gravity[2]"),
    ("contact", (2000.0, 50.0), "ContactModel"),
    ("contact", dempar.ContactModel(2000.0, 50.0, 0.5), "friction 0 -> 0.5"),
    ("contact", dempar.ContactModel(2e6, 50.0), "stable limit"),
])
def test_refused_model_changes_change_nothing(name, value, words):
    """A refused gravity, contact or dt leaves the whole state as it was."""
    s = dempar.settle(4, 2)
    s.step(3)
    before = s.get_state()
    with pytest.raises(ValueError, match=re.escape(words)):
        setattr(s, name, value)
    after = s.get_state()
    for k in before:
        np.testing.assert_equal(after[k], before[k])


@pytest.mark.parametrize("friction", [0.0, 0.5])
def test_the_contact_list_forces_add_up_to_compute_forces(friction):
    """contact_list gives each contact's whole force (spring and dashpots, as force
    networks want it): the pairs', the walls' and gravity make up compute_forces()."""
    s = dempar.random_dense(400, seed=7, periodic=(True, False, False), friction=friction)
    s.step(300, threads=1)
    cl = s.contact_list()
    total = s.compute_forces("full-list", 1)
    f = s.masses[:, None] * s.gravity[None, :]
    np.add.at(f, cl["pairs"][:, 0], cl["force"])
    np.add.at(f, cl["pairs"][:, 1], -cl["force"])
    np.add.at(f, cl["wall_particles"], cl["wall_force"])
    assert max_rel_err(f, total) < 1e-12
    assert len(cl["wall_particles"]) > 10 and len(cl["pairs"]) > 100
    # the normal part: the spring and a dashpot of the pair's approach speed
    v = s.velocities
    vn = np.einsum("ij,ij->i", v[cl["pairs"][:, 1]] - v[cl["pairs"][:, 0]], cl["normal"])
    m = s.masses[cl["pairs"]]
    meff = m[:, 0] * m[:, 1] / m.sum(axis=1)
    np.testing.assert_allclose(cl["normal_force"], cl["spring_force"] - s.contact.gamma_n * meff * vn,
                               rtol=1e-9, atol=1e-9)
    ft = cl["tangential_force"]
    assert np.allclose(np.einsum("ij,ij->i", ft, cl["normal"]), 0.0, atol=1e-9)
    if friction:
        assert np.abs(ft).max() > 0
        assert (np.linalg.norm(ft, axis=1) <= friction * np.abs(cl["normal_force"]) * (1 + 1e-12)).all()
    else:
        assert not ft.any()


def test_the_contact_list_is_every_touching_pair_and_wall():
    """contact_list holds every touching pair and wall contact, as an all-pairs search
    finds them, and as many as contacts() counts."""
    s = dempar.random_dense(400, seed=7, periodic=(True, True, False))
    s.step(200, threads=1)
    cl = s.contact_list()
    x, r, n = s.positions, s.radii, s.n
    L = np.array([s.box.x.hi - s.box.x.lo, s.box.y.hi - s.box.y.lo, np.inf])
    d = x[None, :, :] - x[:, None, :]                    # d[i, j] = x_j - x_i
    d[..., :2] -= L[:2] * np.round(d[..., :2] / L[:2])
    dist = np.linalg.norm(d, axis=-1)
    i, j = np.nonzero(np.triu(dist < r[:, None] + r[None, :], k=1))
    assert np.array_equal(cl["pairs"], np.column_stack([i, j]))    # sorted, lower id first
    assert len(cl["pairs"]) == s.contacts() > 100
    np.testing.assert_allclose(cl["normal"], d[i, j] / dist[i, j][:, None], rtol=0, atol=1e-12)
    np.testing.assert_allclose(cl["overlap"], r[i] + r[j] - dist[i, j], rtol=0, atol=1e-12)
    assert np.array_equal(cl["spring_force"], s.contact.kn * cl["overlap"])
    assert ((d[i, j][:, :2] != (x[j] - x[i])[:, :2]).any(axis=1)).any()   # some across the box
    # walls: the floor and the top, sphere by sphere
    z = x[:, 2]
    lo, hi = s.box.z.lo, s.box.z.hi
    near = np.minimum(z - lo, hi - z)
    k = np.flatnonzero(near <= r)
    assert np.array_equal(cl["wall_particles"], k) and (cl["wall_axes"] == 2).all()
    assert len(k) == s.wall_contacts()
    springs = 0.5 * s.contact.kn * (np.sum(cl["overlap"] ** 2) + np.sum(cl["wall_overlap"] ** 2))
    assert springs == pytest.approx(s.elastic_energy(), rel=1e-12)
    # a sphere in a corner touches two walls and is listed twice
    c = dempar.ParticleSystem([[0.45, 0.45, 3.0]], 0.5, 1.0,
                              box=dempar.Box(dempar.Walls(0.0, None), dempar.Walls(0.0, None)),
                              contact=dempar.ContactModel(2000.0, 50.0), dt=1e-3)
    cc = c.contact_list()
    assert cc["wall_particles"].tolist() == [0, 0] and cc["wall_axes"].tolist() == [0, 1]
    assert cc["pairs"].shape == (0, 2) and cc["normal"].shape == (0, 3)


# ---------------------------------------------------------------- unwrapped positions

def _lanes(n_per_level=6, levels=4, L=12.0, speed=7.0, seed=5):
    """Free spheres in a fully periodic box that never touch: each z level moves along
    x or y (alternately) in lanes 2 apart, at speeds of either sign, so every sphere
    crosses the box several times and rows are reordered at many builds."""
    rng = np.random.default_rng(seed)
    x, v = [], []
    for lev in range(levels):
        for k in range(n_per_level):
            along = lev % 2          # 0: moves in x, lane in y; 1: the other way
            p = [rng.uniform(0, L), rng.uniform(0, L), 1.0 + 3.0 * lev]
            p[1 - along] = 1.0 + 2.0 * k
            u = [0.0, 0.0, 0.0]
            u[along] = rng.uniform(0.3, 1.0) * speed * rng.choice([-1.0, 1.0])
            x.append(p)
            v.append(u)
    box = dempar.Box(*(dempar.Periodic(0.0, L) for _ in range(3)))
    return dempar.ParticleSystem(np.array(x), 0.5, 1.0, velocities=np.array(v), box=box,
                                 contact=dempar.ContactModel(kn=1e4, gamma_n=10.0), dt=1e-3)


@pytest.mark.parametrize("method", dempar.METHODS)
def test_unwrapped_positions_follow_free_spheres_round_a_periodic_box(method):
    """Free spheres crossing a periodic box many times: unwrapped positions are x0 + v t,
    and positions plus images times L."""
    s = _lanes()
    x0, v = s.positions, s.velocities
    L = 12.0
    for _ in range(6):
        s.step(1000, method=method, threads=1)
        u, img = s.unwrapped_positions, s.images
        # the drift adds v dt each step: the same to rounding of a few box lengths
        assert np.allclose(u, x0 + v * s.time, rtol=0, atol=1e-9)
        assert np.allclose(s.positions + img * L, u, rtol=0, atol=1e-9)
        assert ((s.positions >= 0) & (s.positions < L)).all()
    assert s.contacts() == 0 and s.engine.counters()[0] > 50
    # every sphere went round at least once, in both directions among them
    along = np.abs(v).argmax(axis=1)
    crossings = img[np.arange(s.n), along]
    assert (np.abs(crossings) >= 1).all() and crossings.min() < 0 < crossings.max()
    assert (img[np.arange(s.n), 2] == 0).all()


def test_unwrapped_positions_are_continuous_in_a_colliding_gas():
    """In a colliding gas the unwrapped positions move continuously: no wrap is counted
    wrongly."""
    s = dempar.random_dense(300, seed=4)
    s.velocities = np.random.default_rng(1).normal(0.0, 2.0, (s.n, 3))
    assert all(isinstance(a, dempar.Periodic) for a in s.box.axes)
    prev, moved = s.unwrapped_positions, np.zeros(s.n)
    for _ in range(300):
        s.step(5, method="private", threads=1)
        u = s.unwrapped_positions
        step = np.linalg.norm(u - prev, axis=1)
        # 5 steps move a sphere far less than a box length: a wrap counted wrongly, or
        # a count left on the row a sphere had before a reorder, would jump by one
        assert step.max() < 0.5 * s.radii.min(), step.max()
        moved += step
        prev = u
    assert s.images.any() and s.contacts() > 0
    net = np.linalg.norm(s.unwrapped_positions - s.positions, axis=1)
    assert (net[np.abs(s.images).sum(axis=1) > 0] > 0).all()


def test_images_do_not_depend_on_method_or_threads():
    """Image counts and unwrapped positions are the same for every method and thread count."""
    ref = None
    for method in ("multicolour", "private", "hybrid"):
        for threads in (1, 2):
            s = dempar.random_dense(300, seed=4)
            s.velocities = np.random.default_rng(1).normal(0.0, 2.0, (s.n, 3))
            s.step(600, method=method, threads=threads)
            got = (s.images, s.unwrapped_positions)
            if ref is None:
                ref = got
                assert np.abs(ref[0]).max() >= 1
            assert np.array_equal(got[0], ref[0])
            assert np.allclose(got[1], ref[1], rtol=0, atol=1e-9)


def test_positions_setter_sets_the_unwrapped_positions():
    """Positions set outside a periodic box are the unwrapped positions, with image counts
    to match."""
    s = _lanes()
    s.step(500, threads=1)
    x = s.positions
    x[0, 0] = 2.5 * 12.0        # two and a half boxes out on x
    x[1, 1] -= 12.0             # one box out below on y (its lane, 3.0)
    s.positions = x
    assert np.allclose(s.unwrapped_positions, x, rtol=0, atol=1e-12)
    img = s.images
    assert img[0].tolist() == [2, 0, 0] and img[1].tolist() == [0, -1, 0]
    assert (img[2:] == 0).all()
    assert 0 <= s.positions[0, 0] < 12.0


def test_images_survive_copy_state_and_checkpoint(tmp_path):
    """Image counts come back through copy, get_state / from_state and checkpoints."""
    from dempar.output import load_checkpoint, save_checkpoint

    s = _lanes()
    s.step(2500, threads=1)
    assert np.abs(s.images).max() >= 1
    state = s.get_state()
    assert state["image"].shape == (s.n, 3)
    restored = [s.copy(), dempar.ParticleSystem.from_state(state),
                load_checkpoint(save_checkpoint(tmp_path / "c.npz", s)).system()]
    s.step(1500, threads=1)
    for r in restored:
        r.step(1500, threads=1)
        assert np.array_equal(r.images, s.images)
        assert np.array_equal(r.unwrapped_positions, s.unwrapped_positions)
    # a state written before images were kept reads as no crossings yet
    old = {k: v for k, v in state.items() if k != "image"}
    assert not dempar.ParticleSystem.from_state(old).images.any()


def test_walled_box_has_no_images():
    """A walled axis has no images: unwrapped positions are the positions."""
    s = dempar.settle(4, 3)
    s.step(300, threads=1)
    assert not s.images.any()
    assert np.array_equal(s.unwrapped_positions[:, 2], s.positions[:, 2])


def test_bad_images_refused():
    """Positions more than 2**30 box lengths out, and bad image arrays in a state, are
    refused, naming the entry."""
    s = _lanes()
    x = s.positions
    x[3, 1] = 13.0 * 12.0 * 2.0**30
    with pytest.raises(ValueError, match=r"positions\[3, 1\] = .* more than 2\*\*30 box lengths"):
        s.positions = x
    with pytest.raises(ValueError, match=r"positions\[3, 1\]"):
        dempar.ParticleSystem(x, 0.5, 1.0, box=s.box, contact=s.contact, dt=1e-3)
    state = s.get_state()
    for bad, match in ((state["image"][:4], r"state image: expected \(24, 3\)"),
                       (state["image"] * 1.0, "integers"),
                       (np.full((24, 3), 2**30 + 1), r"beyond \+-2\*\*30")):
        with pytest.raises(ValueError, match=match):
            dempar.ParticleSystem.from_state({**state, "image": bad})


def test_the_pressure_tensor_of_a_squeezed_pair_and_a_gas():
    """pressure_tensor is the virial of the contacts (force times distance over the volume)
    plus the kinetic part of a gas."""
    box = dempar.Box(*(dempar.Periodic(0.0, 6.0) for _ in range(3)))
    law = dempar.ContactModel(kn=2000.0, gamma_n=0.0)
    pair = dempar.ParticleSystem([[1.0, 3.0, 3.0], [1.9, 3.0, 3.0]], 0.5, 1.0, box=box,
                                 contact=law, dt=1e-4)
    p = pair.pressure_tensor()
    # one contact along x: the spring's force times the centres' distance, over 6^3
    expect = np.zeros((3, 3))
    expect[0, 0] = 2000.0 * 0.1 * 0.9 / 216.0
    np.testing.assert_allclose(p["contact"], expect, rtol=1e-12, atol=1e-15)
    assert p["pressure"] == pytest.approx(expect[0, 0] / 3, rel=1e-12)
    assert not p["kinetic"].any() and p["volume"] == 216.0
    # across the periodic face: the same
    across = dempar.ParticleSystem([[0.2, 3.0, 3.0], [5.3, 3.0, 3.0]], 0.5, 1.0, box=box,
                                   contact=law, dt=1e-4)
    np.testing.assert_allclose(across.pressure_tensor()["contact"], expect, rtol=1e-12, atol=1e-15)
    # a dense gas: the contact part's trace is the virial sum of d . f
    gas = dempar.random_dense(300, seed=2, friction=0.5)
    gas.gravity = (0.0, 0.0, 0.0)
    gas.step(200, threads=1)
    p, cl = gas.pressure_tensor(), gas.contact_list()
    x = gas.positions
    L = np.array([a.hi - a.lo for a in gas.box.axes])
    d = x[cl["pairs"][:, 0]] - x[cl["pairs"][:, 1]]
    d -= L * np.round(d / L)
    assert np.trace(p["contact"]) * p["volume"] == pytest.approx(
        np.einsum("ij,ij->i", d, cl["force"]).sum(), rel=1e-12)
    assert np.trace(p["kinetic"]) * p["volume"] == pytest.approx(2 * gas.kinetic_energy(), rel=1e-12)
    assert p["pressure"] > 0
    with pytest.raises(ValueError, match="the z axis is not closed"):
        dempar.settle(4, 2).pressure_tensor()
    assert dempar.settle(4, 2).pressure_tensor(volume=100.0)["volume"] == 100.0


# ---------------------------------------------------------------- fixed spheres

def _on_a_base(friction=0.0, seed=4):
    """72 spheres of mixed masses and radii thrown onto a jittered base of 36 heavier
    fixed spheres (periodic x, y, a floor), with a tilted gravity."""
    rng = np.random.default_rng(seed)
    g = np.arange(6) + 0.5
    bx, by = np.meshgrid(g, g)
    base = np.column_stack([bx.ravel(), by.ravel(), 0.5 + 0.1 * rng.random(36)])
    tx, ty, tz = np.meshgrid(g, g, [1.5, 2.2])
    top = np.column_stack([tx.ravel(), ty.ravel(), tz.ravel()]) + 0.1 * rng.random((72, 3))
    x = np.vstack([base, top])
    held = np.arange(len(x)) < 36
    r = np.where(held, 0.5, 0.3 + 0.03 * rng.random(len(x)))
    m = np.where(held, 3.0, 1.0 + 0.5 * rng.random(len(x)))
    v = np.where(held[:, None], 0.0, [0.0, 0.0, -1.0])
    box = dempar.Box(dempar.Periodic(0, 6), dempar.Periodic(0, 6), dempar.Walls(0.0, None))
    law = dempar.ContactModel(kn=2e4, gamma_n=300.0, friction=friction)
    return dempar.ParticleSystem(x, r, m, v, box=box, contact=law, gravity=(0.2, 0, -1),
                                 dt=5e-4, fixed=held)


@pytest.mark.parametrize("method", dempar.METHODS)
@pytest.mark.parametrize("friction", [0.0, 0.5])
def test_fixed_spheres_stay_put_and_carry_the_bed(method, friction):
    """Bitwise in place at rest whatever lands on them; their forces are those of the
    reference law (contacts, walls, gravity), as the moving spheres' are."""
    from dempar import reference

    s = _on_a_base(friction)
    x0 = s.positions
    s.step(3000, method=method, threads=2)
    held = s.fixed
    assert held.sum() == 36 and s.contacts() > 30
    assert np.array_equal(s.positions[held], x0[held])
    assert not s.velocities[held].any()
    if friction:
        assert not s.angular_velocities[held].any()
        assert np.abs(s.angular_velocities[~held]).max() > 0
    f, tq = reference.forces(s)
    got = s.compute_forces(method, threads=2)
    np.testing.assert_allclose(got, f, rtol=1e-9, atol=1e-9 * np.abs(f).max())
    if friction:
        np.testing.assert_allclose(s.torques, tq, rtol=1e-9, atol=1e-9 * np.abs(tq).max())
    # contact_list's forces use the same m_eff
    cl = s.contact_list()
    total = s.masses[:, None] * s.gravity
    np.add.at(total, cl["pairs"][:, 0], cl["force"])
    np.add.at(total, cl["pairs"][:, 1], -cl["force"])
    np.add.at(total, cl["wall_particles"], cl["wall_force"])
    np.testing.assert_allclose(total, got, rtol=1e-9, atol=1e-9 * np.abs(f).max())


def test_a_fixed_sphere_is_a_body_of_infinite_mass():
    """Head on, without gravity: the rebound is the restitution of m_eff = m (a wall's),
    not of m / 2 as against a free sphere of the same mass."""
    law = dempar.ContactModel(kn=2000.0, gamma_n=20.0)
    box = dempar.Box(dempar.Periodic(0, 8), dempar.Periodic(0, 8), dempar.Periodic(0, 8))
    for held, m_eff in (([True, False], 1.0), (None, 0.5)):
        s = dempar.ParticleSystem([[2.0, 4, 4], [3.2, 4, 4]], 0.5, 1.0,
                                  velocities=[[0, 0, 0], [-1.0, 0, 0]], box=box, contact=law,
                                  dt=1e-5, fixed=None if held is None else np.array(held))
        s.step(30000, threads=1)
        v = s.velocities[:, 0]
        if held is None:
            # momentum shared: the relative velocity rebounds
            assert v[1] - v[0] == pytest.approx(law.restitution(m_eff), rel=1e-3)
        else:
            assert v[0] == 0.0 and v[1] == pytest.approx(law.restitution(m_eff), rel=1e-3)
            assert law.restitution(1.0) != pytest.approx(law.restitution(0.5), rel=0.05)


def test_fixed_spheres_survive_copies_setters_and_checkpoints(tmp_path):
    """Fixed spheres stay fixed through copies, pickles and checkpoints, and the runs
    continue alike."""
    from dempar.output import load_checkpoint, save_checkpoint

    s = _on_a_base(0.5)
    s.step(500, threads=1)
    a, b = s.copy(), pickle.loads(pickle.dumps(s))
    ck = load_checkpoint(save_checkpoint(tmp_path / "c.npz", s)).system()
    for t in (s, a, b, ck):
        t.step(700, threads=1)
    for t in (a, b, ck):
        assert np.array_equal(t.fixed, s.fixed)
        assert np.array_equal(t.positions, s.positions)
        assert np.array_equal(t.velocities, s.velocities)
    # new positions keep the mask (a fixed sphere may be moved so)
    x = s.positions
    x[0, 2] += 0.05
    s.positions = x
    assert s.fixed[:36].all() and not s.fixed[36:].any() and s.positions[0, 2] == x[0, 2]
    assert s.to_scene()["fixed"].sum() == 36
    from dempar.output import frame_arrays

    assert frame_arrays(s)[1]["fixed"].sum() == 36
    assert "fixed" not in frame_arrays(dempar.settle(4, 2))[1]
    assert not dempar.settle(4, 2).fixed.any()
    empty = dempar.ParticleSystem(np.zeros((0, 3)), [], [], fixed=[],
                                  contact=dempar.ContactModel(2000.0, 50.0), dt=1e-3)
    assert empty.fixed.shape == (0,) and empty.step(3).steps_done == 3


def test_fixed_spheres_refuse_to_move():
    """A fixed sphere refuses a velocity or angular velocity, with nothing changed."""
    s = _on_a_base(0.5)
    s.step(10, threads=1)
    before = s.get_state()
    v = s.velocities
    v[3] = [0.0, 1e-3, 0.0]
    with pytest.raises(ValueError, match=r"velocities: particle 3 is fixed"):
        s.velocities = v
    w = s.angular_velocities
    w[7] = [1.0, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"angular velocities: particle 7 is fixed"):
        s.angular_velocities = w
    after = s.get_state()
    assert all(np.array_equal(before[k], after[k]) for k in ("v", "omega", "x", "f"))
    # the engine refuses it too
    with pytest.raises(ValueError, match="particle 3 is fixed"):
        s.engine.set_velocities(v)
    # a state whose fixed sphere moves is corrupt
    st = s.get_state()
    k = int(np.flatnonzero(st["fixed"])[0])
    st["v"] = st["v"].copy()
    st["v"][k, 0] = 0.5
    with pytest.raises(ValueError, match=f"state v: row {k} is a fixed sphere's"):
        dempar.ParticleSystem.from_state(st)
    st = s.get_state()
    st["fixed"] = st["fixed"].astype(int)
    with pytest.raises(ValueError, match="fixed: expected a boolean mask"):
        dempar.ParticleSystem.from_state(st)


def test_settle_then_hold_the_bottom_layer():
    """The usual way to make a rough base: settle a bed, stop its lowest spheres and
    hold them; then the rest flows over them and they stay.  Letting them go again
    makes them fall with the rest."""
    bed = dempar.settle(6, 4)
    bed.step(3000, threads=1)
    low = bed.positions[:, 2] < 0.8
    assert 20 < low.sum() < 50
    moving = bed.velocities
    with pytest.raises(ValueError, match=r"^fixed: particle \d+ is moving \(velocities \[.*\]\); "
                                         "set its velocities to zero first"):
        bed.fixed = low
    assert not bed.fixed.any()
    moving[low] = 0.0
    bed.velocities = moving
    bed.fixed = low
    x = bed.positions
    bed.gravity = (0.3, 0.0, -1.0)
    bed.step(2000, threads=1)
    assert np.array_equal(bed.positions[low], x[low]) and not bed.velocities[low].any()
    assert np.array_equal(bed.copy().fixed, low)
    # a pair against a held sphere now takes the other's mass: the reference agrees
    from dempar import reference

    np.testing.assert_allclose(bed.compute_forces(threads=1), reference.forces(bed)[0],
                               rtol=1e-9, atol=1e-9)
    bed.fixed = np.zeros(bed.n, dtype=bool)
    assert not bed.fixed.any()
    bed.step(500, threads=1)
    assert not np.array_equal(bed.positions[low], x[low])
    with pytest.raises(ValueError, match=r"fixed: expected shape"):
        bed.fixed = np.ones(3, dtype=bool)


def test_releasing_a_light_sphere_is_refused_at_too_large_a_dt():
    """The dt limit follows the lightest moving sphere: releasing a light fixed sphere
    at a dt set for the heavy ones is refused (the run would be unstable)."""
    s = dempar.ParticleSystem([[0, 0, 0], [1.05, 0, 0]], 0.5, [0.01, 1.0],
                              fixed=np.array([True, False]), dt=4e-3,
                              contact=dempar.ContactModel(kn=2000.0, gamma_n=5.0))
    with pytest.raises(ValueError, match=r"^fixed: with these spheres released, dt = 0.004 "
                                         r"exceeds the stable limit .*use a smaller time step first"):
        s.fixed = np.zeros(2, dtype=bool)
    assert s.fixed.tolist() == [True, False]
    s.dt = 4e-4
    s.fixed = np.zeros(2, dtype=bool)
    assert not s.fixed.any() and s.copy().dt == 4e-4


def _forked_child_steps(_):
    import warnings as w
    with w.catch_warnings(record=True) as caught:
        w.simplefilter("always")
        s = dempar.settle(6, 3)
        s.step(40, "private", 2)
        engine_run = s.engine.run(10, method_code("hybrid"), 2)
    return (s.threads_used, engine_run, s.engine.threads_used,
            [str(c.message) for c in caught if issubclass(c.category, RuntimeWarning)])


@pytest.mark.skipif(not dempar.openmp_enabled(), reason="needs OpenMP")
def test_a_child_forked_after_threads_runs_on_one_instead_of_hanging():
    """libgomp's team does not survive fork(): a child forked after its parent stepped
    on 2 threads (a multiprocessing pool with fork, Linux's default before Python
    3.14) runs on one thread instead of hanging."""
    import multiprocessing
    parent = dempar.settle(6, 3)
    parent.step(20, "multicolour", 2)
    assert parent.threads_used == 2
    pool = multiprocessing.get_context("fork").Pool(1)
    try:
        used, done, engine_used, warned = pool.apply_async(_forked_child_steps, (0,)).get(60)
    finally:
        pool.terminate()
    assert (used, done, engine_used) == (1, 10, 1)
    assert len(warned) == 1 and "forked" in warned[0] and "spawn" in warned[0]
    # the parent's own team is untouched
    parent.step(20, "multicolour", 2)
    assert parent.threads_used == 2


def _same(a, b):
    return a is None and b is None or np.array_equal(a, b)


@pytest.mark.parametrize("friction", [False, True])
def test_remove_keeps_the_others_as_they_were(friction):
    """remove() takes spheres out and leaves the others' state as it was."""
    s = dempar.settle(6, 4, friction=friction)
    s.fixed = s.positions[:, 2] < 0.6
    s.step(300, "multicolour", 1)
    s.velocities = s.velocities + np.array([3.0, 0.0, 0.0]) * ~s.fixed[:, None]  # cross x
    s.step(400, "multicolour", 1)
    assert s.images[:, 0].any()
    before = {k: getattr(s, k) for k in ("positions", "velocities", "angular_velocities",
                                         "images", "radii", "masses", "fixed")}
    steps, t, builds = s.steps_done, s.time, s.neighbour_builds
    gone = np.zeros(s.n, dtype=bool)
    gone[[0, 7, 50, s.n - 1]] = True
    kept = s.remove(gone)
    assert kept.tolist() == np.flatnonzero(~gone).tolist() and s.n == kept.size
    for k, old in before.items():
        assert _same(getattr(s, k), None if old is None else old[kept]), k
    assert (s.steps_done, s.time, s.neighbour_builds) == (steps, t, builds)
    # the forces are those of the spheres left, and stepping goes on
    fresh = dempar.ParticleSystem(s.positions, s.radii, s.masses, s.velocities,
                                  s.angular_velocities, box=s.box, contact=s.contact,
                                  gravity=s.gravity, dt=s.dt, skin=s.skin, fixed=s.fixed)
    assert np.array_equal(s.compute_forces("private", 1), fresh.compute_forces("private", 1))
    s.step(50, "private", 1)
    fresh.step(50, "private", 1)
    assert np.array_equal(s.positions, fresh.positions)
    # (the fresh system counts its crossings from its own start)
    assert (s.images - fresh.images == before["images"][kept]).all()
    # all of them: an empty system
    s.remove(np.ones(s.n, dtype=bool))
    assert s.n == 0 and s.steps_done == steps + 50
    s.step(5)


def test_remove_takes_out_a_sphere_that_escaped_and_refuses_bad_masks():
    """remove() takes out a sphere that escaped through a wall, so the run can go on, and
    refuses masks of another shape or type."""
    s = dempar.ParticleSystem([[0.0, 0.0, 0.6], [3.0, 0.0, 0.6]], 0.5, 1.0,
                              velocities=[[0.0, 0.0, -2000.0], [0.0, 0.0, 0.0]],
                              box=dempar.Box(z=dempar.Walls(lo=0.0)),
                              contact=dempar.ContactModel(2000.0, 50.0), dt=1e-3)
    with pytest.raises(dempar.SimulationError) as e:
        s.step(10, threads=1)
    assert e.value.reason == "escaped"
    state = s._state()
    for bad, words in (([0], "expected a boolean mask of shape (2,)"),
                       (np.ones(3, bool), "expected shape (2,)"),
                       (np.zeros(2, bool), None)):
        if words is None:
            continue
        with pytest.raises(ValueError, match=re.escape(words)):
            s.remove(bad)
        assert all(np.array_equal(state[k], v, equal_nan=v.dtype.kind == "f")
                   for k, v in s._state().items())
    with pytest.raises(ValueError, match="the last step failed"):
        s.copy()
    assert s.remove(np.array([True, False])).tolist() == [1]
    s.step(10, threads=1)
    assert s.n == 1 and s.copy().n == 1


def test_wall_forces_balance_the_forces_on_the_spheres():
    """wall_forces() gives the load on each wall (a silo's base, a chute's basal
    friction), balancing the wall terms of the forces on the spheres."""
    s = dempar.random_dense(400, seed=2, friction=0.5, periodic=(False, True, False))
    s.step(100, "private", 1)
    w = s.wall_forces()
    assert w.shape == (3, 2, 3) and not w[1].any()            # y is periodic
    assert (w[0, 0, 0] <= 0 and w[0, 1, 0] >= 0) and w[2, 0, 2] < 0 and w[2, 1, 2] >= 0
    assert (w[[0, 2], :, 0] != 0).any() and (w[0, :, 1:] != 0).any()    # with friction
    total = s.compute_forces("private", 1).sum(axis=0)
    weight = s.masses.sum() * np.asarray(s.gravity)
    assert np.allclose(total, weight - w.sum(axis=(0, 1)), rtol=0, atol=1e-9 * np.abs(w).max())
    c = s.contact_list()
    assert np.allclose(w.sum(axis=(0, 1)), -c["wall_force"].sum(axis=0), rtol=1e-12)


def _energy_of_the_shared_system(_):
    try:
        return _SHARED[0].kinetic_energy()
    except RuntimeError as exc:
        return str(exc)


_SHARED: list = []


def test_a_child_forked_while_a_thread_is_in_a_call_says_so_instead_of_hanging():
    """The child inherited the system's lock held by a thread it does not have: any
    call on that system waited forever."""
    import multiprocessing
    import threading
    import time
    s = dempar.settle(8, 6)
    t0 = time.perf_counter()
    s.step(200, "private", 1)
    steps = 200 + int(3.0 / ((time.perf_counter() - t0) / 200))     # about 3 s in one call
    _SHARED[:] = [s]
    t = threading.Thread(target=lambda: s.step(steps - 200, "private", 1))
    t.start()
    time.sleep(0.3)
    assert t.is_alive()
    pool = multiprocessing.get_context("fork").Pool(1)
    try:
        answer = pool.apply_async(_energy_of_the_shared_system, (0,)).get(60)
    finally:
        pool.terminate()
        t.join()
        _SHARED.clear()
    assert "forked while another thread was in a call on this system" in answer
    assert s.steps_done == steps and s.kinetic_energy() >= 0.0     # the parent's is fine


def test_a_checkpoint_s_bookkeeping_is_its_state_s_while_a_thread_steps(tmp_path):
    """A checkpoint taken while another thread steps has the bookkeeping (n, steps,
    time) of the very state it holds: all are read under the system's lock."""
    import threading
    from dempar.output import load_checkpoint, save_checkpoint
    s = dempar.settle(5, 3)
    stop = []
    t = threading.Thread(target=lambda: [s.step(1, "private", 1) for _ in iter(lambda: stop, [1])])
    t.start()
    try:
        for k in range(60):
            ck = load_checkpoint(save_checkpoint(tmp_path / "ck.npz", s))
            assert ck.meta["steps"] == int(ck.state["steps"])
            assert ck.meta["time"] == float(ck.state["time"])
    finally:
        stop.append(1)
        t.join()


def test_remove_nothing_changes_nothing_and_names_the_sphere_beyond_a_wall():
    """remove() of no sphere leaves the run bit for bit; removing one beyond a wall names
    it."""
    s = dempar.settle(6, 4)
    s.step(300, "multicolour", 1)
    twin = s.copy()
    assert s.remove(np.zeros(s.n, dtype=bool)).tolist() == list(range(s.n))
    s.step(200, "multicolour", 1)
    twin.step(200, "multicolour", 1)
    assert np.array_equal(s.positions, twin.positions)         # it recomputed the forces
    three = dempar.ParticleSystem([[0.0, 0.0, 0.6], [1.5, 0.0, 0.6], [3.0, 0.0, 0.6]], 0.5,
                                  1.0, velocities=[[0, 0, 0], [0, 0, -650.0], [0, 0, 0]],
                                  box=dempar.Box(z=dempar.Walls(lo=0.0)),
                                  contact=dempar.ContactModel(2000.0, 50.0), dt=1e-3)
    with pytest.raises(dempar.SimulationError) as e:
        three.step(5, threads=1)
    assert e.value.particles == (1,)
    with pytest.raises(ValueError, match=r"positions\[1, 2\] = .* below the z wall"):
        three.remove(np.array([True, False, False]))           # said positions[0, 2]
    assert three.remove(np.array([False, True, False])).tolist() == [0, 2]


def test_to_scene_gives_a_model_contact_model_takes():
    """to_scene() gives a contact model ContactModel takes: no gamma_t without friction."""
    for s in (dempar.settle(4, 2), dempar.settle(4, 2, friction=True)):
        sc = s.to_scene()
        assert dempar.ContactModel(sc["kn"], sc["gamma_n"], sc["friction"], sc["gamma_t"]) \
            == dataclasses.replace(s.contact, gamma_t=sc["gamma_t"])


def _hertz_pair(v, dt, gamma_n=0.0, radius=0.5):
    law = dempar.ContactModel(1e5, gamma_n, law="hertz")
    return dempar.ParticleSystem([[0.0, 0.0, 0.0], [2 * radius + 1e-9, 0.0, 0.0]], radius, 1.0,
                                 velocities=[[v, 0.0, 0.0], [-v, 0.0, 0.0]], contact=law, dt=dt)


def test_hertz_contact_lasts_the_analytic_time_and_keeps_its_energy():
    """The Hertz law: an undamped head-on impact lasts 2.9432 (m^2 / (k^2 R v))^(1/5)
    with k = kn sqrt(R_eff), and kinetic + elastic energy stays constant through it."""
    law = dempar.ContactModel(1e5, 0.0, law="hertz")
    t_c = law.contact_time(0.5, speed=2.0, radius=0.25)
    dt = t_c / 2000
    s = _hertz_pair(1.0, dt)
    e0 = s.kinetic_energy()
    touching, worst = 0, 0.0
    for _ in range(2600):
        s.step(1, "multicolour", 1)
        touching += s.contacts()
        worst = max(worst, abs(s.kinetic_energy() + s.elastic_energy() - e0) / e0)
    assert touching * dt == pytest.approx(t_c, rel=2e-3)
    assert worst < 1e-5
    assert s.velocities[0, 0] == pytest.approx(-1.0, rel=1e-6)      # elastic rebound
    # a weak dashpot scaled as the spring (viscoelastic Hertz, Kuwabara-Kono): 1 - e
    # grows as speed^(1/5), by 10^(1/5) from 0.1 to 1
    loss = []
    for v in (0.1, 1.0):
        p = _hertz_pair(v, dt / 2, gamma_n=40.0)
        p.step(int(8 * t_c / dt), "multicolour", 1)
        loss.append(1.0 + p.velocities[0, 0] / v)
    assert 0 < loss[0] < loss[1] < 0.05
    assert loss[1] / loss[0] == pytest.approx(10 ** 0.2, rel=0.02)


def test_hertz_model_questions_and_states():
    """The Hertz model's contact time, restitution and stable dt ask for the speed and
    radius they depend on, and the law's name is checked."""
    law = dempar.ContactModel(8000.0, 50.0, law="hertz")
    for call, words in ((lambda: law.contact_time(0.5), "give speed= and radius="),
                        (lambda: law.restitution(0.5), "depends on the impact speed"),
                        (lambda: law.max_stable_dt(1.0), "give max_radius="),
                        (lambda: dempar.ContactModel(1.0, 1.0).contact_time(0.5, speed=1.0),
                         "for a Hertz model"),
                        (lambda: dempar.ContactModel(1.0, 1.0, law="Hertz"),
                         "law must be one of 'hooke', 'hertz'")):
        with pytest.raises(ValueError, match=re.escape(words)):
            call()
    # the stable limit: the linear law of the deepest accepted overlap, half a radius
    s = dempar.settle(4, 2)
    s.contact = law
    stiff = dempar.ContactModel(1.5 * 8000.0 * 0.5 / math.sqrt(2), 50.0 * 0.5 / math.sqrt(2))
    assert s.max_stable_dt() == stiff.max_stable_dt(1.0)
    with pytest.raises(ValueError, match="Hertz: at an overlap of half a radius"):
        s.dt = 1.01 * s.max_stable_dt()
    # copies, states and checkpoints keep the law; a state from before it is Hooke's
    s.step(50, "private", 1)
    assert s.copy().contact == law and pickle.loads(pickle.dumps(s)).contact.law == "hertz"
    twin = s.copy()
    s.step(100, "private", 1)
    twin.step(100, "private", 1)
    assert np.array_equal(s.positions, twin.positions)
    old = {**s.get_state(), "contact": s.get_state()["contact"][:4]}
    assert dempar.ParticleSystem.from_state(old).contact == dempar.ContactModel(8000.0, 50.0)


def test_hertz_spring_force_and_a_large_fixed_obstacle():
    """Under the Hertz law contact_list's spring_force is the Hertz spring (not
    kn * overlap), and a large fixed obstacle (r = 5) leaves the stable dt to the
    moving spheres' own bounds."""
    law = dempar.ContactModel(2000.0, 0.0, law="hertz")
    two = dempar.ParticleSystem([[0, 0, 0], [0.95, 0, 0]], 0.5, 1.0, contact=law, dt=1e-3)
    c = two.contact_list()
    assert c["spring_force"][0] == pytest.approx(2000.0 * math.sqrt(0.25 * 0.05) * 0.05)
    assert c["normal_force"][0] == pytest.approx(c["spring_force"][0], rel=1e-12)
    box = dempar.Box(z=dempar.Walls(lo=0.0))
    small = dempar.ParticleSystem([[0, 0, 0.6], [0.5, 0, 0.6]], 0.1, None, box=box,
                                  contact=law, dt=1e-5, density=1.0)
    with_big = dempar.ParticleSystem([[0, 0, 0.6], [0.5, 0, 0.6], [0, 0, 20.0]],
                                     [0.1, 0.1, 5.0], None, box=box, contact=law, dt=1e-5,
                                     density=1.0, fixed=[False, False, True])
    assert with_big.max_stable_dt() == small.max_stable_dt()
    m = small.masses[0]
    assert small.max_stable_dt() == law.max_stable_dt(m, 0.1)


@pytest.mark.parametrize("friction", [0.0, 0.5])
@pytest.mark.parametrize("side", ["lo", "hi"])
def test_a_sphere_exactly_touching_a_wall_feels_nothing_from_it(friction, side):
    """A wall contact begins at overlap > 0, as a pair's does: a sphere exactly touching
    a wall and moving into it gets no dashpot force, is no wall contact and has no
    elastic energy there, in the steps' force sweep, contact_list() and wall_forces()
    alike.  LAMMPS gives it no wall force either (tests/data/lammps/in.wall-touch and
    wall-touch.dump, the granular wall form)."""
    from tests.helpers import DATA
    dump = np.loadtxt(DATA / "lammps" / "wall-touch.dump", skiprows=9)
    assert dump[2:].tolist() == [0.0, 0.0, 0.0]         # LAMMPS: fx fy fz at z = r
    z, vz = (0.5, -0.5) if side == "lo" else (3.5, 0.5)
    s = dempar.ParticleSystem(
        positions=[[2.0, 2.0, z]], radii=[0.5], masses=[1.0], velocities=[[0.3, 0.0, vz]],
        angular_velocities=[[0.0, 1.0, 0.0]] if friction else None,
        box=dempar.Box(dempar.Periodic(0, 4), dempar.Periodic(0, 4), dempar.Walls(0.0, 4.0)),
        contact=dempar.ContactModel(2000.0, 50.0, friction), gravity=(0, 0, 0), dt=1e-4)
    f = s.compute_forces("critical", 1)
    assert f.tolist() == [[0.0, 0.0, 0.0]]
    assert s.wall_contacts() == 0 and s.elastic_energy() == 0.0
    assert s.contact_list()["wall_particles"].size == 0
    assert np.abs(s.wall_forces()).max() == 0.0
    # a hair inside, the dashpot acts
    s.positions = [[2.0, 2.0, z - 1e-9 if side == "lo" else z + 1e-9]]
    assert abs(s.compute_forces("critical", 1)[0, 2]) > 20.0 and s.wall_contacts() == 1


@pytest.mark.parametrize("e, t_c, m_eff", [(0.26, 0.054, 0.5), (0.9, 1e-3, 2.0), (1.0, 0.01, 0.5),
                                           (0.05, 0.2, 1e-6)])
def test_from_restitution_gives_the_asked_time_and_restitution(e, t_c, m_eff):
    """ContactModel.from_restitution(e, t_c, m_eff) is the Hooke model whose
    restitution() and contact_time() at that m_eff are e and t_c (to rounding)."""
    mu = 0.5 if e < 1 else 0.0      # undamped: gamma_t = gamma_n / 2 = 0 takes no friction
    c = dempar.ContactModel.from_restitution(e, t_c, m_eff, friction=mu)
    assert c.restitution(m_eff) == pytest.approx(e, rel=1e-12)
    assert c.contact_time(m_eff) == pytest.approx(t_c, rel=1e-12)
    assert c.friction == mu and c.gamma_t is None and c.law == "hooke"


def test_from_restitution_collision_rebounds_as_asked():
    """Two unit spheres (m_eff = 1/2) built from e = 0.6, t_c = 0.05 meet head on and
    part at 0.6 of their approach speed after a contact of 0.05 (dt = t_c / 500)."""
    c = dempar.ContactModel.from_restitution(0.6, 0.05, 0.5)
    s = dempar.ParticleSystem(positions=[[0.0, 0, 0], [1.001, 0, 0]], radii=[0.5, 0.5],
                              masses=[1.0, 1.0], velocities=[[0.5, 0, 0], [-0.5, 0, 0]],
                              box=dempar.Box(), contact=c, gravity=(0, 0, 0), dt=1e-4)
    steps = 0
    while s.contacts() == 0:
        s.step(1)
        steps += 1
    touching = 0
    while s.contacts() > 0:
        s.step(1)
        touching += 1
    v = s.velocities[:, 0]
    assert (v[1] - v[0]) / 1.0 == pytest.approx(0.6, rel=5e-3)
    assert touching * 1e-4 == pytest.approx(0.05, abs=2e-4)


@pytest.mark.parametrize("args, words", [
    ((0.0, 0.05, 0.5), "restitution must be in (0, 1], got 0.0 (0 is a contact damped past"),
    ((1.2, 0.05, 0.5), "restitution must be in (0, 1], got 1.2"),
    ((float("nan"), 0.05, 0.5), "restitution must be a finite number"),
    ((True, 0.05, 0.5), "restitution must be a number, got True"),
    ((0.5, 0.0, 0.5), "contact_time must be a finite number > 0, got 0.0"),
    ((0.5, 0.05, -1.0), "m_eff must be a finite number > 0, got -1.0"),
])
def test_from_restitution_refuses_what_has_no_model(args, words):
    """Each refusal names the argument and its value."""
    with pytest.raises(ValueError) as e:
        dempar.ContactModel.from_restitution(*args)
    assert words in str(e.value)
