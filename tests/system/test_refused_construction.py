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


def test_overlaps_raise_one_public_error_that_names_the_pair():
    """The constructor's overlap surfaced as the private class system._Overlap, the
    setter's and from_state's as a bare ValueError, with no pair to read."""
    with pytest.raises(dempar.OverlapError) as e:
        make(positions=[[0.5, 0.5, 0.5], [0.52, 0.5, 0.5]])
    assert e.value.particles == (0, 1) and e.value.depth == pytest.approx(0.98)
    assert type(e.value).__module__ == "dempar.system" and isinstance(e.value, ValueError)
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
    """An overlap reported mid-build once dropped a buffer's entries (their rows still
    counted), and the list's placement wrote past its end."""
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
    box = Box(*[Walls(-1e200, 1e200)] * 3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = ParticleSystem([[0.0, 0.0, 0.0], [0.9, 0.0, 0.0]], 0.5, 1.0, box=box, contact=C,
                           dt=1e-3)
    with pytest.raises(ValueError, match=r"volume overflows \(inf\); give the volume"):
        s.pressure_tensor()
    assert s.pressure_tensor(volume=8.0)["pressure"] > 0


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


def test_coordinates_far_from_the_origin_warn():
    """At 1e15 a double resolves 1/8: a unit sphere's position read back rounded, and
    a step's displacement below half of that was lost without a word."""
    with pytest.warns(RuntimeWarning, match="coordinates reach"):
        make(box=Box(x=Periodic(1e15, 1e15 + 10.0)),
             positions=[[1e15 + 0.5, 0.5, 0.5], [1e15 + 1.6, 0.5, 0.5]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make(positions=[[1e4 + 0.5, 0.5, 0.5], [1e4 + 1.6, 0.5, 0.5]])   # 2e-12 of a diameter
