"""ParaView output read back, and checkpoints: exact, atomic, and refused when damaged."""

import copy
import json
import os
import pickle
import re

import numpy as np
import pytest

import dempar
from dempar.output import (CheckpointError, VTKSeries, atomic_write, load_checkpoint, read_pvd,
                           read_series, read_vtp, save_checkpoint, write_pvd, write_series,
                           write_vtp)

from tests.helpers import resealed


@pytest.fixture(scope="module")
def bed():
    b = dempar.random_dense(120, seed=2, friction=0.5)
    b.step(30, threads=1)
    return b


@pytest.mark.parametrize("binary", [True, False])
def test_vtp_round_trip(tmp_path, binary):
    """A .vtp written (ASCII or binary) reads back with the same points, arrays of each
    dtype, and field data."""
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 3))
    data = {"id": np.arange(50, dtype=np.int64), "radius": rng.uniform(0.3, 0.6, 50),
            "velocity": rng.normal(size=(50, 3)), "flag": np.arange(50) % 2 == 0,
            "small": np.arange(50, dtype=np.int32)}
    path = write_vtp(tmp_path / "f.vtp", pts, data, {"TimeValue": 1.25}, binary=binary)
    back = read_vtp(path)
    assert np.array_equal(back["points"], pts)
    for k, v in data.items():
        assert np.array_equal(back["point_data"][k], v), k
    assert back["point_data"]["small"].dtype == np.int32
    assert back["field_data"]["TimeValue"].tolist() == [1.25]
    assert np.array_equal(back["connectivity"], np.arange(50))
    assert np.array_equal(back["offsets"], np.arange(1, 51))
    head = path.read_bytes()[:300].decode(errors="replace")
    assert 'type="PolyData"' in head and 'header_type="UInt64"' in head


def test_vtp_rejects_truncated_file(tmp_path):
    """A truncated .vtp is a ValueError, not a short read."""
    path = write_vtp(tmp_path / "f.vtp", np.zeros((20, 3)), {"r": np.ones(20)})
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) - 200])
    with pytest.raises(ValueError, match="past the end|malformed"):
        read_vtp(path)


def test_frames_and_pvd_of_a_system(tmp_path, bed):
    """A system's frames and their .pvd index read back with each frame's time and arrays."""
    series = VTKSeries(tmp_path, "bed")
    series.add(0, 0.0, bed)
    series.add(30, 0.015, bed)
    entries = read_pvd(series.pvd)
    assert [t for t, _ in entries] == [0.0, 0.015]
    frame = read_vtp(entries[-1][1])
    pd = frame["point_data"]
    assert set(pd) == {"id", "radius", "mass", "velocity", "speed", "force", "angular_velocity",
                       "image"}
    assert np.array_equal(frame["points"], bed.positions)
    assert np.array_equal(pd["radius"], bed.radii)
    assert np.array_equal(pd["velocity"], bed.velocities)
    assert np.array_equal(pd["force"], bed.forces)
    assert np.array_equal(pd["angular_velocity"], bed.angular_velocities)
    assert np.array_equal(pd["id"], np.arange(bed.n))
    # a restart index drops frames past the checkpoint
    again = VTKSeries(tmp_path, "bed", series.entries, keep_until=10)
    assert [e[0] for e in again.entries] == [0]


def test_vtk_library_reads_the_files(tmp_path, bed):
    """The VTK library itself reads the frames (skipped without the vtk package)."""
    vtk = pytest.importorskip("vtk", reason="the vtk package is not installed; the files are "
                              "checked with dempar's own reader above")
    series = VTKSeries(tmp_path, "bed")
    series.add(0, 0.0, bed)
    r = vtk.vtkXMLPolyDataReader()
    r.SetFileName(str(tmp_path / "frames" / "bed_000000000.vtp"))
    r.Update()
    out = r.GetOutput()
    assert out.GetNumberOfPoints() == bed.n
    from vtk.util.numpy_support import vtk_to_numpy

    assert np.array_equal(vtk_to_numpy(out.GetPointData().GetArray("radius")), bed.radii)
    assert np.array_equal(vtk_to_numpy(out.GetPoints().GetData()), bed.positions)
    p = vtk.vtkPVDReader() if hasattr(vtk, "vtkPVDReader") else None
    if p is not None:  # only in ParaView's VTK
        p.SetFileName(str(series.pvd))
        p.Update()


