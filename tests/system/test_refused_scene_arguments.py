"""The scene generators (settle, settle_positions, random_dense) refuse arguments
they cannot honour, naming the argument."""


import numpy as np
import pytest

import dempar



@pytest.mark.parametrize("kw, words", [
    (dict(nx=2**31), "above the"),                 # before any allocation
    (dict(nx=5, nz=6 * 10**6), "above the"),
    (dict(nx=5.9), "nx must be an integer"),       # not rounded
    (dict(nz=2.5), "nz must be an integer"),
    (dict(nz=True), "nz must be an integer"),
    (dict(nx=None), "nx must be an integer"),
    (dict(nx=3), "nx must be >= 4"),               # names nx, not the box length
    (dict(nx=0), "nx must be >= 4"),
    (dict(friction=0.3), "friction is a flag"),    # not a Coulomb coefficient
    (dict(seed=-1), "seed"),
    (dict(size=["small"]), "size"),
])
def test_settle_arguments(kw, words):
    """settle refuses sizes beyond a system, non-integer or too small counts, a
    friction that is not a flag, a negative seed and an unknown size, before
    allocating anything."""
    with pytest.raises(ValueError, match=words):
        dempar.settle(**kw)


@pytest.mark.parametrize("kw, words", [
    (dict(spacing=0.0), "spacing"), (dict(spacing=np.nan), "spacing"),
    (dict(jitter=-1.0), "jitter"), (dict(jitter=np.nan), "jitter"),
])
def test_settle_positions_arguments(kw, words):
    """settle_positions refuses a spacing that is not positive and finite and a
    jitter that is negative or nan."""
    from dempar.scenes import settle_positions

    with pytest.raises(ValueError, match=words):
        settle_positions(2, 2, **kw)


def test_random_dense_refuses_more_particles_than_a_system_holds():
    """random_dense refuses more particles than a system holds, before placing any."""
    with pytest.raises(ValueError, match="above the"):
        dempar.random_dense(10**9)


@pytest.mark.parametrize("kw, words", [
    (dict(box_length=1e308), "box_length"),            # not an OverflowError
    (dict(velocity_scale=-1.0), "velocity_scale"),     # not numpy's "scale < 0"
    (dict(periodic="yes"), "3 flags"),
    (dict(periodic=(0.5, "", None)), "3 flags"),
])
def test_random_dense_refuses_what_it_cannot_make(kw, words):
    """random_dense names a box length that overflows, a negative velocity scale and
    periodic flags that are not 3 flags."""
    with pytest.raises(ValueError, match=words):
        dempar.random_dense(10, **kw)


@pytest.mark.parametrize("kw, words", [(dict(skin="abc"), "skin must be"),
                                       (dict(skin=None), "skin must be"),
                                       (dict(radius_range=(1e200, 1e200)), "beyond 1e100")])
def test_random_dense_names_bad_arguments(kw, words):
    """random_dense names a skin that is not a number and radii beyond 1e100, and
    takes a numpy float32 fill."""
    with pytest.raises(ValueError, match=words):
        dempar.random_dense(50, **kw)
    dempar.random_dense(50, fill=np.float32(0.3))


@pytest.mark.parametrize("kw, words", [
    (dict(n=-1), ["n", "-1"]),
    (dict(n=5, radius_range=(0.5, 0.1)), ["radius_range"]),
    (dict(n=5, radius_range=(True, True)), ["radius_range must be two numbers"]),   # not 1.0
    (dict(n=5, fill=0.9), ["fill", "0.9"]),
    (dict(n=5, box_length=float("nan")), ["box_length"]),
])
def test_random_dense_refuses_bad_arguments(kw, words):
    """random_dense names a negative n, a reversed or boolean radius range, a fill too
    high and a nan box length."""
    with pytest.raises(ValueError) as e:
        dempar.random_dense(**kw)
    for w in words:
        assert w in str(e.value)


def test_settle_positions_refuses_a_jitter_that_loses_the_lattice():
    """A jitter too large for the lattice (1e308) is refused, with its size in
    half-spacings, before the random draw."""
    with pytest.raises(ValueError, match="jitter = 1e.308 is over 10.6 half-spacings"):
        dempar.scenes.settle_positions(2, 1, jitter=1e308)


def test_random_dense_fill_the_placement_cannot_reach_names_fill():
    """A fill beyond what random placement reaches (0.6 of 150 polydisperse spheres)
    is refused at once, naming fill; 0.5 of monodisperse spheres is placed."""
    with pytest.raises(ValueError, match=r"fill = 0.6 is beyond what random placement"):
        dempar.random_dense(150, fill=0.6)
    assert dempar.random_dense(300, fill=0.5, radius_range=(0.5, 0.5)).n == 300


def test_random_dense_tiny_spheres_in_a_skin_sized_box():
    """Spheres tiny against the skin are placed (the placement grid is capped, not a
    cell per 2 r_max of the box), with a warning that the skin is many diameters."""
    with pytest.warns(RuntimeWarning, match="skin"):      # 0.2 is 1e5 diameters
        s = dempar.random_dense(50, radius_range=(1e-6, 1e-6))
    assert s.n == 50
