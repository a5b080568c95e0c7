"""dempar.lammps.read_data: spheres read from LAMMPS data files, and refusals that name the line."""

import gzip

import numpy as np
import pytest

import dempar
from dempar import lammps

DATA = """LAMMPS data file via write_data

3 atoms
2 atom types

0 10 xlo xhi
-1 4 ylo yhi
0 37.5 zlo zhi

Atoms # sphere

3 2 1.0 1.0 7.5 1.0 0.25 0 0 0
1 1 2.0 1.5 1.0 2.0 3.0 33 -1 0
2 1 0 2.5 4.0 1.5 2.0 0 0 1

Velocities

2 0.5 0 0 0 0 1
1 -1 2 3 0.1 0.2 0.3
3 0 0 0 0 0 0
"""


def write(tmp_path, text, name="d.data"):
    p = tmp_path / name
    if name.endswith(".gz"):
        with gzip.open(p, "wt") as fh:
            fh.write(text)
    else:
        p.write_text(text)
    return p


@pytest.mark.parametrize("name", ["d.data", "d.data.gz"])
def test_spheres_come_sorted_by_id_with_masses_from_density(tmp_path, name):
    """Rows follow the atom ids; a sphere's mass is density * pi d^3 / 6, a point's its
    density; image flags and both velocity columns land on the right atom."""
    d = lammps.read_data(write(tmp_path, DATA, name))
    assert d["ids"].tolist() == [1, 2, 3] and d["types"].tolist() == [1, 1, 2]
    assert d["positions"].tolist() == [[1.0, 2.0, 3.0], [4.0, 1.5, 2.0], [7.5, 1.0, 0.25]]
    assert d["radii"].tolist() == [1.0, 0.0, 0.5]
    assert d["masses"] == pytest.approx([1.5 * np.pi / 6 * 8, 2.5, np.pi / 6])
    assert d["images"].tolist() == [[33, -1, 0], [0, 0, 1], [0, 0, 0]]
    assert d["velocities"].tolist() == [[-1, 2, 3], [0.5, 0, 0], [0, 0, 0]]
    assert d["omega"].tolist() == [[0.1, 0.2, 0.3], [0, 0, 1], [0, 0, 0]]
    assert d["bounds"] == ((0.0, 10.0), (-1.0, 4.0), (0.0, 37.5)) and d["ntypes"] == 2


def test_what_dempar_writes_for_lammps_reads_back(tmp_path):
    """A scene's data file for LAMMPS reads back to the same spheres, bit for bit."""
    s = dempar.random_dense(60, seed=3, friction=0.3, periodic=(True, True, False))
    s.step(20)
    deck = lammps.write_inputs(_lammps_scene(s), tmp_path / "deck", 0, 1)
    d = lammps.read_data(deck.parent / lammps.DATA_NAME)
    assert np.array_equal(d["positions"], s.positions)
    assert np.array_equal(d["radii"], s.radii)
    assert np.array_equal(d["velocities"], s.velocities)
    assert np.array_equal(d["omega"], s.angular_velocities)
    assert np.array_equal(d["images"], s.images)
    # masses go through a density, as in LAMMPS
    assert d["masses"] == pytest.approx(s.masses, rel=1e-14)


def _lammps_scene(s):
    ax = []
    for a in s.box.axes:
        kind = "periodic" if isinstance(a, dempar.Periodic) else "walls"
        ax.append({"kind": kind, "lo": a.lo, "hi": a.hi})
    c = s.contact
    return {"positions": s.positions, "images": s.images, "velocities": s.velocities,
            "omega": s.angular_velocities, "radii": s.radii, "masses": s.masses, "axes": ax,
            "kn": c.kn, "gamma_n": c.gamma_n, "friction": c.friction, "gamma_t": c.gamma_t,
            "gravity": s.gravity, "dt": s.dt, "skin": s.skin}


