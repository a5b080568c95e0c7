"""Bad input is refused with a message naming the field, before any state changes."""

import _thread
import re
import os
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest

import dempar
import dempar.reference
import dempar.schedule
from dempar import Box, ContactModel, ParticleSystem, Periodic, SimulationError, Walls

C = ContactModel(2000.0, 50.0)


def make(**kw):
    args = dict(positions=[[0.5, 0.5, 0.5], [1.6, 0.5, 0.5]], radii=[0.5, 0.5],
                masses=[1.0, 1.0], box=Box(z=Walls(lo=0.0)), contact=C, dt=0.001)
    args.update(kw)
    pos = args.pop("positions")
    rad = args.pop("radii")
    return ParticleSystem(pos, rad, **args)


@pytest.mark.parametrize("kw, words", [
    (dict(positions=[[np.nan, 0.5, 0.5], [1.6, 0.5, 0.5]]), ["positions[0, 0]", "nan"]),
    (dict(velocities=[[0, 0, np.inf], [0, 0, 0]]), ["velocities[0, 2]", "inf"]),
    (dict(radii=[0.5, -0.1]), ["radii[1]", "-0.1"]),
    (dict(radii=[0.5, 0.0]), ["radii[1]"]),
    (dict(masses=[1.0, 0.0]), ["masses[1]"]),
    (dict(masses=[1.0, 1.0, 1.0]), ["masses", "2 rows"]),
    (dict(positions=[[0.5, 0.5]]), ["positions", "shape"]),
    (dict(positions=[[0.5, 0.5, -0.2], [1.6, 0.5, 0.5]]), ["positions[0, 2]", "below", "wall"]),
    (dict(box=Box(z=Walls(0.0, 1.0)), positions=[[0.5, 0.5, 0.5], [1.6, 0.5, 1.4]]), ["positions[1, 2]", "above"]),
    (dict(dt=0.1), ["dt", "stable limit"]),
    (dict(dt=-1.0), ["dt"]),
    (dict(dt=float("nan")), ["dt"]),
    (dict(skin=0.0), ["skin"]),
    (dict(box=Box(x=Periodic(0.0, 2.0))), ["box.x", "periodic length"]),
    (dict(positions=[[0.5, 0.5, 0.5], [0.5, 0.5, 0.5]]), ["overlap", "0 and 1"]),
    # m_i m_j / (m_i + m_j) would overflow to inf and give NaN forces
    (dict(masses=[1e160, 1e160]), ["masses[0]", "rescale"]),
    (dict(radii=[0.5, 1e-80]), ["radii[1]", "rescale"]),
    (dict(gravity=(0.0, 0.0, 0.0, -1.0)), ["gravity", "3 components"]),
    # numpy took True as 1.0, and dropped an imaginary part with only a warning
    (dict(positions=[[0.5 + 1j, 0.5, 0.5], [1.6, 0.5, 0.5]]), ["positions", "complex"]),
    (dict(masses=[True, True]), ["masses", "booleans"]),
    # mixed in a list of numbers, True read as 1.0
    (dict(positions=[[0.5, 0.5, 0.5], [True, 0.5, 0.5]]), ["positions", "booleans"]),
    (dict(masses=[1.0, np.bool_(True)]), ["masses", "booleans"]),
    (dict(radii=np.array([0.5, 0.5], dtype=complex)), ["radii", "complex"]),
    (dict(fixed=[1, 0]), ["fixed", "boolean mask", "int"]),
    (dict(fixed=np.array([True])), ["fixed", "shape (2,)", "(1,)"]),
    (dict(fixed=[]), ["fixed", "shape (2,)"]),
    (dict(fixed=np.ma.masked_array([True, False], mask=[0, 1])), ["fixed", "masked"]),
    (dict(fixed=np.array([False, True]), velocities=[[0, 0, 0], [0, 0, 0.1]]),
     ["velocities: particle 1 is fixed", "at rest"]),
])
def test_bad_construction(kw, words):
    with pytest.raises(ValueError) as e:
        make(**kw)
    for w in words:
        assert w in str(e.value)


def test_bad_contact_model():
    with pytest.raises(ValueError, match="kn"):
        ContactModel(-1.0, 50.0)
    with pytest.raises(ValueError, match="friction"):
        ContactModel(1.0, 50.0, friction=-0.5)


@pytest.mark.parametrize("call, words", [
    (lambda s: s.step(1, method="fastest"), ["method", "fastest", "multicolour"]),
    (lambda s: s.step(1, threads=0), ["threads", "0"]),
    (lambda s: s.step(1, threads=-3), ["threads"]),
    (lambda s: s.step(-1), ["steps"]),
    (lambda s: s.compute_forces("nope"), ["method"]),
    (lambda s: setattr(s, "velocities", np.zeros((3, 3))), ["velocities", "rows"]),
    (lambda s: s.step(1, method="unprotected"), ["unprotected", "races"]),
    (lambda s: setattr(s, "positions", [[0.5, 0.5, -0.3], [1.6, 0.5, 0.5]]),
     ["positions[0, 2]", "below", "z wall"]),
    (lambda s: setattr(s, "positions", [[0.5, 0.5, 0.5], [0.6, 0.5, 0.5]]),
     ["overlap", "not changed"]),
    (lambda s: dempar.schedule.record(s, "private", 0), ["chunks", "0"]),
    (lambda s: dempar.schedule.speedup_bound(s, "multicolour", -1), ["threads", "-1"]),
    (lambda s: s.engine.compute_forces(42, 1), ["method code", "42"]),
    (lambda s: s.engine.run(1, 4, 0), ["threads", "0"]),
    # the expert interface: these read past a tuple's end or a per-thread array
    (lambda s: s.engine.set_counters(()), ["counters", "6-tuple"]),
    (lambda s: s.engine.set_counters((1,)), ["counters", "6-tuple"]),
    (lambda s: s.engine.set_counters((0, 100000) + s.engine.counters()[2:]), ["threads", "100000"]),
    (lambda s: s.engine.set_positions(np.full((2, 3), np.nan)), ["positions", "not finite"]),
    (lambda s: s.engine.set_velocities(np.full((2, 3), np.inf)), ["velocities", "not finite"]),
    (lambda s: s.engine.set_forces(np.zeros((3, 3))), ["forces", "shape"]),
    (lambda s: s.engine.load_state_arrays(dict(s.engine.state_arrays(), ids=np.zeros(2))), ["ids"]),
    (lambda s: s.engine.load_state_arrays(dict(s.engine.state_arrays(), v=np.zeros((3, 3)))),
     ["state v", "(2, 3)", "(3, 3)"]),
    (lambda s: s.engine.set_steps_total(2**63 - 1), ["steps"]),
    # C int arguments took 1.5 as 1 and True as 1
    (lambda s: s.engine.run(1.5, 4, 1), ["nsteps", "1.5"]),
    (lambda s: s.engine.run(1, 4, True), ["threads", "True"]),
    (lambda s: s.engine.schedule(4.0, 2), ["method", "4.0"]),
])
def test_bad_calls_change_nothing(call, words):
    s = make(velocities=[[1.0, 0, 0], [0, 0, 0]])
    s.step(10)
    eng = s.engine
    before = (s.positions, s.velocities, s.forces, s.steps_done, eng.counters())
    with pytest.raises(ValueError) as e:
        call(s)
    for w in words:
        assert w in str(e.value)
    assert np.array_equal(s.positions, before[0]) and np.array_equal(s.velocities, before[1])
    assert np.array_equal(s.forces, before[2])
    assert s.steps_done == before[3] and eng.counters() == before[4]
    # a refused change put back in place: whoever holds the engine holds the system's
    assert s.engine is eng


