"""Bad input is refused with a message naming the field, before any state changes."""

import numpy as np
import pytest

import dempar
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
])
def test_bad_calls_change_nothing(call, words):
    s = make(velocities=[[1.0, 0, 0], [0, 0, 0]])
    s.step(10)
    before = (s.positions, s.velocities, s.steps_done)
    with pytest.raises(ValueError) as e:
        call(s)
    for w in words:
        assert w in str(e.value)
    assert np.array_equal(s.positions, before[0]) and np.array_equal(s.velocities, before[1])
    assert s.steps_done == before[2]


def test_omp_num_threads_zero_is_an_error(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "0")
    with pytest.raises(ValueError, match="OMP_NUM_THREADS"):
        dempar.resolve_threads(None)


def test_escape_through_wall_reports_step_and_particle():
    # a fast particle tunnels through the floor in one step
    s = make(positions=[[0.5, 0.5, 0.6], [3.0, 3.0, 3.0]], velocities=[[0, 0, -400.0], [0, 0, 0]],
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
import dempar, pytest
for k in (100, 2000, 5000):
    s = dempar.settle(size="small")
    v = s.velocities.copy()
    v[k] = [0.0, 0.0, -(s.positions[k, 2] + 0.6) / s.dt]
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


def test_out_of_memory_anywhere_raises_and_recovers():
    """Fail each array growth of a build and step sequence in turn (fault injection).

    Every failure must raise MemoryError, and the system must go on afterwards with
    forces equal to the serial reference: capacities raised before a failed growth
    must not be trusted, nor a half-built list.
    """
    _survives("""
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
    K.fail_allocations(k)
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
