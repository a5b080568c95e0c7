"""Rotation of spheres of several radii and masses: each spin kick divides by the
sphere's own moment of inertia, I = 0.4 m r^2 (solid spheres, LAMMPS fix nve/sphere).

When every sphere has one radius and one mass the kernels take a shared rotational
kick factor; any difference in radius or mass sends the kicks to the per-particle
path (``uniform_inertia`` false), which these tests pin without needing LAMMPS:
a known torque gives dw = tau dt / (2 I) per half kick, every step of a frictional
polydisperse bed obeys w' = w + (tau + tau') dt / (2 I), and spheres of different
sizes that start sliding all end rolling at 5/7 of their speed.
"""

import numpy as np
import pytest

import dempar
from dempar import Box, ContactModel, ParticleSystem, Walls

FRICTION = ContactModel(2000.0, 50.0, friction=0.5)


def inertia(s):
    """(N,) moments of inertia of solid spheres, 0.4 m r^2, in the user's order."""
    return 0.4 * s.masses * s.radii ** 2


def _spread(n):
    """n centres 3 apart on a line: no two spheres of radius < 1.5 touch."""
    x = np.zeros((n, 3))
    x[:, 0] = 3.0 * np.arange(n)
    return x


@pytest.mark.parametrize("radii, masses", [
    ([0.5, 0.2, 0.9, 0.35], [1.0, 1.0, 1.0, 1.0]),       # radii differ, one mass
    ([0.5, 0.5, 0.5, 0.5], [1.0, 0.1, 7.0, 2.5]),         # masses differ, one radius
    ([0.5, 0.2, 0.9, 0.35], [1.0, 0.1, 7.0, 2.5]),        # both differ
])
def test_a_known_torque_spins_each_sphere_by_its_own_inertia(radii, masses):
    """Free spheres (no contact, wall or gravity) given torques tau: one step's first
    half kick turns them by dw = tau dt / (2 * 0.4 m r^2), sphere by sphere."""
    n, dt = len(radii), 1e-3
    s = ParticleSystem(_spread(n), radii, masses, contact=FRICTION, gravity=(0, 0, 0), dt=dt)
    s.step(1, threads=1)                               # forces of the state are in place
    assert np.array_equal(s.angular_velocities, np.zeros((n, 3)))
    rng = np.random.default_rng(0)
    tau = rng.uniform(-2.0, 2.0, (n, 3))
    s.engine.set_forces(np.zeros((n, 3)), tau)
    s.step(1, threads=1)                               # no contact: the second half kick adds 0
    expected = tau * (0.5 * dt) / inertia(s)[:, None]
    np.testing.assert_allclose(s.angular_velocities, expected, rtol=1e-13, atol=0)
    # the translational kicks are untouched by the torques
    assert np.array_equal(s.velocities, np.zeros((n, 3)))


@pytest.mark.parametrize("method, threads", [("private", 1), ("multicolour", 2), ("full-list", 3)])
def test_every_step_of_a_polydisperse_bed_kicks_spins_by_each_sphere_s_inertia(method, threads):
    """A frictional bed of mixed radii and masses (the contacts give the torques):
    over one velocity-Verlet step w' = w + (tau + tau') dt / (2 I) for every sphere,
    tau the torques the step starts from and tau' those it ends with (both kicks)."""
    s = dempar.random_dense(300, seed=11, friction=0.5, radius_range=(0.3, 0.7))
    assert np.ptp(s.radii) > 0.2 and np.ptp(s.masses) > 0.5
    s.step(20, method, threads)
    I = inertia(s)
    for _ in range(5):
        w0, tau0 = s.angular_velocities, s.torques
        s.step(1, method, threads)
        w1, tau1 = s.angular_velocities, s.torques
        spun = np.abs(tau0).max(axis=1) > 0
        assert spun.sum() > 100                        # most spheres touch a neighbour
        expected = w0 + (tau0 + tau1) * (0.5 * s.dt) / I[:, None]
        scale = np.abs(w1 - w0).max()
        assert scale > 0
        assert np.abs(w1 - expected).max() <= 1e-9 * scale


def test_spheres_of_several_sizes_sliding_on_a_floor_all_end_rolling_at_five_sevenths():
    """Launched sliding (no spin) on a floor with Coulomb friction 0.5, spheres of
    different radii and masses each end rolling at 5/7 of their launch speed (a
    solid sphere's I / (m r^2) = 2/5, whatever its size), without slip at the
    contact point; a wrong inertia gives another fraction (2/3 for 0.5 m r^2)."""
    g, mu, v0, kn = 1.0, 0.5, 1.0, 2000.0
    r = np.array([0.5, 0.3, 0.8, 0.4])
    m = np.array([1.0, 0.2, 3.0, 0.7])
    x = np.zeros((4, 3))
    x[:, 1] = 4.0 * np.arange(4)
    x[:, 2] = r - m * g / kn                           # the static overlap: F_n = m g
    v = np.zeros((4, 3))
    v[:, 0] = v0
    c = ContactModel(kn, 50.0, friction=mu)
    s = ParticleSystem(x, r, m, v, box=Box(z=Walls(lo=0.0)), contact=c,
                       gravity=(0, 0, -g), dt=1e-3)
    s.step(2000, "full-list", 1)                       # t = 2 > 2 v0 / (7 mu g) = 0.57
    v, w = s.velocities, s.angular_velocities
    np.testing.assert_allclose(v[:, 0], 5.0 / 7.0 * v0, rtol=0, atol=1e-10)
    contact_point = v + np.cross(w, np.column_stack([np.zeros(4), np.zeros(4), -r]))
    assert np.abs(contact_point).max() < 1e-10