def test_frictional_set_forces_needs_torques_before_it_writes():
    s = make(contact=ContactModel(2000.0, 50.0, friction=0.5))
    s.step(5)
    f = s.forces
    with pytest.raises(ValueError, match="torques"):
        s.engine.set_forces(np.ones((2, 3)))
    with pytest.raises(ValueError, match="torques"):
        s.engine.set_forces(np.ones((2, 3)), np.ones((1, 3)))
    assert np.array_equal(s.forces, f)


@pytest.mark.parametrize("change, words", [
    (dict(has_lo=(True,)), ["has_lo", "3 long"]),
    (dict(lo=[0.0]), ["3 long"]),
    (dict(x=np.array([[np.nan, 0.5, 0.5], [1.6, 0.5, 0.5]])), ["finite"]),
    (dict(radius=np.array([0.5, -1.0])), ["radii"]),
    (dict(skin=float("nan")), ["skin"]),
    (dict(periodic=(True, False, False), hi=[1.0, 0.0, 0.0]), ["periodic axis 0", "3 cells"]),
    (dict(periodic=(True, False, False), hi=[-10.0, 0.0, 0.0]), ["periodic axis 0"]),
    (dict(friction=0.5), ["angular velocities"]),
    (dict(fixed=np.array([1, 0])), ["fixed", "boolean"]),
    (dict(fixed=np.array([True, False]), v=np.array([[0.0, 0, 1], [0, 0, 0]])), ["at rest"]),
])
def test_raw_engine_checks_the_kernels_invariants(change, words):
    """Engine is the expert interface: built by hand, it must refuse what would crash
    the kernels (short axis tuples were read past their end, tiny periodic boxes
    overran the grid)."""
    from dempar.build import kernels
    args = dict(x=np.array([[0.5, 0.5, 0.5], [1.6, 0.5, 0.5]]), v=np.zeros((2, 3)),
                radius=np.full(2, 0.5), mass=np.ones(2), omega=None,
                periodic=(False,) * 3, has_lo=(False,) * 3, has_hi=(False,) * 3,
                lo=[0.0] * 3, hi=[0.0] * 3, kn=2000.0, gamma_n=50.0, friction=0.0,
                gamma_t=25.0, gravity=(0.0,) * 3, dt=1e-3, skin=0.3, fixed=None)
    kernels.Engine(*args.values())
    args.update(change)
    with pytest.raises(ValueError) as e:
        kernels.Engine(*args.values())
    for w in words:
        assert w in str(e.value)


def test_omp_num_threads_zero_is_an_error(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "0")
    with pytest.raises(ValueError, match="OMP_NUM_THREADS"):
        dempar.resolve_threads(None)


@pytest.mark.parametrize("value", ["2_0", "\u0663", "4.5", "2,", ",2"])
def test_omp_num_threads_is_read_as_the_runtime_reads_it(monkeypatch, value):
    """Python's int() took '2_0' as 20 and an Arabic-Indic 3 as 3; libgomp refuses both,
    and '2,' and ',2' too (dempar read ',2' as unset: all usable cores)."""
    monkeypatch.setenv("OMP_NUM_THREADS", value)
    with pytest.raises(ValueError, match="OMP_NUM_THREADS"):
        dempar.resolve_threads(None)


@pytest.mark.parametrize("value, threads", [("3,1", 3), (" 3 ", 3), ("3, 1", 3)])
def test_omp_num_threads_lists_libgomp_takes(monkeypatch, value, threads):
    monkeypatch.setenv("OMP_NUM_THREADS", value)
    assert dempar.resolve_threads(None) == threads


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 usable CPUs")
def test_thread_binding_does_not_shrink_the_core_count():
    """With OMP_PROC_BIND set, libgomp binds the main thread to one CPU when the
    kernels load: the default thread count and the benchmark's core count became 1
    (bench/run_scaling.sh sets it, so a 16-core table would have been all
    'oversubscribed')."""
    code = ("import os; before = len(os.sched_getaffinity(0)); import dempar; "
            "print(before, dempar.threads.usable_cores(), dempar.resolve_threads(None))")
    env = dict(os.environ, OMP_PROC_BIND="close", OMP_PLACES="cores")
    env.pop("OMP_NUM_THREADS", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out[0] == out[1] == out[2], out


@pytest.mark.parametrize("kw, words", [
    (dict(nx=2**31), "above the"),                 # allocated ~1 GB every 3 s
    (dict(nx=5, nz=6 * 10**6), "above the"),       # checked after GBs of arrays
    (dict(nx=5.9), "nx must be an integer"),       # built a 6 x 6 grid in a 6.49 box
    (dict(nz=2.5), "nz must be an integer"),       # 3 layers
    (dict(nz=True), "nz must be an integer"),
    (dict(nx=None), "nx must be an integer"),
    (dict(nx=3), "nx must be >= 4"),               # blamed the box length
    (dict(nx=0), "nx must be >= 4"),               # said >= 1, and 1 then said >= 4
    (dict(friction=0.3), "friction is a flag"),    # gave Coulomb 0.5
    (dict(seed=-1), "seed"),
    (dict(size=["small"]), "size"),
])
def test_settle_arguments(kw, words):
    with pytest.raises(ValueError, match=words):
        dempar.settle(**kw)


@pytest.mark.parametrize("kw, words", [
    (dict(spacing=0.0), "spacing"), (dict(spacing=np.nan), "spacing"),
    (dict(jitter=-1.0), "jitter"), (dict(jitter=np.nan), "jitter"),
])
def test_settle_positions_arguments(kw, words):
    from dempar.scenes import settle_positions

    with pytest.raises(ValueError, match=words):
        settle_positions(2, 2, **kw)


def test_random_dense_refuses_more_particles_than_a_system_holds():
    with pytest.raises(ValueError, match="above the"):
        dempar.random_dense(10**9)


@pytest.mark.parametrize("cost", [np.nan, -1.0, np.inf, "x", None])
@pytest.mark.parametrize("name", ["lock_cost", "touch_cost"])
def test_model_costs_are_checked(cost, name):
    """nan acted as 0, inf gave a bound of 0, 'x' a bare TypeError."""
    s = dempar.settle(4, 2)
    with pytest.raises(ValueError, match=name):
        dempar.schedule.speedup_bound(s, "critical", 2, **{name: cost})


def test_escape_through_wall_reports_step_and_particle():
    # a fast particle tunnels through the floor in one step
    s = make(positions=[[0.5, 0.5, 0.6], [3.0, 3.0, 3.0]], velocities=[[0, 0, -900.0], [0, 0, 0]],
             box=Box(z=Walls(lo=0.0)), gravity=(0, 0, 0))
    with pytest.raises(SimulationError) as e:
        s.step(100)
    assert e.value.reason == "escaped" and e.value.particles == (0,)
    assert e.value.step == s.steps_done and "particle 0" in str(e.value)
    assert np.isfinite(s.positions).all()


def test_violent_impact_reports_overlap():
    s = make(positions=[[0.5, 0.5, 0.5], [1.8, 0.5, 0.5]], velocities=[[60.0, 0, 0], [-60.0, 0, 0]],
             box=Box(), gravity=(0, 0, 0))
    with pytest.raises(SimulationError) as e:
        s.step(200)
    assert e.value.reason == "overlap" and set(e.value.particles) == {0, 1}
    assert np.isfinite(s.velocities).all()


def _survives(code: str) -> None:
    """Run code in a fresh interpreter: a memory error in the kernels fails the test, not the run."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-X", "faulthandler", "-c", code],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]


def test_overlap_found_while_the_list_grows_is_reported_cleanly():
    """An overlap reported mid-build once dropped a buffer's entries (their rows still
    counted), and the list's placement wrote past its end."""
    _survives("""
import dempar, pytest
from dempar import ParticleSystem
s = dempar.random_dense(1500)
for trial in range(10):
    x = s.positions.copy()
    x[900] = x[107] + 0.01 * (trial + 1)
    with pytest.raises(ValueError, match="overlap"):
        ParticleSystem(x, s.radii, s.masses, s.velocities, box=s.box, contact=s.contact,
                       dt=s.dt, skin=s.skin)
""")