def test_pvd_and_series_files(tmp_path):
    """The .pvd index and the CSV series read back as written, NaN included."""
    write_pvd(tmp_path / "a.pvd", [(0.0, "frames/a_0.vtp"), (0.5, "frames/a_1.vtp")])
    assert [(t, p.name) for t, p in read_pvd(tmp_path / "a.pvd")] == [(0.0, "a_0.vtp"),
                                                                      (0.5, "a_1.vtp")]
    rows = [[0, 0.0, 1.5, 0.0, 3, 1, 0.5, -2.0], [10, 0.1, 0.25, 0.125, 7, 2, 0.75, np.nan]]
    write_series(tmp_path / "s.csv", rows)
    assert np.array_equal(read_series(tmp_path / "s.csv"), np.array(rows, dtype=float),
                          equal_nan=True)
    # a file of the six columns written before the energies: they read as NaN
    (tmp_path / "old.csv").write_text("step,time,kinetic_energy,rotational_energy,contacts,"
                                      "wall_contacts\n0,0.0,1.5,0.0,3,1\n")
    old = read_series(tmp_path / "old.csv")
    assert old.shape == (1, 8) and old[0, :6].tolist() == [0, 0, 1.5, 0, 3, 1]
    assert np.isnan(old[0, 6:]).all()


def test_checkpoint_continues_bit_for_bit(tmp_path, bed):
    """A checkpoint holds the state, settings, series, frames and scene text, and its
    system continues bit for bit."""
    ref = dempar.ParticleSystem.from_state(bed.get_state())
    path = save_checkpoint(tmp_path / "ck.npz", bed, settings={"name": "bed", "steps": 60},
                           series=[[30, bed.time, 1.0, 2.0, 3, 4, 5.0, 6.0]], frames=[[0, 0.0, "x.vtp"]],
                           scene_text="# scene\n")
    ck = load_checkpoint(path)
    assert ck.steps == 30 and ck.meta["settings"]["steps"] == 60
    assert ck.meta["scene_text"] == "# scene\n" and ck.meta["frames"] == [[0, 0.0, "x.vtp"]]
    assert ck.series.shape == (1, 8)
    assert np.array_equal(ck.caller_order("radius"), bed.radii)
    assert np.array_equal(ck.caller_order("mass"), bed.masses)
    restored = ck.system()
    ref.step(25, threads=1)
    restored.step(25, threads=1)
    a, b = ref.get_state(), restored.get_state()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k
    assert not [p for p in os.listdir(tmp_path) if ".tmp" in p]


