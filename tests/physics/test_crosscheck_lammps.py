"""Trajectory comparison with LAMMPS (gran/hooke, fix wall/gran hooke, fix nve/sphere).

The scenes and the comparison are ``dempar.bench.accuracy.crosscheck`` — the same
code ``python -m dempar.bench accuracy --lammps`` runs.  Every test skips, with
the reason shown by ``pytest -rs``, when the optional ``lammps`` + ``mpich``
packages are not usable here (and fails instead with DEMPAR_REQUIRE_PEERS=1, as
in CI); none passes without running LAMMPS.

The limit of each compared quantity, per scene, is data:
tests/data/crosscheck-lammps.json, beside the values observed (LAMMPS 2025.7.22,
dempar multicolour, 1 thread): pair, wall and oblique-friction agree to 0
(positions) and 5e-17 (velocities) relative over every step of the collision;
settle1000 to 1.2e-14 relative (1.3e-13 absolute) in positions after 2,000 steps
with KE, mean height and the contact count equal to 12 digits.
"""

import json

import numpy as np
import pytest

import dempar
from dempar import lammps
from dempar.bench import accuracy

from tests import helpers

#: scene -> {quantity: largest difference allowed}
LIMITS = {name: scene["limits"] for name, scene in
          json.loads((helpers.DATA / "crosscheck-lammps.json").read_text())["scenes"].items()}


def within_limits(r, name):
    """Assert each of the scene's quantities of result ``r`` is below its limit."""
    for key, limit in LIMITS[name].items():
        assert r[key] < limit, (key, r)


@pytest.fixture(scope="module")
def lammps_ok():
    ok, why = lammps.find_lammps()
    if not ok:
        helpers.peer_missing(f"cross-check not run: {why}")
    return why