@pytest.mark.parametrize("method", ["private", "multicolour"])
def test_escape_during_a_rebuild_is_reported_cleanly(method):
    """A particle that crosses a wall in the step that rebuilds the lists once left the
    sort undone on a new grid, and the list build read past the cell table."""
    _survives(f"""
import dempar, numpy as np, pytest
s = dempar.settle(size="small")
floor = np.flatnonzero(s.positions[:, 2] < 0.7)       # a drift of under a diameter
for k in floor[[0, len(floor) // 2, -1]]:
    s = dempar.settle(size="small")
    v = s.velocities.copy()
    v[k] = [0.0, 0.0, -(s.positions[k, 2] + 0.3) / s.dt]
    s.velocities = v
    with pytest.raises(dempar.SimulationError, match="crossed the z wall"):
        s.step(3, "{method}", 2)
""")


@pytest.mark.parametrize("method", ["private", "multicolour", "hybrid"])
def test_deep_impact_in_a_bed_on_three_threads_is_reported_cleanly(method):
    """An overlap found by a rebuild on a team: the step completes, as the API says."""
    _survives(f"""
import dempar, numpy as np, pytest
s = dempar.settle(size="small")
x = s.positions
i = 3000
d = np.linalg.norm(x - x[i], axis=1)
d[i] = 1e9
j = int(np.argmin(d))
u = (x[j] - x[i]) / d[j]
v = s.velocities.copy()
v[i] = u * 0.4 / s.dt
v[j] = -u * 0.4 / s.dt
s.velocities = v
with pytest.raises(dempar.SimulationError) as e:
    s.step(5, "{method}", 3)
assert e.value.reason == "overlap" and set(e.value.particles) == {{i, j}}
assert e.value.step == s.steps_done == 1
assert np.isfinite(s.positions).all() and np.isfinite(s.velocities).all()
""")


@pytest.mark.parametrize("only", [False, True], ids=["the rest fail", "one fails"])
def test_out_of_memory_anywhere_raises_and_recovers(only):
    """Fail each array growth of a build and step sequence in turn (fault injection).

    Every failure must raise MemoryError, and the system must go on afterwards with
    forces equal to the serial reference: capacities raised before a failed growth
    must not be trusted, nor a half-built list.  With ``only`` the failed growth is
    the only one: when every later growth failed too, a later one raised the error
    that a list build's own chunk flag had dropped.
    """
    _survives(f"""
ONLY = {only}
""" + """
import numpy as np, dempar, dempar.reference
from dempar.build import kernels as K
METHODS = ("multicolour", "private", "hybrid", "full-list", "critical-boundary")

s0 = dempar.random_dense(400, seed=2)

def scenario():
    s = dempar.ParticleSystem(s0.positions, s0.radii, s0.masses, s0.velocities, box=s0.box,
                              contact=s0.contact, dt=s0.dt, skin=s0.skin)
    for m in METHODS:
        s.step(30, m, 3)
    return s

K.fail_allocations(10**9)
scenario()
growths = K.fail_allocations(-1)
assert growths > 10
raised = 0
for k in range(growths + 1):
    s = None
    K.fail_allocations(k, ONLY)
    try:
        s = scenario()
    except MemoryError:
        raised += 1
    finally:
        K.fail_allocations(-1)
    if s is not None:
        for m in METHODS:
            s.step(5, m, 2)
            f = s.compute_forces(m, 2)
            ref = dempar.reference.forces(s)[0]
            assert np.abs(f - ref).max() <= 1e-9 * np.abs(ref).max(), (k, m)
assert raised == growths, (raised, growths)
""")


@pytest.mark.parametrize("box", [
    "Box(x=Periodic(0.0, 3e9))",                                   # 2.3e9 cells on one axis
    "Box(Periodic(0, 2000.0), Periodic(0, 2000.0), Periodic(0, 2000.0))",  # 3.6e9 cells
])
def test_periodic_box_far_larger_than_the_spheres_is_simulated(box):
    """Cell counts of periodic axes overflowed an int (segfault); they are capped
    like open axes', with wider cells."""
    _survives(f"""
import numpy as np, dempar.reference as R
from dempar import ParticleSystem, Box, Periodic, ContactModel
s = ParticleSystem([[1, 1, 1], [1.95, 1, 1]], [0.5, 0.5], [1, 1], box={box},
                   contact=ContactModel(2000.0, 50.0), dt=1e-3)
(nx, ny, nz), _, _ = s.engine.grid()
assert nx * ny * nz <= 8 * s.n + 4096
f = s.compute_forces("private", 2)
assert np.allclose(f, R.forces(s)[0], rtol=1e-12, atol=0) and f[0, 0] < 0
s.step(10)
""")


def test_periodic_coordinates_far_outside_the_box_are_wrapped():
    """A coordinate several box lengths out was shifted by one length only: below
    the box it was clamped to lo, above it stayed outside and its contacts were
    missed.  Through the setter and through a very fast sphere."""
    L = 8.0
    box = Box(Periodic(0, L), Periodic(0, L), Periodic(0, L))
    s = ParticleSystem([[1.0, 1, 1], [5, 5, 5]], [0.5, 0.5], [1, 1], box=box, contact=C, dt=1e-3)
    s.positions = [[1.0, 1, 1], [1.9 + 10 * L, 1, 1 - 3 * L]]
    assert np.allclose(s.positions[1], [1.9, 1, 1])
    assert s.contacts() == 1
    f = s.compute_forces("private", 2)
    assert np.allclose(f, dempar.reference.forces(s)[0], rtol=1e-9, atol=0) and f[0, 0] < 0
    # 9 length units in one step (dt 1e-3) against a box of 8: refused as too fast
    # (more than a diameter a step), and still wrapped into the box
    s = ParticleSystem([[1.0, 1, 1], [5, 5, 5]], [0.5, 0.5], [1, 1], [[-9000.0, 0, 0], [0, 0, 0]],
                       box=box, contact=C, dt=1e-3)
    with pytest.raises(SimulationError) as e:
        s.step(3)
    assert e.value.reason == "too fast" and e.value.step == 1
    assert s.positions[0, 0] == pytest.approx((1.0 - 9.0) % L)


def test_positions_on_a_periodic_axis_stay_below_hi():
    """lo + (x - lo) mod L rounds up to hi for x a hair below lo."""
    box = Box(Periodic(0, 8.0), Periodic(0, 8.0), Periodic(0, 8.0))
    s = ParticleSystem([[1e-17, 4, 4], [4, 2, 4]], [0.5, 0.5], [1, 1], [[-1.1e-13, 0, 0], [0, 0, 0]],
                       box=box, contact=C, dt=1e-3)
    s.step(1)
    assert s.engine.state_arrays()["x"][:, 0].min() < 0      # not wrapped until a rebuild
    assert ((s.positions >= 0.0) & (s.positions < 8.0)).all()