@pytest.mark.parametrize("edit, words", [
    (lambda t: t.replace("0 10 xlo xhi", "0 10 xlo xhi\n0 0 0 xy xz yz"), "line 7: a triclinic box"),
    (lambda t: t.replace("Atoms # sphere", "Atoms # atomic"), "line 10: Atoms # atomic: dempar reads atom_style sphere"),
    (lambda t: t.replace("2 atom types", "2 atom types\n4 bonds"), "line 5: 4 bonds: dempar reads spheres only"),
    (lambda t: t.replace("Velocities", "Bonds"), "section 'Bonds'"),
    (lambda t: t.replace("3 atoms", "4 atoms"), "the header gives 4 atoms, the Atoms section holds 3"),
    (lambda t: t.replace("7.5 1.0 0.25 0 0 0", "7.5 1.0 0.25"), "line 13: Atoms: 10 columns, the rows before have 7"),
    (lambda t: t.replace("4.0 1.5 2.0", "4.0 x 2.0"), "line 14: Atoms: not a number"),
    (lambda t: t.replace("2 1 0 2.5", "2 1 -1 2.5"), "atom 2 has diameter -1"),
    (lambda t: t.replace("3 2 1.0 1.0", "1 2 1.0 1.0"), "atom id 1 appears twice"),
    (lambda t: t.replace("3 0 0 0 0 0 0", "9 0 0 0 0 0 0"), "Velocities names atom 9"),
    (lambda t: t.replace("-1 4 ylo yhi", "4 -1 ylo yhi"), "ylo yhi: expected finite lo < hi"),
    (lambda t: t.replace("0 37.5 zlo zhi\n", ""), "no 'zlo zhi' line"),
    (lambda t: t.replace("7.5 1.0 0.25", "7.5 1.0 nan"), "not finite"),
])
def test_files_dempar_cannot_hold_are_refused_with_the_line(tmp_path, edit, words):
    """Every refusal names the file and, where one line is at fault, that line."""
    with pytest.raises(ValueError, match="read_data: d.data") as e:
        lammps.read_data(write(tmp_path, edit(DATA)))
    assert words in str(e.value)


def test_a_missing_or_unreadable_file_names_its_path(tmp_path):
    """A path that is no data file is a ValueError naming it, not an OSError."""
    with pytest.raises(ValueError, match="cannot read .*nothing.data"):
        lammps.read_data(tmp_path / "nothing.data")
    (tmp_path / "bad.data.gz").write_bytes(b"not gzip")
    with pytest.raises(ValueError, match="cannot read"):
        lammps.read_data(tmp_path / "bad.data.gz")


def test_a_file_lammps_wrote_matches_its_own_dump():
    """tests/data/lammps/lammps-written.data (LAMMPS 22 Jul 2025 ``write_data`` after
    in.wd, 40 spheres of two sizes) holds what LAMMPS's dump of the same state holds:
    ids, types, radii, masses, positions, image flags, velocities and spins."""
    from tests.helpers import DATA
    d = lammps.read_data(DATA / "lammps" / "lammps-written.data")
    dump = np.loadtxt(DATA / "lammps" / "lammps-written.dump", skiprows=9)
    assert d["ids"].tolist() == dump[:, 0].astype(int).tolist()
    assert d["types"].tolist() == dump[:, 1].astype(int).tolist()
    assert np.array_equal(d["radii"], dump[:, 2])
    assert d["masses"] == pytest.approx(dump[:, 3], rel=1e-15)
    assert np.array_equal(d["positions"], dump[:, 4:7])
    assert np.array_equal(d["images"], dump[:, 7:10].astype(int))
    assert np.array_equal(d["velocities"], dump[:, 10:13])
    assert np.array_equal(d["omega"], dump[:, 13:16])
    assert d["bounds"] == ((0.0, 6.0), (0.0, 6.0), (0.0, 12.0)) and d["ntypes"] == 2
