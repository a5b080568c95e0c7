"""Engine.contact_forces(): the kernels' per-contact forces (a LAMMPS single()), which
contact_list(), wall_forces() and pressure_tensor() report, agree with the numpy
contact law of dempar.reference, contact for contact."""

import numpy as np
import pytest

import dempar
from dempar import reference


@pytest.fixture(scope="module")
def walled_bed():
    """Frictional Hertz spheres of several radii and masses, walls on two axes, one
    in seven spheres fixed, moved off its random start."""
    s = dempar.random_dense(400, seed=6, friction=0.5, periodic=(False, True, False))
    s.contact = dempar.ContactModel(8000.0, 50.0, 0.5, law="hertz")
    held = np.zeros(s.n, dtype=bool)
    held[::7] = True
    v, w = s.velocities.copy(), s.angular_velocities.copy()
    v[held] = 0.0
    w[held] = 0.0
    s.velocities = v
    s.angular_velocities = w
    s.fixed = held
    s.step(20, "private", 1)
    return s


def _sorted_kernel_contacts(s):
    """contact_forces() in _contacts()'s order: pairs lower id first, sorted; walls
    sorted by particle and axis."""
    k = s._engine.contact_forces()
    rows, d, f, ft = k["pairs"], k["branch"].copy(), k["force"].copy(), k["tangential"].copy()
    tq = k["torque"].copy()
    flip = rows[:, 0] > rows[:, 1]
    # the force on the lower id is minus the force on the higher one
    d[flip] *= -1.0
    f[flip] *= -1.0
    ft[flip] *= -1.0
    tq[flip] = tq[flip][:, ::-1]
    rows = np.sort(rows, axis=1)
    order = np.lexsort((rows[:, 1], rows[:, 0]))
    worder = np.lexsort((k["wall_axes"], k["wall_particles"]))
    return {"pairs": rows[order], "d": d[order], "overlap": k["overlap"][order],
            "force": f[order], "tangential": ft[order], "torque": tq[order],
            "wp": k["wall_particles"][worder], "wa": k["wall_axes"][worder],
            "gap": k["wall_gaps"][worder], "wall_force": k["wall_force"][worder],
            "wall_torque": k["wall_torque"][worder]}


def _rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


def _sorted_contact_list(s):
    """Engine.contact_list()'s geometry (a kernel pass of its own) in the same order."""
    rows, d, overlap, wp, wa, gap = s.engine.contact_list()
    d[rows[:, 0] > rows[:, 1]] *= -1.0
    rows = np.sort(rows, axis=1)
    order = np.lexsort((rows[:, 1], rows[:, 0]))
    worder = np.lexsort((wa, wp))
    return {"pairs": rows[order], "d": d[order], "overlap": overlap[order],
            "wp": wp[worder], "wa": wa[worder], "gap": gap[worder]}


def test_kernel_contact_forces_match_the_numpy_law(walled_bed):
    """Every pair and wall contact: the geometry of the contact list, and forces within
    1e-12 of the numpy law evaluated on that geometry."""
    s = walled_bed
    ref = _sorted_contact_list(s)
    ref.update(reference.contact_forces(s, ref["pairs"], ref["d"], ref["wp"], ref["wa"], ref["gap"]))
    got = _sorted_kernel_contacts(s)
    assert len(ref["pairs"]) > 300 and len(ref["wp"]) > 10
    assert s.fixed.any()
    np.testing.assert_array_equal(got["pairs"], ref["pairs"])
    np.testing.assert_array_equal(got["wp"], ref["wp"])
    np.testing.assert_array_equal(got["wa"], ref["wa"])
    np.testing.assert_array_equal(got["d"], ref["d"])
    np.testing.assert_array_equal(got["overlap"], ref["overlap"])
    np.testing.assert_array_equal(got["gap"], ref["gap"])
    for key in ("force", "tangential", "wall_force"):
        assert _rel(got[key], ref[key]) < 1e-12, key
    # friction acts: the tangential parts are not all zero
    assert np.abs(ref["tangential"]).max() > 1e-6 * np.abs(ref["force"]).max()


def test_kernel_contact_forces_add_up_to_compute_forces(walled_bed):
    """Pairs, walls and gravity give the forces and torques of compute_forces."""
    s = walled_bed
    k = s._engine.contact_forces()
    n = s.n
    f = np.zeros((n, 3))
    tq = np.zeros((n, 3))
    np.add.at(f, k["pairs"][:, 0], k["force"])
    np.add.at(f, k["pairs"][:, 1], -k["force"])
    np.add.at(tq, k["pairs"][:, 0], k["torque"][:, 0])
    np.add.at(tq, k["pairs"][:, 1], k["torque"][:, 1])
    np.add.at(f, k["wall_particles"], k["wall_force"])
    np.add.at(tq, k["wall_particles"], k["wall_torque"])
    f += s.masses[:, None] * np.asarray(s.gravity)[None, :]
    forces = s.compute_forces("critical", 1)
    assert _rel(f, forces) < 1e-12
    assert _rel(tq, s.torques) < 1e-12