def test_ctrl_c_stops_a_long_step_and_the_count_matches_the_state():
    """step() handed the kernels one batch of up to 2**30 steps without the GIL: Ctrl-C
    was seen only after all of them, and then between the run and the step count,
    so steps_done and time stayed behind the state."""
    s = ParticleSystem([[0.0, 0.0, 0.0]], [0.5], [1.0], [[1.0, 0.0, 0.0]], contact=C, dt=0.001)
    # a process started in the background inherits SIGINT ignored, and then
    # interrupt_main does nothing: the step ran its 10**9 steps (hours under TSan)
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(0.5, _thread.interrupt_main)
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            s.step(10**9)
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, old)
    assert 0 < s.steps_done < 10**9
    # free flight at unit speed: the state says how many steps were done
    assert s.positions[0, 0] == pytest.approx(s.steps_done * 0.001, rel=1e-9)
    assert s.time == s.steps_done * 0.001
    s.step(10)                                   # and the system goes on
    assert s.positions[0, 0] == pytest.approx(s.steps_done * 0.001, rel=1e-9)


def test_refused_positions_leave_the_run_bit_for_bit():
    """An overlapping assignment is found by the list build, after the copy: the
    state before it (arrays, list, order) is put back, so the run goes on as if the
    assignment had not been tried."""
    a = dempar.settle(6, 4)
    a.step(300, "private", 2)
    b = a.copy()
    x = a.positions
    x[7] = x[3]
    builds, timings, busy = a.neighbour_builds, a.timings, a.thread_timings
    with pytest.raises(ValueError, match="not changed"):
        a.positions = x
    # the counters are the system's too: a refused change keeps them
    assert builds >= 1 and a.neighbour_builds == builds and a.timings == timings
    assert a.threads_used == 2 and np.array_equal(a.thread_timings["force"], busy["force"])
    for s in (a, b):
        s.step(200, "private", 2)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.velocities, b.velocities)


def test_compute_forces_is_a_query():
    """It used to replace the forces the next half-kick uses (its dashpot sees the
    full-step velocities, a step's the half-step ones), changing the trajectory."""
    a = dempar.settle(6, 4)
    a.step(300, "private", 1)
    b = a.copy()
    before = a.forces
    f = a.compute_forces("multicolour", 2)
    assert not np.array_equal(f, before)         # the dashpot term differs
    assert np.array_equal(a.forces, f)           # on show until the next step
    c = a.copy()                                 # a checkpoint taken now continues as b
    for s in (a, b, c):
        s.step(200, "private", 1)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.velocities, b.velocities)
    assert np.array_equal(c.positions, b.positions)


def test_read_only_arrays_are_accepted():
    x = np.array([[0.5, 0.5, 0.5], [1.6, 0.5, 0.5]])
    x.flags.writeable = False
    s = make(positions=x)
    s.positions = x
    s.velocities = np.zeros((2, 3))[:, :]
    v = np.ones((2, 3))
    v.flags.writeable = False
    s.velocities = v
    state = {k: np.asarray(val) for k, val in s.get_state().items()}
    for val in state.values():
        val.flags.writeable = False
    ParticleSystem.from_state(state).step(2)
    assert not x.flags.writeable and x[1, 0] == 1.6


@pytest.mark.parametrize("key, value, words", [
    ("steps", -4, ["steps", "-4"]),
    ("steps", np.inf, ["steps", "inf"]),           # OverflowError
    ("steps", 1e300, ["steps", "1e+300"]),         # accepted
    ("contact", [2000.0, 50.0], ["contact", "4"]),
    ("dt", [0.001, 0.002], ["dt"]),
    ("ids", [[0, 1]], ["ids", "shape"]),
    # each of these was accepted: truncated, taken as true, or ignored
    ("ids", np.array([0.4, 1.4]), ["ids", "integers"]),
    ("steps", True, ["steps", "integers"]),
    ("axes", np.array([[0.5, np.nan, np.nan]] * 2 + [[0, 0.0, np.nan]]), ["axes", "periodic"]),
    ("time", "abc", ["time"]),
    ("axes", "abc", ["axes", "cannot be read as numbers"]),
    ("dt", "0.001", ["dt", "cannot be read as numbers"]),     # was taken as 0.001
    ("skin", True, ["skin", "cannot be read as numbers"]),
    ("time", 5.0, ["time", "steps - steps0) x dt"]),
    ("time0", -1.0, ["time0", "time >= 0"]),
    ("steps0", np.int64(10**6), ["steps0", "<= steps"]),
    ("steps0", 0.5, ["steps0"]),
    ("forces_valid", "no", ["forces_valid"]),
    ("forces_valid", None, ["forces_valid"]),
    ("forces_valid", np.array([True, False]), ["forces_valid"]),
])
def test_tampered_state_is_refused(key, value, words):
    state = make().get_state()
    state[key] = value
    with pytest.raises(ValueError) as e:
        ParticleSystem.from_state(state)
    for w in words:
        assert w in str(e.value)


def test_overlaps_raise_one_public_error_that_names_the_pair():
    """The constructor's overlap surfaced as the private class system._Overlap, the
    setter's and from_state's as a bare ValueError, with no pair to read."""
    with pytest.raises(dempar.OverlapError) as e:
        make(positions=[[0.5, 0.5, 0.5], [0.52, 0.5, 0.5]])
    assert e.value.particles == (0, 1) and e.value.depth == pytest.approx(0.98)
    assert type(e.value).__module__ == "dempar.errors" and isinstance(e.value, ValueError)
    s = make()
    before = s.get_state()
    with pytest.raises(dempar.OverlapError, match="not changed") as e:
        s.positions = [[0.5, 0.5, 0.5], [0.6, 0.5, 0.5]]
    assert e.value.particles == (0, 1)
    np.testing.assert_array_equal(s.positions, before["x"][np.argsort(before["ids"])])
    state = make().get_state()
    state["x0"] = state["x0"].copy()
    state["x0"][1] = state["x0"][0] + 0.01
    with pytest.raises(dempar.OverlapError, match="cannot be restored") as e:
        ParticleSystem.from_state(state)
    assert set(e.value.particles) == {0, 1}


def test_state_outside_its_walls_is_refused():
    state = make().get_state()
    state["x"] = state["x"].copy()
    state["x"][0, 2] = -1.0
    with pytest.raises(ValueError, match="below the z wall"):
        ParticleSystem.from_state(state)


def test_two_python_threads_on_one_system_take_turns():
    """The kernels release the GIL; two threads' calls on one system ran at once on
    one state (segfaults, spurious overlaps).  They are serialised: the result is
    that of the same steps made in one thread."""
    _survives("""
import threading, numpy as np, dempar
s = dempar.random_dense(2000, seed=5, skin=0.02)
ref = s.copy()
def worker():
    for _ in range(100):
        s.step(5, "private", 1)
        s.positions, s.kinetic_energy()
ts = [threading.Thread(target=worker) for _ in range(2)]
for t in ts: t.start()
for t in ts: t.join()
ref.step(1000, "private", 1)
assert s.steps_done == 1000
assert np.array_equal(s.positions, ref.positions), "serialised steps differ from one thread's"
""")


@pytest.mark.parametrize("kw, words", [
    (dict(n=-1), ["n", "-1"]),
    (dict(n=5, radius_range=(0.5, 0.1)), ["radius_range"]),
    (dict(n=5, radius_range=(True, True)), ["radius_range must be two numbers"]),   # 1.0
    (dict(n=5, fill=0.9), ["fill", "0.9"]),
    (dict(n=5, box_length=float("nan")), ["box_length"]),
])
def test_random_dense_refuses_bad_arguments(kw, words):
    with pytest.raises(ValueError) as e:
        dempar.random_dense(**kw)
    for w in words:
        assert w in str(e.value)


