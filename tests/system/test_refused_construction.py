"""A ParticleSystem or ContactModel is built from valid input only: bad input is
refused with a message naming the field (and the particle, where there is one)."""

import re
import warnings

import numpy as np
import pytest

import dempar
from dempar import Box, ContactModel, ParticleSystem, Periodic, Walls

from tests.helpers import make, survives

C = ContactModel(2000.0, 50.0)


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
    # m_i m_j / (m_i + m_j) would overflow to inf and give NaN forces: refused
    (dict(masses=[1e160, 1e160]), ["masses[0]", "rescale"]),
    (dict(radii=[0.5, 1e-80]), ["radii[1]", "rescale"]),
    (dict(gravity=(0.0, 0.0, 0.0, -1.0)), ["gravity", "3 components"]),
    # booleans and complex numbers are not real numbers, even where numpy converts them
    (dict(positions=[[0.5 + 1j, 0.5, 0.5], [1.6, 0.5, 0.5]]), ["positions", "complex"]),
    (dict(masses=[True, True]), ["masses", "booleans"]),
    # also mixed in a list of numbers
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
    """Each bad argument is refused with a ValueError naming the field and the entry."""
    with pytest.raises(ValueError) as e:
        make(**kw)
    for w in words:
        assert w in str(e.value)


def test_bad_contact_model():
    """A negative stiffness or friction coefficient is refused, naming it."""
    with pytest.raises(ValueError, match="kn"):
        ContactModel(-1.0, 50.0)
    with pytest.raises(ValueError, match="friction"):
        ContactModel(1.0, 50.0, friction=-0.5)


@pytest.mark.parametrize("kw, words", [
    (dict(gravity=(0, 0, -1e305)), "gravity"),                 # at build, not as 'too fast'
    (dict(box=Box(z=Walls(lo=-1e305))), "box.z.lo"),             # not an overflow warning
    (dict(dt=np.timedelta64(1, "ms")), "dt must be a number"),  # not a TypeError
])
def test_scalars_beyond_what_a_step_takes_are_refused(kw, words):
    """A gravity or wall position a step would overflow, and a dt that is not a
    number, are refused when the system is built."""
    with pytest.raises(ValueError, match=re.escape(words)):
        make(**kw)


def test_the_tangential_bound_of_a_huge_gamma_t_does_not_underflow_to_zero():
    """The stable dt 1 / (3.5 gamma_t) of gamma_t = 1e308 is computed without
    underflow, and a stiffness that is a time span is refused."""
    c = ContactModel(2000.0, 50.0, 0.5, 1e308)
    assert c.max_stable_dt(1.0) == pytest.approx(1.0 / 3.5e308, rel=1e-12)
    with pytest.raises(ValueError, match="must be a number"):
        ContactModel(np.timedelta64(2000, "s"), 50.0)


@pytest.mark.parametrize("kw, words", [
    (dict(kn=np.float32(2000.0)), None),           # numpy scalars are numbers
    (dict(kn=np.int64(2000)), None),
    (dict(kn=True), "kn must be a number"),        # not 1
    (dict(friction=True), "friction must be a number"),   # not Coulomb 1
    (dict(gamma_t="1", friction=0.5), "gamma_t must be a number"),   # not a TypeError
    (dict(kn=10**400), "does not fit a double"),   # not an OverflowError
    # refused, as a scene file refuses it, rather than ignored
    (dict(gamma_t=3.0), "gamma_t = 3 is only used with friction > 0"),
])
def test_contact_model_numbers(kw, words):
    """ContactModel takes numpy scalars as floats and refuses booleans, strings,
    integers beyond a double and a gamma_t it would not use."""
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
    (dict(box=Box(z=Walls(lo="0"))), "box.z.lo"),  # not a TypeError
    (dict(box=Box(x=Periodic("0", "10"))), "box.x.lo"),   # strings are not numbers
    (dict(gravity=(0, 0, "-1")), r"gravity\[2\]"),
    (dict(gravity=(0, 0, True)), r"gravity\[2\]"),
    (dict(gravity=(0, 0, 10**400)), "does not fit"),
    (dict(masses=None, density=True), "density"),
])
def test_system_numbers(kw, words):
    """The system takes numpy scalars and refuses booleans, strings and integers
    beyond a double in its scalar and vector arguments, naming the entry."""
    if words is None:
        make(**kw).step(1)
    else:
        with pytest.raises(ValueError, match=words):
            make(**kw)


@pytest.mark.parametrize("m", [0, -1.0, np.nan, np.inf, "1"])
def test_contact_formulas_check_the_mass(m):
    """contact_time, max_stable_dt and restitution take a positive finite mass only:
    0, a negative, nan, inf and a string are a ValueError, not a division by zero, a
    math domain error or a nan result."""
    for f in (C.contact_time, C.max_stable_dt, C.restitution):
        with pytest.raises(ValueError):
            f(m)
    with pytest.raises(ValueError):           # half of it rounds to 0
        C.max_stable_dt(5e-324)