def test_damaged_checkpoints_are_refused(tmp_path, bed):
    """Truncated or corrupt checkpoints, arrays that do not match their checksum, files
    that are not checkpoints, missing files and newer format versions are each refused
    with a CheckpointError."""
    path = save_checkpoint(tmp_path / "ck.npz", bed)
    raw = path.read_bytes()
    bad = tmp_path / "bad.npz"
    for cut in (len(raw) // 2, len(raw) - 10, 100):
        bad.write_bytes(raw[:cut])
        with pytest.raises(CheckpointError, match="truncated or corrupt"):
            load_checkpoint(bad)
    # a flipped byte inside the array data (zip CRC or checksum catches it)
    flip = bytearray(raw)
    flip[len(raw) // 2] ^= 0xFF
    bad.write_bytes(bytes(flip))
    with pytest.raises(CheckpointError):
        load_checkpoint(bad)
    # a well-formed file whose arrays no longer match their checksum
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["state.v"] = arrays["state.v"].copy()
    arrays["state.v"][0, 0] += 1e-12
    np.savez(bad, **arrays)
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_checkpoint(bad)
    # not a checkpoint at all
    np.savez(bad, x=np.zeros(3))
    with pytest.raises(CheckpointError, match="not a dempar checkpoint"):
        load_checkpoint(bad)
    bad.write_text("hello")
    with pytest.raises(CheckpointError):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.npz")
    # a newer format version
    arrays = {k: v for k, v in np.load(path).items()}
    meta = json.loads(arrays["meta"].tobytes())
    meta["version"] = 99
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    from dempar.output import _digest

    arrays.pop("checksum")
    arrays["checksum"] = np.frombuffer(_digest(arrays).encode(), dtype=np.uint8)
    np.savez(bad, **arrays)
    with pytest.raises(CheckpointError, match="version 99"):
        load_checkpoint(bad)


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path):
    """A write that fails half way leaves the old file in place and no temporary file
    behind."""
    target = tmp_path / "x.txt"
    target.write_text("old")

    def boom(fh):
        fh.write("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(target, boom, mode="w")
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["x.txt"]


# ------------------------------------------------------------ refused before writing
# (each of these would write a file that cannot be read back, or read one wrongly)


def test_series_of_the_wrong_width_is_refused(tmp_path, bed):
    """Rows of another width than the series' columns are refused, not reshaped."""
    bad = np.arange(12.0).reshape(3, 4)
    with pytest.raises(ValueError, match=r"rows of 8 values.*\(3, 4\)"):
        write_series(tmp_path / "s.csv", bad)
    with pytest.raises(ValueError, match=r"rows of 8 values"):
        save_checkpoint(tmp_path / "c.npz", bed, series=bad)
    assert not (tmp_path / "s.csv").exists() and not (tmp_path / "c.npz").exists()
    (tmp_path / "t.csv").write_text("a,b,c\n1,2,3\n")
    with pytest.raises(ValueError, match="t.csv"):
        read_series(tmp_path / "t.csv")


def test_names_with_xml_characters_round_trip(tmp_path, bed):
    """Array names with XML characters are escaped and read back as given."""
    path = write_vtp(tmp_path / "x.vtp", [[1.0, 2.0, 3.0]], {'a"b&<c': [1.0]}, {"t&": [2.0]})
    back = read_vtp(path)
    assert list(back["point_data"]) == ['a"b&<c'] and list(back["field_data"]) == ["t&"]
    write_pvd(tmp_path / "s.pvd", [(0.5, 'frames/a&"b.vtp')])
    assert read_pvd(tmp_path / "s.pvd")[0][1].name == 'a&"b.vtp'


def test_series_names_cannot_leave_their_folder(tmp_path):
    """A VTKSeries name that would write outside its folder is refused."""
    with pytest.raises(ValueError, match="VTKSeries name"):
        VTKSeries(tmp_path / "d", "../../escape")


@pytest.mark.parametrize("point_data, field_data, words", [
    ({"c": [1j]}, None, ["'c'", "complex"]),
    ({"s": ["a"]}, None, ["'s'", "dtype"]),
    (None, {"f": np.zeros((2, 2, 2))}, ["'f'", "(2, 2, 2)"]),
    ({"v": np.zeros((1, 2, 2))}, None, ["'v'", "1 rows"]),
])
def test_arrays_vtk_cannot_store_are_refused(tmp_path, point_data, field_data, words):
    """Arrays VTK cannot store are refused, naming them, and no file is written."""
    with pytest.raises(ValueError) as e:
        write_vtp(tmp_path / "x.vtp", [[1.0, 2.0, 3.0]], point_data, field_data)
    assert all(w in str(e.value) for w in words), str(e.value)
    assert not (tmp_path / "x.vtp").exists()


@pytest.mark.parametrize("binary", [True, False])
def test_damaged_vtp_files_are_a_value_error(tmp_path, binary):
    """Missing attributes, unknown types, wrong component counts and truncation raised
    KeyError, AttributeError, TypeError or numpy's errors, or read wrong row counts."""
    path = write_vtp(tmp_path / "good.vtp", np.zeros((2, 3)), {"velocity": np.ones((2, 3))},
                     binary=binary)
    good = path.read_bytes()
    head = good.split(b"<AppendedData")[0]
    damages = [head.replace(b'type="Float64" Name="velocity"', b'type="Float63" Name="velocity"'),
               head.replace(b"<Points>", b"<Pts>").replace(b"</Points>", b"</Pts>"),
               head.replace(b'NumberOfPoints="2"', b""),
               head.replace(b'Name="velocity" NumberOfComponents="3"',
                            b'Name="velocity" NumberOfComponents="1"'),
               head.replace(b'Name="velocity" NumberOfComponents="3"',
                            b'Name="velocity" NumberOfComponents="0"')]
    if binary:
        tail = good[len(head):]
        damages = [d + tail for d in damages]
        damages += [good.replace(b'offset="', b'ofset="', 1),
                    good[:good.index(b"_", len(head)) + 3]]
    for k, bad in enumerate(damages):
        path.write_bytes(bad)
        with pytest.raises(ValueError, match="good.vtp"):
            read_vtp(path)
    (tmp_path / "x.pvd").write_text("<VTKFile><Collection><DataSet file='a.vtp'/>")
    with pytest.raises(ValueError, match="x.pvd"):
        read_pvd(tmp_path / "x.pvd")
    (tmp_path / "x.pvd").write_text("<VTKFile><Collection><DataSet file='a.vtp'/>"
                                    "</Collection></VTKFile>")
    with pytest.raises(ValueError, match="timestep"):
        read_pvd(tmp_path / "x.pvd")


def test_checkpoint_metadata_is_its_own(tmp_path, bed):
    """extra={'format': ...} overrode the checkpoint's own keys: the file never loaded."""
    with pytest.raises(ValueError, match="format"):
        save_checkpoint(tmp_path / "c.npz", bed, extra={"format": "x", "note": 1})
    path = save_checkpoint(tmp_path / "c.npz", bed, extra={"note": 1})
    assert load_checkpoint(path).meta["note"] == 1
    with pytest.raises(KeyError, match="not a per-particle array"):
        load_checkpoint(path).caller_order("dt")


def test_a_failed_state_is_refused_with_its_reason(tmp_path):
    """After an 'escaped' or 'overlap' SimulationError, save_checkpoint wrote a file that
    could not be loaded, and copy() blamed 'positions' (the caller passed none) with
    internal row numbers for particle ids."""
    box, contact = dempar.Box(z=dempar.Walls(lo=0.0)), dempar.ContactModel(2000.0, 50.0)
    escaped = dempar.ParticleSystem([[0.5, 0.5, 0.6]], [0.5], [1.0], [[0.0, 0.0, -1e3]],
                                    box=box, contact=contact, dt=0.001)
    g = np.stack(np.meshgrid(*[np.arange(4) * 1.5] * 3, indexing="ij"), -1).reshape(-1, 3)
    v = np.zeros_like(g)
    v[4] = (0.0, 0.0, 400.0)                       # into particle 5 within two steps
    overlap = dempar.ParticleSystem(g, np.full(64, 0.5), np.ones(64), v, contact=contact,
                                    dt=0.001)
    for s, words in ((escaped, "crossed the z wall"), (overlap, "particles 4 and 5 overlap")):
        with pytest.raises(dempar.SimulationError):
            s.step(10)
        # every way to take the state refuses it, not copy alone: from_state would
        # step it into the same failure
        for call in (lambda: save_checkpoint(tmp_path / "e.npz", s), s.copy, s.get_state,
                     s.to_scene, lambda: pickle.dumps(s), lambda: copy.deepcopy(s)):
            with pytest.raises(ValueError, match=f"last step failed.*{words}"):
                call()
        assert not (tmp_path / "e.npz").exists()
    # the same states handed to from_state (a tampered checkpoint) name the reason too,
    # with the caller's ids
    with pytest.raises(ValueError, match="below the z wall.*failed step"):
        dempar.ParticleSystem.from_state(escaped._state())
    with pytest.raises(ValueError, match="particles 4 and 5 overlap.*failed step"):
        dempar.ParticleSystem.from_state(overlap._state())


@pytest.mark.parametrize("change, words", [
    (lambda m, a: m.update(frames=5), ["frames", "[step, time, file]"]),
    (lambda m, a: m.update(frames=[[10]]), ["frames"]),
    (lambda m, a: m.update(frames=[[0, 0.0, "x.vtp"], ["x", 0.0, "y.vtp"]]), ["frames"]),
    (lambda m, a: m.update(settings="abc"), ["settings", "table"]),
    (lambda m, a: m.update(scene_text=3), ["scene_text"]),
    (lambda m, a: a.update(series=np.arange(6.0)), ["series", "rows of 8"]),
    (lambda m, a: a.update(series=np.array(["a"])), ["series", "numbers"]),
    # a restart wrote these into its .pvd, pointing ParaView anywhere
    (lambda m, a: m.update(frames=[[0, 0.0, "/etc/passwd"]]), ["frames", "inside the output"]),
    (lambda m, a: m.update(frames=[[0, 0.0, "../x.vtp"]]), ["frames", "inside the output"]),
    # "version 1 is not supported (this dempar reads version 1)"
    (lambda m, a: m.update(version="1"), ["version '1' is not supported"]),
])
def test_resealed_checkpoints_with_bad_bookkeeping_are_refused(tmp_path, bed, change, words):
    """A checkpoint whose checksum matches but whose bookkeeping is wrong is refused
    with a CheckpointError naming the field (not a TypeError or IndexError)."""
    path = save_checkpoint(tmp_path / "ck.npz", bed, settings={"name": "bed", "steps": 60},
                           series=[[30, bed.time, 1.0, 2.0, 3, 4]], frames=[[0, 0.0, "x.vtp"]])
    bad = resealed(path, tmp_path / "bad.npz", change)
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(bad)
    for w in words:
        assert w in str(e.value), str(e.value)


@pytest.mark.parametrize("kw, words", [
    (dict(settings=[1, 2]), "settings: expected a table"),
    (dict(frames=[[1]]), "frames"),
    (dict(frames=[[0, 0.0, "/etc/passwd"]]), "inside the output folder"),
    (dict(scene_text=5), "scene_text"),
    (dict(settings={"name": "../x", "steps": 10}), "settings.name"),
    (dict(settings={"name": "a", "steps": -1}), "settings.steps"),
])
def test_save_checkpoint_refuses_what_a_restart_would(tmp_path, bed, kw, words):
    """save_checkpoint refuses what load_checkpoint or a restart would refuse, before
    it writes."""
    with pytest.raises(ValueError, match=words):
        save_checkpoint(tmp_path / "c.npz", bed, **kw)
    assert not (tmp_path / "c.npz").exists()


def test_deeply_nested_metadata_is_refused_without_a_traceback(tmp_path, bed):
    """Deeply nested metadata is a CheckpointError, not json's RecursionError."""
    from dempar.output import _digest

    path = save_checkpoint(tmp_path / "ck.npz", bed)
    arrays = {k: v for k, v in np.load(path).items() if k != "checksum"}
    arrays["meta"] = np.frombuffer(b'{"a": ' + b"[" * 100000 + b"]" * 100000 + b"}", dtype=np.uint8)
    arrays["checksum"] = np.frombuffer(_digest(arrays).encode(), dtype=np.uint8)
    np.savez(tmp_path / "deep.npz", **arrays)
    with pytest.raises(CheckpointError, match="unreadable metadata: RecursionError"):
        load_checkpoint(tmp_path / "deep.npz")


def test_frames_carry_image_counts_in_a_periodic_box(tmp_path):
    """Frames of a periodic system carry each sphere's image counts."""
    from dempar.output import frame_arrays

    gas = dempar.random_dense(200, seed=2)
    gas.gravity = (0.0, 0.0, 0.0)
    gas.step(800, threads=1)
    pts, data = frame_arrays(gas)
    assert np.array_equal(data["image"], gas.images) and gas.images.any()
    L = np.array([a.hi - a.lo for a in gas.box.axes])
    assert np.allclose(pts + data["image"] * L, gas.unwrapped_positions, rtol=0, atol=1e-9)
    write_vtp(tmp_path / "f.vtp", pts, data)
    assert np.array_equal(read_vtp(tmp_path / "f.vtp")["point_data"]["image"], gas.images)
    walled = dempar.ParticleSystem([[0.0, 0.0, 1.0]], 0.5, 1.0, box=dempar.Box(),
                                   contact=dempar.ContactModel(kn=2000.0, gamma_n=50.0), dt=1e-3)
    assert "image" not in frame_arrays(walled)[1]


def test_save_checkpoint_with_its_arguments_swapped_says_so(tmp_path, bed):
    """save_checkpoint(system, path) failed inside with "'str' object has no attribute
    '_check_restorable'"."""
    with pytest.raises(TypeError, match=r"the arguments are \(path, system\)"):
        save_checkpoint(bed, tmp_path / "ck.npz")
    with pytest.raises(TypeError, match="path must be a file name, got int"):
        save_checkpoint(3, bed)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("binary", [True, False])
def test_contacts_vtp_draws_each_pair_once_and_none_across_the_box(tmp_path, binary):
    """Force chains needed contact_list and a VTK writer of one's own."""
    from dempar.output import write_contacts_vtp
    s = dempar.random_dense(300, seed=5, friction=0.5)            # periodic on every axis
    s.step(50, "private", 1)
    c = s.contact_list()
    path = write_contacts_vtp(tmp_path / "c.vtp", s, time=s.time, binary=binary)
    r = read_vtp(path)
    m = s.contacts()
    assert r["lines"].shape == (m, 2) and r["points"].shape == (2 * m, 3)
    ends = r["points"][r["lines"]]
    length = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
    assert np.allclose(length, s.radii[c["pairs"]].sum(axis=1) - c["overlap"], rtol=1e-12)
    assert length.max() < 2 * s.radii.max()                     # none spans the box
    across = np.abs(s.positions[c["pairs"][:, 1]] - ends[:, 1]).max(axis=1) > 1.0
    assert across.any()                                        # some pairs touch through a face
    assert np.array_equal(r["cell_data"]["ids"], c["pairs"])
    for k in ("normal_force", "force", "overlap"):
        assert np.array_equal(r["cell_data"][k], c[k]) if binary else np.allclose(
            r["cell_data"][k], c[k], rtol=1e-15)
    assert r["field_data"]["TimeValue"][0] == s.time
    # a frame before the first contact reads back as empty arrays
    apart = dempar.ParticleSystem([[0, 0, 0], [3, 0, 0]], 0.5, 1.0,
                                  contact=dempar.ContactModel(1e3, 0.0), dt=1e-3)
    empty = read_vtp(write_contacts_vtp(tmp_path / "e.vtp", apart, binary=binary))
    assert empty["lines"].shape == (0, 2) and empty["cell_data"]["force"].shape == (0, 3)


def test_write_vtp_refuses_bad_lines(tmp_path):
    """write_vtp refuses lines that are not (M, 2) point indices in range, and cell data
    without lines or of another length."""
    pts = np.zeros((3, 3))
    for kw, words in ((dict(lines=[[0, 1, 2]]), "(M, 2) point indices"),
                      (dict(lines=[[0, 3]]), "in 0..2"),
                      (dict(lines=[[0.0, 1.0]]), "(M, 2) point indices"),
                      (dict(cell_data={"f": [1.0]}), "cell_data needs lines"),
                      (dict(lines=[[0, 1]], cell_data={"f": [1.0, 2.0]}), "expected 1 rows")):
        with pytest.raises(ValueError, match=re.escape(words)):
            write_vtp(tmp_path / "x.vtp", pts, **kw)
    assert not (tmp_path / "x.vtp").exists()