def test_settle_positions_refuses_a_jitter_that_loses_the_lattice():
    """jitter = 1e308 raised numpy's OverflowError from the uniform draw."""
    with pytest.raises(ValueError, match="jitter = 1e.308 is over 10.6 half-spacings"):
        dempar.scenes.settle_positions(2, 1, jitter=1e308)


def test_random_dense_fill_the_placement_cannot_reach_names_fill():
    """fill = 0.6 was refused as 'fill 0.6, above the 0.6 that fill allows' (rounding);
    a fill beyond what placement reaches was a RuntimeError after seconds of tries."""
    with pytest.raises(ValueError, match=r"fill = 0.6 is beyond what random placement"):
        dempar.random_dense(150, fill=0.6)
    assert dempar.random_dense(300, fill=0.5, radius_range=(0.5, 0.5)).n == 300


def test_random_dense_tiny_spheres_in_a_skin_sized_box():
    """The placement grid had a cell per 2 r_max of a box set by the skin: (1e-6, 1e-6)
    asked for 3e16 cells."""
    with pytest.warns(RuntimeWarning, match="skin"):      # 0.2 is 1e5 diameters
        s = dempar.random_dense(50, radius_range=(1e-6, 1e-6))
    assert s.n == 50


def test_a_periodic_length_that_overflows_is_refused():
    """-1e308..1e308 passed (both ends finite), its length overflowed to inf, and the
    overlapping pair below got no force and counted no contact."""
    with pytest.raises(ValueError, match="finite length"):
        ParticleSystem([[1.0, 1, 1], [1.95, 1, 1]], [0.5, 0.5], [1.0, 1.0],
                       box=Box(x=Periodic(-1e308, 1e308)), contact=C, dt=1e-3)


def test_periodic_positions_come_back_as_stored():
    """The getter returned lo + mod(x - lo, L) for every centre, rounding them to the
    size of lo: 1.95 came back as 1.949951171875 in a box from -1e12."""
    for lo in (-1e6, -1e12, -1e17):
        s = ParticleSystem([[1.0, 1, 1], [1.95, 1, 1]], [0.5, 0.5], [1.0, 1.0],
                           box=Box(x=Periodic(lo, -lo)), contact=C, dt=1e-3)
        assert s.positions[:, 0].tolist() == [1.0, 1.95]
        s.positions = s.positions                  # refused as an overlap at 1e17


def test_a_failed_system_is_not_stepped_on():
    """Retrying carried an escaped sphere further beyond its wall each call (z = -9.4,
    -19.4, ...), and after an overlap the two spheres passed through each other."""
    s = make(positions=[[0.5, 0.5, 0.6], [3.0, 3.0, 3.0]],
             velocities=[[0, 0, -900.0], [0, 0, 0]], gravity=(0, 0, 0))
    with pytest.raises(SimulationError):
        s.step(5)
    x, done = s.positions, s.steps_done
    with pytest.raises(SimulationError, match="not stepped") as e:
        s.step(5)
    assert e.value.reason == "escaped" and e.value.particles == (0,)
    assert np.array_equal(s.positions, x) and s.steps_done == done
    x[0, 2] = 0.6                                 # put it back: the run goes on
    s.positions = x
    s.velocities = np.zeros((2, 3))
    s.step(5)
    assert s.steps_done == done + 5


@pytest.mark.parametrize("kw, words", [
    (dict(kn=np.float32(2000.0)), None),           # refused as "not a finite number"
    (dict(kn=np.int64(2000)), None),
    (dict(kn=True), "kn must be a number"),        # taken as 1
    (dict(friction=True), "friction must be a number"),   # Coulomb 1
    (dict(gamma_t="1", friction=0.5), "gamma_t must be a number"),   # TypeError
    (dict(kn=10**400), "does not fit a double"),   # OverflowError
    # accepted and ignored, where a scene file refused it
    (dict(gamma_t=3.0), "gamma_t = 3 is only used with friction > 0"),
])
def test_contact_model_numbers(kw, words):
    args = dict(kn=2000.0, gamma_n=50.0)
    args.update(kw)
    if words is None:
        c = ContactModel(**args)
        assert c == ContactModel(2000.0, 50.0) and type(c.kn) is float
    else:
        with pytest.raises(ValueError, match=words):
            ContactModel(**args)


@pytest.mark.parametrize("kw, words", [
    (dict(dt=np.float32(0.001)), None),
    (dict(skin=np.float32(0.2)), None),
    (dict(box=Box(z=Walls(lo=True))), "box.z.lo"),
    (dict(box=Box(z=Walls(lo="0"))), "box.z.lo"),  # TypeError
    (dict(box=Box(x=Periodic("0", "10"))), "box.x.lo"),   # accepted
    (dict(gravity=(0, 0, "-1")), r"gravity\[2\]"),       # accepted
    (dict(gravity=(0, 0, True)), r"gravity\[2\]"),
    (dict(gravity=(0, 0, 10**400)), "does not fit"),
    (dict(masses=None, density=True), "density"),
])
def test_system_numbers(kw, words):
    if words is None:
        make(**kw).step(1)
    else:
        with pytest.raises(ValueError, match=words):
            make(**kw)


@pytest.mark.parametrize("m", [0, -1.0, np.nan, np.inf, "1"])
def test_contact_formulas_check_the_mass(m):
    """0 and inf divided by zero, -1 gave 'math domain error' or a restitution of 0,
    nan returned nan, '1' was taken as a number."""
    for f in (C.contact_time, C.max_stable_dt, C.restitution):
        with pytest.raises(ValueError):
            f(m)
    with pytest.raises(ValueError):           # half of it rounds to 0: ZeroDivisionError
        C.max_stable_dt(5e-324)


def test_stable_dt_of_extreme_stiffness_and_mass():
    """kn / m overflowed (max_stable_dt 0: every dt refused) or underflowed (ZeroDivision)."""
    assert 0 < ContactModel(1e308, 50.0).max_stable_dt(2.0) < 1e-150
    s = ParticleSystem([[0.0, 0, 0]], [0.5], [1e150], contact=ContactModel(1e-200, 0.0), dt=1e-3)
    assert s.max_stable_dt() > 1e100


def test_a_copy_has_an_equal_contact_model():
    """gamma_t came back resolved (None -> 25) or dropped (10 -> None)."""
    for c in (ContactModel(2000.0, 50.0, 0.5), ContactModel(2000.0, 50.0, 0.5, 10.0)):
        s = make(contact=c)
        assert s.copy().contact == c
    # a state saved when a frictionless model could still hold a gamma_t loads without it
    state = make(contact=ContactModel(2000.0, 50.0)).get_state()
    state["contact"] = np.array([2000.0, 50.0, 0.0, 10.0])
    assert ParticleSystem.from_state(state).contact == ContactModel(2000.0, 50.0)


def test_an_overlap_names_its_pair_the_same_way_for_every_method():
    """The pair is named lower id first whichever side a method's loop reaches first (a
    probe reported both orders; the cases here gave one order before the sort too)."""
    g = np.stack(np.meshgrid(*[np.arange(4) * 1.5] * 3, indexing="ij"), -1).reshape(-1, 3)
    v = np.zeros_like(g)
    v[5] = (0.0, 0.0, -400.0)                      # down onto particle 4
    for m in dempar.METHODS:
        s = ParticleSystem(g, np.full(64, 0.5), np.ones(64), v, contact=C, dt=1e-3)
        with pytest.raises(SimulationError) as e:
            s.step(50, m, 2)
        assert e.value.particles == (4, 5) and "particles 4 and 5" in str(e.value), m


