"""A step that cannot go on stops with a SimulationError that names the step, the
particles and the reason; the state stays finite and a failed system is not
stepped on until it is repaired."""

import _thread
import signal
import threading

import numpy as np
import pytest

import dempar
from dempar import Box, ContactModel, ParticleSystem, Periodic, SimulationError, Walls

from tests.helpers import make, survives

C = ContactModel(2000.0, 50.0)


def test_escape_through_wall_reports_step_and_particle():
    """A sphere through a wall stops the run with reason 'escaped', its step and its
    particle, and finite positions."""
    # a fast particle tunnels through the floor in one step
    s = make(positions=[[0.5, 0.5, 0.6], [3.0, 3.0, 3.0]], velocities=[[0, 0, -900.0], [0, 0, 0]],
             box=Box(z=Walls(lo=0.0)), gravity=(0, 0, 0))
    with pytest.raises(SimulationError) as e:
        s.step(100)
    assert e.value.reason == "escaped" and e.value.particles == (0,)
    assert e.value.step == s.steps_done and "particle 0" in str(e.value)
    assert np.isfinite(s.positions).all()


def test_violent_impact_reports_overlap():
    """Two spheres driven past half a radius into each other stop the run with reason
    'overlap' and the pair, with finite velocities."""
    s = make(positions=[[0.5, 0.5, 0.5], [1.8, 0.5, 0.5]], velocities=[[60.0, 0, 0], [-60.0, 0, 0]],
             box=Box(), gravity=(0, 0, 0))
    with pytest.raises(SimulationError) as e:
        s.step(200)
    assert e.value.reason == "overlap" and set(e.value.particles) == {0, 1}
    assert np.isfinite(s.velocities).all()


@pytest.mark.parametrize("method", ["private", "multicolour"])
def test_escape_during_a_rebuild_is_reported_cleanly(method):
    """A particle that crosses a wall in the step that rebuilds the lists is reported
    as crossing the wall, with the sort and the list build done within their tables
    (fresh interpreter: a memory error fails the test)."""
    survives(f"""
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
    survives(f"""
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


def test_positions_on_a_periodic_axis_stay_below_hi():
    """Positions a hair below lo of a periodic axis come back in [lo, hi), where
    lo + (x - lo) mod L would round up to hi."""
    box = Box(Periodic(0, 8.0), Periodic(0, 8.0), Periodic(0, 8.0))
    s = ParticleSystem([[1e-17, 4, 4], [4, 2, 4]], [0.5, 0.5], [1, 1], [[-1.1e-13, 0, 0], [0, 0, 0]],
                       box=box, contact=C, dt=1e-3)
    s.step(1)
    assert s.engine.state_arrays()["x"][:, 0].min() < 0      # not wrapped until a rebuild
    assert ((s.positions >= 0.0) & (s.positions < 8.0)).all()


def test_ctrl_c_stops_a_long_step_and_the_count_matches_the_state():
    """Ctrl-C stops a long step() between two whole steps (the kernels run in batches),
    and steps_done and time match the state it leaves; the system then goes on."""
    s = ParticleSystem([[0.0, 0.0, 0.0]], [0.5], [1.0], [[1.0, 0.0, 0.0]], contact=C, dt=0.001)
    # a process started in the background inherits SIGINT ignored, and then
    # interrupt_main does nothing: install Python's handler for the test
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


def test_several_failures_in_one_step_give_one_report_on_any_team():
    """One step with a sphere too fast and two through the floor gives one report,
    the same for every method and thread count: the lowest (code, particle)."""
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


def test_forces_beyond_double_precision_are_an_error():
    """compute_forces refuses forces that overflow double precision, naming the cause."""
    s = ParticleSystem([[0, 0, 0], [1.6, 0, 0]], 1.0, 1e50, [[1e-3, 0, 0], [-1e-3, 0, 0]],
                       contact=ContactModel(kn=1.0, gamma_n=1e300), dt=2.5e-301)
    with pytest.raises(ValueError, match="not finite"):
        s.compute_forces(threads=1)


def test_two_python_threads_on_one_system_take_turns():
    """The kernels release the GIL, and calls from two Python threads on one system
    are serialised: the result is that of the same steps made in one thread."""
    survives("""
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


def test_a_failed_system_is_not_stepped_on():
    """A system whose last step failed is not stepped again ('not stepped', the same
    reason and particles, nothing moved) until its state is repaired."""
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


def test_an_overlap_names_its_pair_the_same_way_for_every_method():
    """An overlap names its pair lower id first, whichever side a method's loop
    reaches first, for every method."""
    g = np.stack(np.meshgrid(*[np.arange(4) * 1.5] * 3, indexing="ij"), -1).reshape(-1, 3)
    v = np.zeros_like(g)
    v[5] = (0.0, 0.0, -400.0)                      # down onto particle 4
    for m in dempar.METHODS:
        s = ParticleSystem(g, np.full(64, 0.5), np.ones(64), v, contact=C, dt=1e-3)
        with pytest.raises(SimulationError) as e:
            s.step(50, m, 2)
        assert e.value.particles == (4, 5) and "particles 4 and 5" in str(e.value), m


@pytest.mark.parametrize("method", ["private", "multicolour", "critical"])
def test_an_escape_names_its_particle_when_the_same_step_reorders(method):
    """The escape is found by the drift, before that step's rebuild reorders the rows;
    the report names the sphere that escaped, not the one that takes its row."""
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
    """A sphere that would move more than the smallest diameter in one step (two that
    would pass through each other between two contact tests) stops the run as
    'too fast'; a drift just under it is stepped."""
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
    """A wall overlap deeper than half the radius (a centre on the wall included,
    where the normal is undefined) is refused at build and by the setter, and stops a
    run as 'wall overlap', as a pair's overlap does at half the smaller radius."""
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
    """Near the top of the double range a step that would move a sphere more than a
    diameter stops as 'too fast' before a position becomes infinite; positions and
    velocities beyond +-1e300 are refused at build."""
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