def test_stable_dt_of_extreme_stiffness_and_mass():
    """max_stable_dt stays positive and finite where kn / m overflows or underflows."""
    assert 0 < ContactModel(1e308, 50.0).max_stable_dt(2.0) < 1e-150
    s = ParticleSystem([[0.0, 0, 0]], [0.5], [1e150], contact=ContactModel(1e-200, 0.0), dt=1e-3)
    assert s.max_stable_dt() > 1e100


@pytest.mark.parametrize("value, words", [
    ("0.5", "strings"), (["1", "1"], "strings"), (np.array([b"1", b"1"]), "bytes"),
    (np.array([True, 1.0], dtype=object), "objects that are not real numbers"),
    # a date and a time span in an object array
    (np.array([np.datetime64("2020-01-01"), 1.0], dtype=object), "objects that are not real"),
    (np.array([np.timedelta64(1, "s"), 1.0], dtype=object), "objects that are not real"),
    (np.array(["2020-01-01", "2020-01-02"], dtype="M8[s]"), "dates"),
    (np.array([1, 2], dtype="m8[s]"), "time spans"),
])
def test_arrays_of_non_numbers_are_refused(value, words):
    """Strings, bytes, booleans, dates and time spans are refused where real numbers
    are expected, even where numpy would convert them."""
    with pytest.raises(ValueError, match=f"radii: expected real numbers, got {words}"):
        make(radii=value)
    s = make()
    with pytest.raises(ValueError, match="expected real numbers"):
        s.velocities = np.array([["1", "0", "0"], ["0", "0", "0"]])


def test_read_only_arrays_are_accepted():
    """Read-only arrays are taken by the constructor, the setters and from_state,
    and are left as they were."""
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


def test_overlaps_raise_one_public_error_that_names_the_pair():
    """The constructor, the positions setter and from_state raise one public
    OverlapError (a ValueError) that names the pair and the depth."""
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


def test_overlap_found_while_the_list_grows_is_reported_cleanly():
    """An overlap found while the neighbour list grows is reported as an OverlapError
    with the list's buffers intact (run in a fresh interpreter: a memory error fails
    the test)."""
    survives("""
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


def test_an_overlap_through_a_periodic_face_says_so():
    """An overlap through a periodic face says so; one inside the box does not."""
    with pytest.raises(dempar.OverlapError, match="touch across the periodic x face"):
        ParticleSystem([[0.3, 1, 1], [4.5, 1, 1]], 0.5, 1.0, box=Box(Periodic(0, 4.5)),
                       contact=C, dt=1e-3)
    with pytest.raises(dempar.OverlapError) as e:
        ParticleSystem([[1.0, 1, 1], [1.3, 1, 1]], 0.5, 1.0, box=Box(Periodic(0, 4.5)),
                       contact=C, dt=1e-3)
    assert "across" not in str(e.value)


def test_far_walls_build_quietly_and_their_volume_is_refused():
    """Walls at +-1e200 build without a warning; pressure_tensor() refuses their
    overflowing volume and asks for one."""
    box = Box(*[Walls(-1e200, 1e200)] * 3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = ParticleSystem([[0.0, 0.0, 0.0], [0.9, 0.0, 0.0]], 0.5, 1.0, box=box, contact=C,
                           dt=1e-3)
    with pytest.raises(ValueError, match=r"volume overflows \(inf\); give the volume"):
        s.pressure_tensor()
    assert s.pressure_tensor(volume=8.0)["pressure"] > 0


def test_a_periodic_length_that_overflows_is_refused():
    """A periodic axis whose length overflows (-1e308..1e308: both ends finite) is
    refused as not of finite length."""
    with pytest.raises(ValueError, match="finite length"):
        ParticleSystem([[1.0, 1, 1], [1.95, 1, 1]], [0.5, 0.5], [1.0, 1.0],
                       box=Box(x=Periodic(-1e308, 1e308)), contact=C, dt=1e-3)


def test_periodic_positions_come_back_as_stored():
    """Centres inside a periodic box far from the origin come back exactly as stored
    (not rounded to the size of lo by re-wrapping), and can be set back."""
    for lo in (-1e6, -1e12, -1e17):
        s = ParticleSystem([[1.0, 1, 1], [1.95, 1, 1]], [0.5, 0.5], [1.0, 1.0],
                           box=Box(x=Periodic(lo, -lo)), contact=C, dt=1e-3)
        assert s.positions[:, 0].tolist() == [1.0, 1.95]
        s.positions = s.positions                  # no overlap from rounding, even at 1e17


def test_coordinates_far_from_the_origin_warn():
    """Coordinates where a double resolves a large part of a diameter (1/8 at 1e15)
    warn; those of a box near the origin do not."""
    with pytest.warns(RuntimeWarning, match="coordinates reach"):
        make(box=Box(x=Periodic(1e15, 1e15 + 10.0)),
             positions=[[1e15 + 0.5, 0.5, 0.5], [1e15 + 1.6, 0.5, 0.5]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make(positions=[[1e4 + 0.5, 0.5, 0.5], [1e4 + 1.6, 0.5, 0.5]])   # 2e-12 of a diameter