def test_coordinates_far_from_the_origin_warn():
    """At 1e15 a double resolves 1/8: a unit sphere's position read back rounded, and
    a step's displacement below half of that was lost without a word."""
    with pytest.warns(RuntimeWarning, match="coordinates reach"):
        make(box=Box(x=Periodic(1e15, 1e15 + 10.0)),
             positions=[[1e15 + 0.5, 0.5, 0.5], [1e15 + 1.6, 0.5, 0.5]])
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make(positions=[[1e4 + 0.5, 0.5, 0.5], [1e4 + 1.6, 0.5, 0.5]])   # 2e-12 of a diameter


def test_take_state_refuses_none_and_keeps_both_engines_usable():
    """take_state(None) segfaulted (a typed argument accepts None unless told not to)."""
    s = make(velocities=[[1.0, 0, 0], [0, 0, 0]])
    s.step(3)
    with pytest.raises(TypeError):
        s.engine.take_state(None)
    other = make().engine
    eng = s.engine
    eng.take_state(other)              # the two swap whole states
    assert eng.steps_total == 0 and np.array_equal(eng.velocities(), np.zeros((2, 3)))
    assert other.steps_total == 3
    eng.take_state(other)
    s.step(5)
    assert s.steps_done == 8 and s.velocities[0, 0] > 0


@pytest.mark.parametrize("method", ["private", "multicolour", "critical"])
def test_an_escape_names_its_particle_when_the_same_step_reorders(method):
    """The escape is found by the drift, before that step's rebuild reorders the rows;
    the report kept the old row and named whichever sphere took it (35 of 40 here)."""
    rng = np.random.default_rng(1)
    g = np.stack(np.meshgrid(np.arange(6) * 1.5 + 0.75, np.arange(6) * 1.5 + 0.75,
                             np.arange(4) * 1.5 + 0.6, indexing="ij"), -1).reshape(-1, 3)
    box = Box(Periodic(0, 9), Periodic(0, 9), Walls(0.0, None))
    for _ in range(10):
        k = int(rng.integers(36)) * 4                        # a sphere of the lowest layer
        v = rng.normal(size=g.shape) * 0.1
        v[k] = (rng.uniform(-450, 450), rng.uniform(-450, 450), -700.0)   # under 1 a step
        s = ParticleSystem(g, 0.5, 1.0, v, box=box, contact=C, dt=1e-3, skin=0.05)
        with pytest.raises(SimulationError) as e:
            s.step(5, method, 2)
        assert e.value.reason == "escaped" and e.value.particles == (k,), str(e.value)
        assert s.positions[k, 2] < 0


def test_spheres_that_would_pass_through_each_other_stop_the_run():
    """1.2 apart at +-300 with dt 4.5e-3 they swapped sides between two contact tests
    and flew on at full speed, with no error."""
    s = ParticleSystem([[0, 0, 0.6], [0, 0, -0.6]], 0.5, 1.0, [[0, 0, -300.0], [0, 0, 300.0]],
                       contact=ContactModel(2000.0, 1.0), dt=4.5e-3)
    with pytest.raises(SimulationError, match="moved 1.35 in one step") as e:
        s.step(2)
    assert e.value.reason == "too fast" and e.value.step == 1
    # a drift just under the smallest diameter (radii 0.5 and 0.3) is stepped
    s = ParticleSystem([[0, 0, 0.0], [5, 0, 0]], [0.5, 0.3], 1.0, [[0.59 / 1e-3, 0, 0], [0, 0, 0]],
                       contact=C, dt=1e-3)
    s.step(1)
    with pytest.raises(SimulationError, match="smallest diameter 0.6"):
        s.velocities = [[0.61 / 1e-3, 0, 0], [0, 0, 0]]
        s.step(1)


def test_a_wall_overlap_deeper_than_half_a_radius_is_refused_and_stops_a_run():
    """A centre on the wall was accepted and got no force (its normal is undefined),
    and a sphere driven into a wall reached 92% of its radius unremarked, while a
    pair stops at half the smaller radius."""
    floor = Box(z=Walls(0.0, None))
    for z in (0.0, 0.2, 0.2499):
        with pytest.raises(ValueError, match="less than half its radius"):
            ParticleSystem([[0, 0, z]], 0.5, 1.0, box=floor, contact=C, dt=1e-3)
    ParticleSystem([[0, 0, 0.25]], 0.5, 1.0, box=floor, contact=C, dt=1e-3)
    s = make()
    with pytest.raises(ValueError, match="less than half its radius"):
        s.positions = [[0.5, 0.5, 0.1], [1.6, 0.5, 0.5]]
    s = ParticleSystem([[0, 0, 0.45]], 0.5, 1.0, [[0, 0, -40.0]], box=floor, contact=C, dt=1e-3)
    with pytest.raises(SimulationError, match="overlaps the z wall") as e:
        s.step(100)
    assert e.value.reason == "wall overlap" and e.value.particles == (0,)
    assert s.positions[0, 2] < 0.25
    with pytest.raises(ValueError, match="wall overlap"):
        ParticleSystem.from_state(s._state())


def test_a_coordinate_that_would_overflow_stops_the_run():
    """Near the top of the double range a step made a position infinite, and stepping
    went on with inf positions (copies and checkpoints then failed).  A drift of at
    most a diameter (<= 2e75) cannot carry a coordinate past 1e300 any more."""
    with pytest.warns(RuntimeWarning, match="coordinates reach"):
        s = ParticleSystem([[9.9e299, 0, 0], [0, 0, 0]], 0.5, 1.0, [[9e299, 0, 0], [0, 0, 0]],
                           contact=C, dt=5e-3)
    with pytest.raises(SimulationError, match="moved 4.5e[+]297 in one step") as e:
        s.step(5)
    assert e.value.reason == "too fast" and e.value.particles == (0,)
    for kw in (dict(positions=[[1.7e308, 0, 0], [0, 0, 0]]),
               dict(velocities=[[0, 0, 0], [0, 0, -1e300]])):
        with pytest.raises(ValueError, match=r"beyond \+-1e300"):
            ParticleSystem(**{"positions": [[0, 0, 0], [3, 0, 0]], "radii": 0.5, "masses": 1.0,
                              "contact": C, "dt": 1e-3, **kw})


@pytest.mark.parametrize("value, words", [
    ("0.5", "strings"), (["1", "1"], "strings"), (np.array([b"1", b"1"]), "bytes"),
    (np.array([True, 1.0], dtype=object), "objects that are not real numbers"),
    # taken as 18262 days and 1 second
    (np.array([np.datetime64("2020-01-01"), 1.0], dtype=object), "objects that are not real"),
    (np.array([np.timedelta64(1, "s"), 1.0], dtype=object), "objects that are not real"),
    (np.array(["2020-01-01", "2020-01-02"], dtype="M8[s]"), "dates"),
    (np.array([1, 2], dtype="m8[s]"), "time spans"),
])
def test_arrays_of_non_numbers_are_refused(value, words):
    """numpy read "0.5" as 0.5, a date as its seconds and True as 1.0, without a word."""
    with pytest.raises(ValueError, match=f"radii: expected real numbers, got {words}"):
        make(radii=value)
    s = make()
    with pytest.raises(ValueError, match="expected real numbers"):
        s.velocities = np.array([["1", "0", "0"], ["0", "0", "0"]])


