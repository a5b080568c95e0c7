"""The scene generators (settle, settle_positions, random_dense) refuse arguments
they cannot honour, naming the argument."""


import numpy as np
import pytest

import dempar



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


@pytest.mark.parametrize("kw, words", [
    (dict(box_length=1e308), "box_length"),            # OverflowError (34, ...)
    (dict(velocity_scale=-1.0), "velocity_scale"),     # numpy's "scale < 0"
    (dict(periodic="yes"), "3 flags"),
    (dict(periodic=(0.5, "", None)), "3 flags"),
])
def test_random_dense_refuses_what_it_cannot_make(kw, words):
    with pytest.raises(ValueError, match=words):
        dempar.random_dense(10, **kw)


@pytest.mark.parametrize("kw, words", [(dict(skin="abc"), "skin must be"),
                                       (dict(skin=None), "skin must be"),
                                       (dict(radius_range=(1e200, 1e200)), "beyond 1e100")])
def test_random_dense_names_bad_arguments(kw, words):
    with pytest.raises(ValueError, match=words):
        dempar.random_dense(50, **kw)
    dempar.random_dense(50, fill=np.float32(0.3))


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