@pytest.fixture(scope="module")
def results(lammps_ok, tmp_path_factory):
    cache = {}

    def get(name, **kw):
        key = (name, tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = accuracy.crosscheck(name, workdir=tmp_path_factory.mktemp(name), **kw)
        return cache[key]

    return get


@pytest.mark.parametrize("name", ["pair", "wall", "oblique-friction"])
def test_collision_trajectories_match_lammps(results, name):
    """Pair, wall and oblique-friction collisions match LAMMPS at every step within
    tests/data/crosscheck-lammps.json's limits, and dissipate energy in both codes."""
    r = results(name)
    assert r["frames"] == r["steps"] + 1            # every step of the collision
    within_limits(r, name)                          # positions, velocities, KE (spins)
    # the collision happened and dissipated energy in both codes
    assert r["ke_dempar"] < 0.9 * r["ke_initial"] or name == "wall"


@pytest.mark.parametrize("name", ["settle1000", "settle1000-friction"])
def test_settle_bed_matches_lammps_particle_by_particle(results, name):
    """1,000 spheres, 2,000 steps (LAMMPS: 1,000, then ``run 1000 pre no``)."""
    r = results(name)
    assert r["n"] == 1000 and r["steps"] == 2000 and r["warmup_then_pre_no"] == 1000
    assert r["frames"] == 5                         # steps 0, 500, ..., 2000
    within_limits(r, name)                          # each particle, each frame
    assert r["contacts_dempar"] == r["contacts_lammps"] > 100


def test_other_methods_and_threads_match_lammps_too(results):
    """The comparison is not special to one method: full-list, and atomic on 2 threads."""
    for method, threads in (("full-list", 1), ("atomic", 2)):
        r = results("settle1000", method=method, threads=threads)
        assert r["max_abs_dx"] < LIMITS["settle1000"]["max_abs_dx"]
        assert r["contacts_dempar"] == r["contacts_lammps"]


def test_crosscheck_scenes_are_the_documented_ones():
    """The cross-check scenes are the documented five, each with limits in tests/data, and
    settle1000 has the documented law."""
    scenes = accuracy.crosscheck_scenes()
    assert set(scenes) == {"pair", "wall", "oblique-friction", "settle1000",
                           "settle1000-friction"} == set(LIMITS)
    s = scenes["settle1000"][0]()
    assert s.n == 1000 and s.dt == 0.001
    assert s.contact.kn == 2000.0 and s.contact.gamma_n == 50.0
    np.testing.assert_array_equal(s.gravity, [0, 0, -1])


def _crossing_pair():
    import dempar

    return dempar.ParticleSystem([[23.0, 2.0, 2.0], [5.0, 4.0, 2.0]], 0.5, 1.0,
                                 velocities=[[0.5, 0.0, 0.0], [-3.0, 0.0, 0.0]],
                                 box=dempar.Box(dempar.Periodic(0.0, 10.0)),
                                 contact=dempar.ContactModel(2000.0, 50.0), dt=1e-3)


def test_image_flags_go_into_the_data_file(tmp_path):
    """The data file carries image flags beside wrapped positions, so LAMMPS's
    unwrapped coordinates are dempar's."""
    scene = _crossing_pair().to_scene()
    assert scene["images"][:, 0].tolist() == [2, 0]
    lammps.write_inputs(scene, tmp_path, 0, 10)
    atoms = (tmp_path / lammps.DATA_NAME).read_text().split("Atoms # sphere")[1].split(
        "Velocities")[0].split()
    assert [int(a) for a in atoms[7:10]] == [2, 0, 0] and len(atoms) == 20
    with pytest.raises(ValueError, match="scene images: crossings on the y axis"):
        lammps.write_inputs({**scene, "images": [[0, 1, 0], [0, 0, 0]]}, tmp_path / "bad", 0, 10)


def test_lammps_unwraps_as_dempar_does(lammps_ok, tmp_path):
    """LAMMPS's image counts of a pair crossing a periodic face are dempar's."""
    s = _crossing_pair()
    scene = s.to_scene()
    s.step(2000, threads=1)
    res = lammps.run(scene, 0, 2000, threads=1, workdir=tmp_path)
    assert np.array_equal(res["images"], s.images) and s.images[1, 0] == -1
    np.testing.assert_allclose(res["positions"] + res["images"] * np.array([10.0, 0.0, 0.0]),
                               s.unwrapped_positions, rtol=0, atol=1e-9)


@pytest.mark.parametrize("friction", [0.0, 0.5])
def test_the_pressure_tensor_is_lammps_compute_pressure(lammps_ok, tmp_path, friction):
    """pressure_tensor() against LAMMPS's compute pressure on the same state: the
    virial alone (the contact part) and the kinetic part (its tensor components are
    sums of m v v, not scaled by degrees of freedom as its scalar is)."""
    import re
    import subprocess

    import dempar

    s = dempar.random_dense(300, seed=3, friction=friction)
    s.gravity = (0.0, 0.0, 0.0)
    s.step(200, threads=1)
    deck = lammps.write_inputs(s.to_scene(), tmp_path, 0, 1, threads=0)
    text = deck.read_text().split("run 1")[0] + (
        "compute pv all pressure NULL virial\n"
        "compute pk all pressure thermo_temp ke\n"
        "run 0\n"
        'print "PV $(c_pv[1]:%.17g) $(c_pv[2]:%.17g) $(c_pv[3]:%.17g) $(c_pv[4]:%.17g) '
        '$(c_pv[5]:%.17g) $(c_pv[6]:%.17g)"\n'
        'print "PK $(c_pk[1]:%.17g) $(c_pk[2]:%.17g) $(c_pk[3]:%.17g)"\n')
    deck.write_text(text)
    proc = subprocess.run(lammps._launcher() + ["-in", deck.name, "-log", "log.lammps"],
                          cwd=tmp_path, env=lammps._env(lammps._mpi_libdir(), 1),
                          capture_output=True, text=True)
    log = (tmp_path / "log.lammps").read_text()
    assert proc.returncode == 0, log[-2000:]
    pv = [float(v) for v in re.search(r"^PV (.*)$", log, re.M).group(1).split()]
    pk = [float(v) for v in re.search(r"^PK (.*)$", log, re.M).group(1).split()]
    p = s.pressure_tensor()
    c = p["contact"]
    # LAMMPS's six: xx yy zz xy xz yz, from the upper triangle of d f^T
    np.testing.assert_allclose(pv, [c[0, 0], c[1, 1], c[2, 2], c[0, 1], c[0, 2], c[1, 2]],
                               rtol=1e-12, atol=1e-12 * np.abs(c).max())
    np.testing.assert_allclose(pk, np.diag(p["kinetic"]), rtol=1e-12)


def _drop_on_fixed(friction):
    """25 spheres of mixed masses dropped onto 25 heavier fixed ones, each nearly on
    top of one (oblique bounces, few many-body collisions: round-off stays small)."""
    import dempar

    rng = np.random.default_rng(5)
    g = np.arange(5) * 1.2 + 0.6
    bx, by = np.meshgrid(g, g)
    base = np.column_stack([bx.ravel(), by.ravel(), 0.5 + 0.1 * rng.random(25)])
    drop = base + np.column_stack([0.3 * rng.random(25) - 0.15, 0.3 * rng.random(25) - 0.15,
                                   1.5 + rng.random(25)])
    held = np.arange(50) < 25
    box = dempar.Box(dempar.Periodic(0, 6), dempar.Periodic(0, 6), dempar.Walls(0.0, None))
    return dempar.ParticleSystem(np.vstack([base, drop]), 0.5,
                                 np.where(held, 3.0, 1.0 + 0.5 * rng.random(50)), box=box,
                                 contact=dempar.ContactModel(2e4, 30.0, friction=friction),
                                 gravity=(0, 0, -1), dt=1e-3, fixed=held)


def _run_both(s, steps, tmp_path):
    """Run ``s`` in LAMMPS and in dempar for ``steps`` (1 thread); LAMMPS's result and
    the largest position difference, x and y taken modulo their periodic lengths."""
    res = lammps.run(s.to_scene(), 0, steps, threads=1, workdir=tmp_path)
    s.step(steps, threads=1)
    d = res["positions"] - s.positions
    for a, ax in enumerate(s.box.axes[:2]):
        d[:, a] -= (ax.hi - ax.lo) * np.round(d[:, a] / (ax.hi - ax.lo))
    return res, np.abs(d).max()


@pytest.mark.parametrize("friction", [0.0, 0.5])
def test_fixed_spheres_are_lammps_fix_freeze(lammps_ok, tmp_path, friction):
    """Against a fixed sphere m_eff is the other's mass (pair gran with fix freeze).
    Observed (LAMMPS 2025.7.22): 1e-11 in positions after 4,000 steps; a kernel that
    used the pair's m_eff instead would be 0.4-0.6 off."""
    s = _drop_on_fixed(friction)
    res, dx = _run_both(s, 4000, tmp_path)
    assert dx < 1e-9
    np.testing.assert_allclose(res["velocities"], s.velocities, rtol=0, atol=1e-8)
    assert not res["velocities"][:25].any() and res["contacts"] == s.contacts() > 0


def test_hertz_is_lammps_gran_hertz_history_without_a_shear_spring(lammps_ok, tmp_path):
    """law = "hertz" against pair gran/hertz/history and fix wall/gran hertz/history
    with Kt = 0, frictionless.  Observed (LAMMPS 2025.7.22): 2.6e-14 in positions and
    1.4e-13 in velocities after 3,000 steps of a settling bed, contacts equal; a kernel
    without the sqrt(delta R_eff) on the normal dashpot would be 0.12 off in positions
    (and 0.42 in forces against reference.py)."""
    s = dempar.settle(6, 4)
    s.contact = dempar.ContactModel(8000.0, 50.0, law="hertz")
    s.dt = 5e-4
    res, dx = _run_both(s, 3000, tmp_path)
    assert dx < 1e-10
    np.testing.assert_allclose(res["velocities"], s.velocities, rtol=0, atol=1e-9)
    assert res["contacts"] == s.contacts() > 0 and s.wall_contacts() > 0


def test_a_missing_peer_skips_unless_the_run_requires_it(monkeypatch):
    """Without LAMMPS a cross-check skips with the reason; with DEMPAR_REQUIRE_PEERS=1
    (set by .ci/run under CI) it fails, so a broken peer install cannot pass as skips."""
    monkeypatch.delenv(helpers.REQUIRE_PEERS, raising=False)
    with pytest.raises(pytest.skip.Exception, match="LAMMPS not usable: no lammps"):
        helpers.peer_missing("no lammps")
    for value in ("1", "yes"):
        monkeypatch.setenv(helpers.REQUIRE_PEERS, value)
        with pytest.raises(pytest.fail.Exception, match="DEMPAR_REQUIRE_PEERS=1: no lammps"):
            helpers.peer_missing("no lammps")
    monkeypatch.setenv(helpers.REQUIRE_PEERS, "0")
    with pytest.raises(pytest.skip.Exception):
        helpers.peer_missing("no lammps")