def test_an_engine_that_was_never_built_or_is_built_twice_is_refused():
    """Engine.__new__(Engine) gave an engine of NULL arrays: run, rebuild and take_state
    segfaulted; a second __init__ leaked one state and mixed it with the other."""
    s = make()
    E = type(s.engine)
    _survives("""
import dempar, numpy as np, pytest
s = dempar.ParticleSystem([[0.5, 0.5, 0.5], [1.6, 0.5, 0.5]], 0.5, 1.0,
                          contact=dempar.ContactModel(2000.0, 50.0), dt=1e-3)
E = type(s.engine)
for call in (lambda e: e.run(1, 4, 1), lambda e: e.compute_forces(4, 1), lambda e: e.rebuild(1),
             lambda e: e.private_bands(2), lambda e: e.set_positions(np.zeros((0, 3))),
             lambda e: s.engine.take_state(e)):
    with pytest.raises(RuntimeError, match="not built"):
        call(E.__new__(E))
s.step(2)
""")
    with pytest.raises(RuntimeError, match="already built"):
        s.engine.__init__(np.zeros((1, 3)), np.zeros((1, 3)), np.full(1, 0.5), np.ones(1), None,
                          (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0),
                          1.0, 1.0, 0.0, 0.0, (0, 0, 0), 1e-3, 0.1)
    assert s.n == 2 and s.engine.n == 2
    s.step(2)


def test_a_refused_positions_set_after_a_failed_step_changes_nothing():
    """The rollback rebuilt the old state with from_state, which refuses a failed
    step's state: the refused (overlapping) positions stayed, under another message."""
    s = make(positions=[[0.5, 0.5, 0.6], [3.0, 0.5, 0.6]], velocities=[[0, 0, -900.0], [0, 0, 0]])
    with pytest.raises(SimulationError):
        s.step(5)
    before = s._state()
    with pytest.raises(dempar.OverlapError, match="particles 0 and 1 .* not changed"):
        s.positions = [[0.5, 0.5, 0.6], [0.6, 0.5, 0.6]]
    after = s._state()
    for k in before:
        np.testing.assert_equal(after[k], before[k])
    with pytest.raises(SimulationError, match="not stepped"):
        s.step(1)
    s.positions = [[0.5, 0.5, 0.6], [3.0, 0.5, 0.6]]
    s.velocities = np.zeros((2, 3))
    s.step(3)


def test_a_refused_positions_set_keeps_the_forces_on_show():
    """compute_forces's result was replaced by the last step's forces (which differ:
    their dashpot saw half-step velocities)."""
    s = make(positions=[[0.5, 0.5, 0.5], [1.4, 0.5, 0.5]], velocities=[[1.0, 0, 0], [0, 0, 0]])
    s.step(3)
    stepped = s.forces
    shown = s.compute_forces().copy()
    assert not np.array_equal(shown, stepped)
    with pytest.raises(dempar.OverlapError):
        s.positions = [[0.5, 0.5, 0.5], [0.6, 0.5, 0.5]]
    assert np.array_equal(s.forces, shown)


def test_step_counts_beyond_2_to_the_53_survive_a_copy():
    """from_state read the count through a float: 2**53 + 1 came back as 2**53."""
    import pickle
    s = make()
    s.engine.set_steps_total(2**60 + 12345)
    assert pickle.loads(pickle.dumps(s)).steps_done == 2**60 + 12345
    assert s.copy().steps_done == 2**60 + 12345
    st = s.get_state()
    st["steps"] = np.int64(2**62)
    with pytest.raises(ValueError, match=r"0..2\*\*62 - 1, got 4611686018427387904"):
        ParticleSystem.from_state(st)


@pytest.mark.parametrize("kw, words", [
    (dict(box_length=1e308), "box_length"),            # OverflowError (34, ...)
    (dict(velocity_scale=-1.0), "velocity_scale"),     # numpy's "scale < 0"
    (dict(periodic="yes"), "3 flags"),
    (dict(periodic=(0.5, "", None)), "3 flags"),
])
def test_random_dense_refuses_what_it_cannot_make(kw, words):
    with pytest.raises(ValueError, match=words):
        dempar.random_dense(10, **kw)


def test_several_failures_in_one_step_give_one_report_on_any_team():
    """The first error a thread found was kept: one step with a sphere too fast and two
    through the floor reported 'too fast' at 1 thread and 'escaped' at 2."""
    base = dempar.settle(5, 4)
    x, v = base.positions, base.velocities.copy()
    low = np.flatnonzero(x[:, 2] < 0.7)
    a, b = low[3], low[-2]
    v[[a, b], 2] = -(x[[a, b], 2] + 0.3) / base.dt           # both through the floor
    top = int(np.argmax(x[:, 2]))
    v[top, 2] = 1.5 / base.dt                                 # 1.5 diameters in one step
    reports = set()
    for m in dempar.METHODS:
        for t in (1, 2, 3):
            s = base.copy()
            s.velocities = v
            with pytest.raises(SimulationError) as e:
                s.step(3, m, t)
            reports.add((e.value.reason, e.value.particles, e.value.step))
    assert reports == {("escaped", (min(a, b),), 1)}


def test_a_failure_after_a_model_setter_stays_refused():
    """gravity, contact and dt setters cleared the failure: the state of an 'overlap'
    failure was then copied, checkpointed and pickled, and a 'too fast' sphere stepped
    on onto its neighbour.  from_state also took an overlapping x with a clean x0."""
    import pickle

    s = ParticleSystem([[0, 0, 5], [1.2, 0, 5]], 0.5, 1.0, [[60, 0, 0], [-60, 0, 0]],
                       box=Box(z=Walls(lo=0.0)), contact=ContactModel(20.0, 0.0), dt=1e-3)
    with pytest.raises(SimulationError, match="overlap"):
        s.step(100)
    failed = s._state()
    for change in (lambda: setattr(s, "gravity", s.gravity), lambda: setattr(s, "dt", 5e-4),
                   lambda: setattr(s, "contact", ContactModel(40.0, 0.0))):
        change()
        for refused in (s.copy, s.get_state, lambda: pickle.dumps(s)):
            with pytest.raises(ValueError, match="the last step failed"):
                refused()
        with pytest.raises(SimulationError, match="not stepped"):
            s.step(1)
    with pytest.raises(dempar.OverlapError, match="state x: particles 0 and 1") as e:
        ParticleSystem.from_state(failed)
    assert e.value.particles == (0, 1)


def test_the_errors_survive_pickling():
    """SimulationError and OverlapError could not be unpickled (a process pool gave
    BrokenProcessPool instead of the worker's error)."""
    import copy
    import pickle

    from dempar.scenefile import SceneError

    for err in (SimulationError("m", 3, (1,), "too fast"), dempar.OverlapError("o", (0, 2), 0.4),
                SceneError("s", file="a.toml", line=3, key="run.dt")):
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is type(err) and str(back) == str(err)
        assert vars(back) == vars(err) and vars(copy.copy(err)) == vars(err)


