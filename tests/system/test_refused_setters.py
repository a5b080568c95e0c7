"""A refused setter or call on a built system changes nothing: state, forces,
counters and the run that follows are as if it had not been tried."""

import pickle

import numpy as np
import pytest

import dempar
import dempar.reference
import dempar.schedule
from dempar import Box, ContactModel, ParticleSystem, Periodic, SimulationError, Walls

from tests.helpers import failed_pair, make

C = ContactModel(2000.0, 50.0)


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
    # the expert interface: these would read past a tuple's end or a per-thread array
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
    # C int arguments take integers only, not 1.5 or True
    (lambda s: s.engine.run(1.5, 4, 1), ["nsteps", "1.5"]),
    (lambda s: s.engine.run(1, 4, True), ["threads", "True"]),
    (lambda s: s.engine.schedule(4.0, 2), ["method", "4.0"]),
])
def test_bad_calls_change_nothing(call, words):
    """A refused call (step, compute_forces, a setter, the schedule tools, the Engine's
    expert calls) names what is wrong and leaves state, forces, counters and the
    engine as they were."""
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


def test_a_refused_positions_set_after_a_failed_step_changes_nothing():
    """On a system whose last step failed, refused (overlapping) positions leave the
    failed state exactly as it was, with the OverlapError of the new positions; the
    system stays refused until valid positions and velocities are set."""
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
    """After refused positions, the forces on show are still compute_forces's result,
    not the last step's (which differ: their dashpot saw half-step velocities)."""
    s = make(positions=[[0.5, 0.5, 0.5], [1.4, 0.5, 0.5]], velocities=[[1.0, 0, 0], [0, 0, 0]])
    s.step(3)
    stepped = s.forces
    shown = s.compute_forces().copy()
    assert not np.array_equal(shown, stepped)
    with pytest.raises(dempar.OverlapError):
        s.positions = [[0.5, 0.5, 0.5], [0.6, 0.5, 0.5]]
    assert np.array_equal(s.forces, shown)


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
    """compute_forces shows the forces of the state as it is, but the next step starts
    from the forces the last step left (its dashpot saw half-step velocities): the
    trajectory, and a copy's, are bit for bit those of a system never queried."""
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


def test_an_interrupted_positions_set_changes_nothing(monkeypatch):
    """A KeyboardInterrupt as the positions setter's rebuild returns leaves the whole
    state (positions, forces and their validity) as before the call."""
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


def test_masked_values_are_refused():
    """Masked arrays are refused by the setters, naming the first masked entry."""
    s = dempar.settle(4, 2)
    with pytest.raises(ValueError, match=r"positions\[0, 0\] is masked"):
        s.positions = np.ma.masked_array(s.positions, mask=True)
    with pytest.raises(ValueError, match=r"gravity\[1\] is masked"):
        s.gravity = np.ma.masked_array([0.0, 0.0, -1.0], mask=[0, 1, 0])


def test_periodic_coordinates_far_outside_the_box_are_wrapped():
    """A coordinate several box lengths outside a periodic box, given to the setter or
    reached by a very fast sphere, is wrapped into the box, and its contacts count."""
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


def test_a_failure_after_a_model_setter_stays_refused():
    """After a failed step, the gravity, contact and dt setters leave the failure in
    place: copy, get_state and pickle refuse the state and step does not step on;
    from_state refuses the failed state's overlapping x."""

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


def test_new_velocities_do_not_clear_a_failure_of_the_positions():
    """New velocities do not clear an overlap failure (pickle, copy and get_state
    still refuse, step does not step on); new positions that remove it do."""

    s = failed_pair()
    s.velocities = [[0, 0, 0], [0, 0, 0]]
    for call in (lambda: pickle.dumps(s), s.copy, s.get_state):
        with pytest.raises(ValueError, match="the last step failed"):
            call()
    with pytest.raises(SimulationError, match="not stepped"):
        s.step(1, threads=1)
    # new positions fix it
    s.positions = [[0, 0, 0], [2.0, 0, 0]]
    pickle.loads(pickle.dumps(s)).step(10, threads=1)
