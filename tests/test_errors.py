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
