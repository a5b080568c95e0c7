"""The kernels' Engine, the thread count and the schedule model refuse what would
crash them or give a wrong result, and allocation failures raise and recover.

Engine is the expert interface under ParticleSystem: built by hand it must still
refuse arrays and arguments that would make the compiled code read past its
buffers.  Cases that could crash the interpreter run in a fresh one
(``helpers.survives``).
"""

import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

import dempar
import dempar.schedule
from dempar import ContactModel, SimulationError

from tests.helpers import failed_pair, make, survives


def test_frictional_set_forces_needs_torques_before_it_writes():
    """A frictional engine's set_forces needs torques of the same shape, and refuses
    before it writes any force."""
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
    """Engine built by hand refuses what would crash the kernels: axis tuples shorter
    than 3, non-finite positions, bad radii or skin, a periodic axis of fewer than 3
    cells, friction without angular velocities, and bad fixed masks."""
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
    """OMP_NUM_THREADS=0 is an error naming the variable, not 'all cores'."""
    monkeypatch.setenv("OMP_NUM_THREADS", "0")
    with pytest.raises(ValueError, match="OMP_NUM_THREADS"):
        dempar.resolve_threads(None)


@pytest.mark.parametrize("value", ["2_0", "\u0663", "4.5", "2,", ",2"])
def test_omp_num_threads_is_read_as_the_runtime_reads_it(monkeypatch, value):
    """OMP_NUM_THREADS is refused where libgomp refuses it: '2_0' and an Arabic-Indic
    digit (which Python's int() takes), '4.5', '2,' and ',2'."""
    monkeypatch.setenv("OMP_NUM_THREADS", value)
    with pytest.raises(ValueError, match="OMP_NUM_THREADS"):
        dempar.resolve_threads(None)


@pytest.mark.parametrize("value, threads", [("3,1", 3), (" 3 ", 3), ("3, 1", 3)])
def test_omp_num_threads_lists_libgomp_takes(monkeypatch, value, threads):
    """A list of thread counts (one per nesting level) gives its first, as libgomp."""
    monkeypatch.setenv("OMP_NUM_THREADS", value)
    assert dempar.resolve_threads(None) == threads


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 usable CPUs")
def test_thread_binding_does_not_shrink_the_core_count():
    """With OMP_PROC_BIND set, libgomp binds the main thread to one CPU when the
    kernels load; the usable core count and the default thread count are still those
    of the process's affinity before the import (bench/run_scaling.sh sets it)."""
    code = ("import os; before = len(os.sched_getaffinity(0)); import dempar; "
            "print(before, dempar.threads.usable_cores(), dempar.resolve_threads(None))")
    env = dict(os.environ, OMP_PROC_BIND="close", OMP_PLACES="cores")
    env.pop("OMP_NUM_THREADS", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out[0] == out[1] == out[2], out


@pytest.mark.parametrize("cost", [np.nan, -1.0, np.inf, "x", None])
@pytest.mark.parametrize("name", ["lock_cost", "touch_cost"])
def test_model_costs_are_checked(cost, name):
    """speedup_bound's lock and touch costs must be finite non-negative numbers: nan,
    -1, inf, a string and None are a ValueError naming the cost."""
    s = dempar.settle(4, 2)
    with pytest.raises(ValueError, match=name):
        dempar.schedule.speedup_bound(s, "critical", 2, **{name: cost})


@pytest.mark.parametrize("only", [False, True], ids=["the rest fail", "one fails"])
def test_out_of_memory_anywhere_raises_and_recovers(only):
    """Fail each array growth of a build and step sequence in turn (fault injection).

    Every failure must raise MemoryError, and the system must go on afterwards with
    forces equal to the serial reference: capacities raised before a failed growth
    must not be trusted, nor a half-built list.  With ``only`` the failed growth is
    the only one, so the MemoryError must come from that growth itself, not from a
    later one.
    """
    survives(f"""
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
    """A periodic box billions of cells wide is simulated: its cell counts are capped
    like open axes' (with wider cells), within 8 n + 4096 cells in all."""
    survives(f"""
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


def test_an_engine_that_was_never_built_or_is_built_twice_is_refused():
    """An Engine made by __new__ alone refuses every call ('not built'), and a second
    __init__ is refused ('already built'), leaving the first state in use."""
    s = make()
    E = type(s.engine)
    survives("""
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


def test_take_state_refuses_none_and_keeps_both_engines_usable():
    """take_state(None) is a TypeError; take_state swaps two engines' whole states and
    both stay usable."""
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


def test_new_positions_on_a_failed_system_out_of_memory_change_nothing():
    """A MemoryError in the positions setter of a failed system leaves the positions
    and the failure as they were; the set succeeds once memory is there."""
    from dempar import _kernels as K

    s = failed_pair()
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
    """A MemoryError inside a step leaves a failed system: the next step raises
    'out of memory' and copy() refuses the half-done state."""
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


def test_a_forced_outer_axis_is_refused_where_it_could_not_be_restored():
    """A system with force_outer_axis set refuses to pickle (a copy could not restore
    the setting); cleared, it pickles and steps."""

    s = dempar.random_dense(300, seed=1)
    s.engine.force_outer_axis(0)
    s.step(20, threads=1)
    with pytest.raises(ValueError, match=r"force_outer_axis\(0\) is set"):
        pickle.dumps(s)
    s.engine.force_outer_axis(-1)
    s.step(1, threads=1)
    pickle.loads(pickle.dumps(s))