@pytest.mark.parametrize("kw, words", [
    (dict(gravity=(0, 0, -1e305)), "gravity"),                 # ran, then 'too fast'
    (dict(box=Box(z=Walls(lo=-1e305))), "box.z.lo"),             # an overflow warning
    (dict(dt=np.timedelta64(1, "ms")), "dt must be a number"),  # TypeError
])
def test_scalars_beyond_what_a_step_takes_are_refused(kw, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        make(**kw)


def test_the_tangential_bound_of_a_huge_gamma_t_does_not_underflow_to_zero():
    c = ContactModel(2000.0, 50.0, 0.5, 1e308)
    assert c.max_stable_dt(1.0) == pytest.approx(1.0 / 3.5e308, rel=1e-12)
    with pytest.raises(ValueError, match="must be a number"):
        ContactModel(np.timedelta64(2000, "s"), 50.0)


# ---------------------------------------------------------------- fifth probe (API fuzz)

def _failed_pair():
    s = ParticleSystem([[0, 0, 0], [1.05, 0, 0]], 0.5, 1.0, [[3, 0, 0], [-3, 0, 0]],
                       contact=ContactModel(kn=10.0, gamma_n=0.0), dt=1e-2)
    with pytest.raises(SimulationError) as e:
        s.step(100, threads=1)
    assert e.value.reason == "overlap"
    return s


def test_new_velocities_do_not_clear_a_failure_of_the_positions():
    """After an overlap, setting velocities cleared the failure: pickle and
    save_checkpoint then wrote states that could never be loaded."""
    import pickle

    s = _failed_pair()
    s.velocities = [[0, 0, 0], [0, 0, 0]]
    for call in (lambda: pickle.dumps(s), s.copy, s.get_state):
        with pytest.raises(ValueError, match="the last step failed"):
            call()
    with pytest.raises(SimulationError, match="not stepped"):
        s.step(1, threads=1)
    # new positions fix it
    s.positions = [[0, 0, 0], [2.0, 0, 0]]
    pickle.loads(pickle.dumps(s)).step(10, threads=1)


def test_an_interrupted_positions_set_changes_nothing(monkeypatch):
    """Ctrl-C as the setter's rebuild returned left the new positions in place with the
    old forces marked valid (or refused positions in place)."""
    s = dempar.random_dense(200, seed=3)
    s.step(20, threads=1)
    before = s.get_state()

    class Interrupting:
        def __init__(self, engine):
            self._e = engine

        def __getattr__(self, name):
            return getattr(self._e, name)

        def set_positions(self, x):
            self._e.set_positions(x)
            raise KeyboardInterrupt

    engine = s._engine
    s._engine = Interrupting(engine)
    x = s.positions
    x[0] += 0.05
    with pytest.raises(KeyboardInterrupt):
        s.positions = x
    s._engine = engine
    after = s.get_state()
    same = {k: np.array_equal(before[k], after[k], equal_nan=np.asarray(before[k]).dtype.kind == "f")
            for k in before}
    assert all(same.values()), [k for k, v in same.items() if not v]


def test_new_positions_on_a_failed_system_out_of_memory_change_nothing():
    """A MemoryError in the setter on a failed system came out as an OverlapError of
    'state x0', with the positions half changed."""
    from dempar import _kernels as K

    s = _failed_pair()
    x_failed = s._engine.positions()
    for k in range(0, 40):
        K.fail_allocations(k, True)
        try:
            s.positions = [[0, 0, 0], [2.0, 0, 0]]
        except MemoryError:
            assert np.array_equal(s._engine.positions(), x_failed) and s._failure is not None
            continue
        finally:
            K.fail_allocations(-1)
        break
    assert s._failure is None and s.positions[1, 0] == 2.0


def test_a_step_out_of_memory_is_not_stepped_on():
    """A MemoryError inside a step left it half done (drifted, half kicked) and the
    next step went on from there without a word."""
    from dempar import _kernels as K

    s = dempar.random_dense(300, seed=2)
    s.step(5, threads=1)
    hit = False
    for k in range(0, 60):
        t = s.copy()
        K.fail_allocations(k, True)
        try:
            t.step(300, threads=1)
        except MemoryError:
            hit = True
        finally:
            K.fail_allocations(-1)
        if hit:
            break
    assert hit
    with pytest.raises(SimulationError, match="out of memory") as e:
        t.step(1, threads=1)
    assert e.value.reason == "out of memory"
    with pytest.raises(ValueError, match="the last step failed"):
        t.copy()


def test_a_state_whose_x_left_its_list_is_refused():
    """x moved away from x0 was taken: the saved list missed the contacts (0 contacts
    for an overlap of 0.2; a deep overlap got through)."""
    s = ParticleSystem([[0, 0, 0], [5, 0, 0], [10, 0, 0]], 0.5, 1.0,
                       contact=ContactModel(kn=1000.0, gamma_n=0.0), dt=1e-3)
    s.step(1, threads=1)
    st = s.get_state()
    row = list(st["ids"]).index(1)
    st["x"] = st["x"].copy()
    st["x"][row] = [9.2, 0, 0]
    with pytest.raises(ValueError, match=r"state x: particle 1 is more than half the skin"):
        ParticleSystem.from_state(st)


def test_a_forced_outer_axis_is_refused_where_it_could_not_be_restored():
    import pickle

    s = dempar.random_dense(300, seed=1)
    s.engine.force_outer_axis(0)
    s.step(20, threads=1)
    with pytest.raises(ValueError, match=r"force_outer_axis\(0\) is set"):
        pickle.dumps(s)
    s.engine.force_outer_axis(-1)
    s.step(1, threads=1)
    pickle.loads(pickle.dumps(s))


def test_masked_values_are_refused():
    s = dempar.settle(4, 2)
    with pytest.raises(ValueError, match=r"positions\[0, 0\] is masked"):
        s.positions = np.ma.masked_array(s.positions, mask=True)
    with pytest.raises(ValueError, match=r"gravity\[1\] is masked"):
        s.gravity = np.ma.masked_array([0.0, 0.0, -1.0], mask=[0, 1, 0])


def test_forces_beyond_double_precision_are_an_error():
    """compute_forces returned inf and NaN without a word."""
    s = ParticleSystem([[0, 0, 0], [1.6, 0, 0]], 1.0, 1e50, [[1e-3, 0, 0], [-1e-3, 0, 0]],
                       contact=ContactModel(kn=1.0, gamma_n=1e300), dt=2.5e-301)
    with pytest.raises(ValueError, match="not finite"):
        s.compute_forces(threads=1)


@pytest.mark.parametrize("kw, words", [(dict(skin="abc"), "skin must be"),
                                       (dict(skin=None), "skin must be"),
                                       (dict(radius_range=(1e200, 1e200)), "beyond 1e100")])
def test_random_dense_names_bad_arguments(kw, words):
    with pytest.raises(ValueError, match=words):
        dempar.random_dense(50, **kw)
    dempar.random_dense(50, fill=np.float32(0.3))


def test_an_overlap_through_a_periodic_face_says_so():
    """A lattice wider than its periodic box was refused as 'particles 0 and 4 overlap'
    with no word that they touch through the face."""
    with pytest.raises(dempar.OverlapError, match="touch across the periodic x face"):
        ParticleSystem([[0.3, 1, 1], [4.5, 1, 1]], 0.5, 1.0, box=Box(Periodic(0, 4.5)),
                       contact=C, dt=1e-3)
    with pytest.raises(dempar.OverlapError) as e:
        ParticleSystem([[1.0, 1, 1], [1.3, 1, 1]], 0.5, 1.0, box=Box(Periodic(0, 4.5)),
                       contact=C, dt=1e-3)
    assert "across" not in str(e.value)


def test_far_walls_build_quietly_and_their_volume_is_refused():
    """Walls at +-1e200 warned of an overflow in the build's wall check, and
    pressure_tensor() divided by an infinite volume: pressure 0."""
    import warnings as w
    box = Box(*[Walls(-1e200, 1e200)] * 3)
    with w.catch_warnings():
        w.simplefilter("error")
        s = ParticleSystem([[0.0, 0.0, 0.0], [0.9, 0.0, 0.0]], 0.5, 1.0, box=box, contact=C,
                           dt=1e-3)
    with pytest.raises(ValueError, match=r"volume overflows \(inf\); give the volume"):
        s.pressure_tensor()
    assert s.pressure_tensor(volume=8.0)["pressure"] > 0
