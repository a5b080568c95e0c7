"""Race-freedom from the kernels' recorded schedules, for thread counts beyond this machine."""

import numpy as np
import pytest

import dempar
import dempar.reference
from dempar import schedule
from dempar.methods import method_code
from dempar.system import Box, ContactModel, ParticleSystem, Periodic, Walls

CHUNKS = [2, 3, 4, 8, 16, 64]


def _grid_scene(ncells, periodic, seed=0, per_cell=3):
    """Random spheres sized so the grid has exactly `ncells` cells per axis (before evening)."""
    rng = np.random.default_rng(seed)
    r, skin = 0.5, 0.3
    edge = 2 * r + skin
    L = edge * np.array(ncells) + 1e-9
    n = int(per_cell * np.prod(ncells))
    # centres at least half a radius from a wall (the deepest wall overlap allowed)
    pos = 0.25 + rng.uniform(0.0, 1.0, size=(n, 3)) * (L - 0.5)
    # thin out overlaps above 40% of the radius (distance 0.8 = 40% overlap) so the scene is legal
    keep = []
    for k in range(n):
        d = pos[keep] - pos[k]
        for a in range(3):
            if periodic[a]:
                d[:, a] -= L[a] * np.round(d[:, a] / L[a])
        if not keep or np.min(np.sqrt((d * d).sum(1))) > 0.8:
            keep.append(k)
    pos = pos[keep]
    axes = [Periodic(0.0, L[a]) if periodic[a] else Walls(0.0, L[a]) for a in range(3)]
    return ParticleSystem(pos, np.full(len(pos), r), np.ones(len(pos)), box=Box(*axes),
                          contact=ContactModel(2000.0, 50.0), dt=0.001, skin=skin)


SCENES = {
    "dense-periodic": lambda: dempar.random_dense(700, seed=3),
    "walled-odd": lambda: _grid_scene((5, 3, 7), (False, False, False)),
    "mixed-even": lambda: _grid_scene((6, 4, 5), (True, True, False)),
    "periodic-3cells": lambda: _grid_scene((3, 4, 3), (True, True, True), per_cell=2),
    "periodic-odd": lambda: _grid_scene((7, 5, 9), (True, True, True), per_cell=2),
    # rows cut across x (periodic) and y (walled): the outermost axis of the cell index
    "long-x": lambda: _grid_scene((10, 4, 3), (True, False, False)),
    "wide-y": lambda: _grid_scene((4, 9, 3), (False, False, True)),
}


@pytest.mark.parametrize("name, outer", [("walled-odd", 2), ("mixed-even", 0),
                                         ("periodic-3cells", 1), ("long-x", 0), ("wide-y", 1)])
def test_rows_are_cut_across_the_axis_with_most_cells(name, outer):
    """The cell index runs over the axis with the most cells last, so that chunks of
    rows are slabs across it: thinner interfaces than slabs across a shallow height."""
    s = SCENES[name]()
    nc, _, _ = s.engine.grid()
    strides = s.engine.cell_strides()
    assert int(np.argmax(strides)) == outer and nc[outer] == max(nc)
    assert strides[outer] == int(np.prod(nc)) // nc[outer] and 1 in strides


@pytest.fixture(scope="module", params=list(SCENES))
def scene(request):
    return SCENES[request.param]()


@pytest.mark.parametrize("method", dempar.METHODS)
@pytest.mark.parametrize("chunks", CHUNKS)
def test_methods_are_race_free(scene, method, chunks):
    """Every method's recorded schedule has no two chunks writing one location unprotected
    in one phase, at every chunk count."""
    events = schedule.record(scene, method, chunks)
    assert events["loc"].size > 0
    assert not schedule.find_conflicts(events)


@pytest.mark.parametrize("chunks", CHUNKS)
def test_checker_flags_the_unprotected_variant(scene, chunks):
    """The checker finds the unprotected variant's races at every chunk count."""
    assert schedule.check(scene, "unprotected", chunks)


def test_checker_flags_naive_half_stencil_colouring():
    """The checker flags a naive half-stencil colouring; the block scheme on the same grid
    is clean."""
    s = _grid_scene((6, 6, 6), (True, True, True), per_cell=4)
    assert schedule.find_conflicts(schedule.naive_colouring(s))
    # the block scheme on the same grid is clean
    assert not schedule.check(s, "multicolour", 64)


#: evaluations of the racy kernel at most; on a 2-core machine 2-20% of them lose
#: an update, so missing every one has a probability below 1e-17
RACY_EVALUATIONS = 2000


def test_unprotected_variant_loses_updates():
    """The unprotected kernel really races: with two CPUs, some of its evaluations lose
    a pair's update, and then differ from the serial sum by more than round-off and
    break action-reaction (their net force is not the reference's).

    On one thread the same kernel gives the reference exactly, so the difference is
    the race.  Chunk boundaries are where two threads write one particle, so many
    chunks (and oversubscription, which preempts threads mid-update) make lost
    updates frequent.  The number of evaluations is fixed, not a time budget.
    Skipped on a single-CPU machine, where two threads never run at once.
    """
    if dempar.threads.usable_cores() < 2:
        pytest.skip("needs two usable CPUs: one never runs two threads at once")
    s = dempar.random_dense(3000, seed=7, skin=0.05)
    ref = s.compute_forces("private", 1)
    scale = np.abs(ref).max()
    assert np.abs(s.compute_forces("unprotected", 1) - ref).max() <= 1e-12 * scale
    lost, tries = [], 0
    while tries < RACY_EVALUATIONS and len(lost) < 3:
        for t in (4, 16, 3, 8):
            tries += 1
            f = s.compute_forces("unprotected", t)
            if np.abs(f - ref).max() > 1e-9 * scale:
                lost.append(f)
    assert lost, f"{tries} racy evaluations on 2+ CPUs all matched the serial sum"
    for f in lost:
        # a lost update drops one side of a pair's force: the net force changes by it
        assert np.abs(f.sum(axis=0) - ref.sum(axis=0)).max() > 1e-9 * scale


def test_literal_method3_would_race(scene):
    """Locking only pairs whose partner is in another chunk (a literal reading) races.

    Rebuild that schedule from the correct one: row owners' writes become plain
    unless the pair itself crosses chunks.  The checker must flag it.
    """
    ev = schedule.record(scene, "critical-boundary", 4)
    i, j, _, _ = scene.engine.half_list()
    assert not schedule.find_conflicts(ev)
    # synthesise the literal version: rows write F[i] plain, cross partners locked
    chunk_of = np.zeros(scene.n, dtype=np.int64)
    ev_hybrid = schedule.record(scene, "full-list", 4)
    loc, ch = ev_hybrid["loc"], ev_hybrid["chunk"]
    chunk_of[loc] = ch
    cross = chunk_of[i] != chunk_of[j]
    lit = {"loc": np.concatenate([i, j]), "chunk": np.concatenate([chunk_of[i], chunk_of[i]]),
           "phase": np.zeros(2 * i.size, dtype=np.int64),
           "mode": np.concatenate([np.zeros(i.size), np.where(cross, 2, 0)]).astype(np.uint8)}
    if cross.any():
        assert schedule.find_conflicts(lit)


@pytest.mark.parametrize("method", dempar.METHODS)
def test_model_bound_is_sane(method):
    """The model's speed-up bound is 1 at one thread and between 0 and T at T threads."""
    s = dempar.settle(12, 6)
    assert schedule.speedup_bound(s, method, 1) == pytest.approx(1.0)
    b16 = schedule.speedup_bound(s, method, 16)
    assert 0 < b16 <= 16.0 + 1e-9


def test_clump_degrades_multicolour_bound():
    """All particles in one cell: a single block holds all work, so no speed-up."""
    g = np.arange(3) * 0.8
    pos = np.stack(np.meshgrid(g, g, g), axis=-1).reshape(-1, 3) + 5.0
    s = ParticleSystem(pos, np.full(27, 0.5), np.ones(27), box=Box(),
                       contact=ContactModel(2000.0, 50.0), dt=1e-4, skin=1.0)
    assert s.engine.grid()[0] == (1, 1, 1)
    assert schedule.speedup_bound(s, "multicolour", 16) == pytest.approx(1.0)
    ref = dempar.reference.forces(s)[0]
    for m in dempar.METHODS:
        for t in (1, 4, 16):
            f = s.compute_forces(m, t)
            assert np.abs(f - ref).max() < 1e-12 * np.abs(ref).max()


def test_multicolour_sweep_visits_every_list_entry_once(scene):
    """multicolour's sweep visits each half-list entry once at any thread count."""
    total = scene.engine.half_list()[0].size
    for t in (1, 5, 64):
        code = method_code("multicolour")
        assert scene.engine.work_counts(code, t)[0].sum() == total


@pytest.mark.parametrize("method", dempar.METHODS)
def test_work_counts_are_the_entries_and_contacts_each_chunk_walks(scene, method):
    """The replay counts what the force loop walks: every entry once (hybrid: its
    cross-chunk pairs once more), the touching ones among them, and the locked ones."""
    code = method_code(method)
    total = scene.engine.half_list()[0].size
    pairs = scene.engine.contacts()[0]
    if method == "full-list":
        total, pairs = 2 * total, 2 * pairs
    for t in (1, 3, 16):
        w = scene.engine.work_counts(code, t)
        assert w.shape[0] == 3 and w.shape[2] == t
        entries, touching, locked = w.sum(axis=(1, 2))
        if method == "hybrid":
            assert entries >= total and touching >= pairs
            assert (entries == total) == (t == 1)
        else:
            assert (entries, touching) == (total, pairs)
        if method == "critical":
            assert locked == touching
        elif method == "critical-boundary":
            assert 0 < locked <= touching if t > 1 else locked == 0
        else:
            assert locked == 0


def test_model_serialises_the_locked_updates():
    """critical takes the lock for every touching pair: however many threads, the
    locked updates' total bounds it, at lock_cost entry-units each."""
    s = dempar.settle(12, 6)
    s.step(3000)
    e, c = s.engine.half_list()[0].size, s.engine.contacts()[0]
    for lock in (1.0, schedule.LOCK_COST, 10.0):
        cap = (e + (schedule.TOUCH_COST + lock) * c) / (lock * c)
        assert schedule.speedup_bound(s, "critical", 64, lock_cost=lock) == pytest.approx(min(cap, 64), rel=0.02)
    # without a lock cost, critical shares out like the other row methods
    assert schedule.speedup_bound(s, "critical", 4, lock_cost=0) == pytest.approx(
        schedule.speedup_bound(s, "atomic", 4))


def test_model_weighs_touching_entries():
    """With touch_cost 0 the model counts entries alone; touching entries add touch_cost each."""
    s = dempar.settle(12, 6)
    s.step(3000)
    code = method_code("private")
    w = s.engine.work_counts(code, 8)
    assert schedule.speedup_bound(s, "private", 8, touch_cost=0) == pytest.approx(
        w[0].sum() / w[0].max(axis=1).sum())
    assert schedule.speedup_bound(s, "private", 8, touch_cost=5) == pytest.approx(
        (w[0] + 5 * w[1]).sum() / (w[0] + 5 * w[1]).max(axis=1).sum())


def test_multicolour_schedule_is_recorded_per_piece(scene):
    """Threads take pieces of a colour from a shared counter, so the checked unit is the piece."""
    for t in (1, 2, 4):
        ev = schedule.record(scene, "multicolour", t)
        assert np.unique(ev["chunk"]).size > t
        assert not schedule.find_conflicts(ev)


def _buffered_rows(system, chunks):
    """Per chunk of ``private``: the rows it writes into its buffer, and the rows its bands hold."""
    n = system.n
    ev = schedule.record(system, "private", chunks)
    bands = system.engine.private_bands(chunks)
    out = []
    for t in range(chunks):
        sel = (ev["phase"] == 0) & (ev["loc"] // n == 1 + t)
        written = np.unique(ev["loc"][sel] % n)
        held = np.concatenate([np.arange(lo, hi) for lo, hi in bands[t]])
        out.append((written, held))
    return out, ev


@pytest.mark.parametrize("chunks", CHUNKS)
def test_private_reduces_every_buffered_row(scene, chunks):
    """A buffered write outside the chunk's bands would never be zeroed nor added: a lost force."""
    rows, ev = _buffered_rows(scene, chunks)
    reduced = np.unique(ev["loc"][ev["phase"] == 1])
    for written, held in rows:
        assert np.isin(written, held).all()
        assert np.isin(written, reduced).all()


def test_private_bands_stay_local_in_a_periodic_box():
    """Through the z wrap, the first chunk's rows pair with the last cell layer.

    One band from its rows up to there would hold about (T-1)/T of all rows,
    zeroed and reduced every step; the bands must stay within a few layers.
    """
    s = dempar.random_dense(8000, seed=1)
    nz = s.engine.grid()[0][2]
    layer = s.n / nz
    for chunks in (2, 4, 8):
        rows, _ = _buffered_rows(s, chunks)
        for written, held in rows:
            assert held.size <= 4 * layer


def test_a_shallow_bed_is_cut_across_its_width():
    """settle small (20 x 20 x 7 cells at the start) is cut across y, not by height:
    private's 16 chunks buffer 0.85 rows per particle (1.95 when cut by height)."""
    s = dempar.settle(size="small")
    assert np.argmax(s.engine.cell_strides()) != 2
    bands = s.engine.private_bands(16)
    assert (bands[:, :, 1] - bands[:, :, 0]).clip(0).sum() < 1.0 * s.n


def test_a_forced_outer_axis_changes_the_cut_not_the_forces():
    """Engine.force_outer_axis (experiments, bench/cell_order.py) cuts the rows
    across a chosen axis; forces stay those of the reference."""
    s = dempar.settle(6, 4)
    s.step(200, "private", 1)
    for axis in (2, 0, -1):
        s.engine.force_outer_axis(axis)
        s.engine.rebuild()
        nc, strides = s.engine.grid()[0], s.engine.cell_strides()
        most = 2 if nc[2] >= max(nc[:2]) else (1 if nc[1] >= nc[0] else 0)
        assert int(np.argmax(strides)) == (axis if axis >= 0 else most)
        for m in ("private", "multicolour", "hybrid"):
            f = s.compute_forces(m, 2)
            ref = dempar.reference.forces(s)[0]
            assert np.abs(f - ref).max() <= 1e-12 * np.abs(ref).max()
        assert not schedule.check(s, "private", 4)
    with pytest.raises(ValueError, match="axis"):
        s.engine.force_outer_axis(3)


def test_find_conflicts_refuses_malformed_schedules():
    """find_conflicts refuses negative locations or phases (which would fold two
    locations into one key: a race reported where there is none, or hidden) and
    float columns (which would be truncated)."""
    ok = {"loc": np.array([3, 3]), "chunk": np.array([0, 1]), "phase": np.array([0, 0]),
          "mode": np.array([0, 0], dtype=np.uint8)}
    assert len(schedule.find_conflicts(ok)) == 1
    # loc 1 in phase 0 and loc -1 in phase 1 would share a key: a race reported
    folded = {"loc": np.array([1, -1]), "chunk": np.array([0, 1]), "phase": np.array([0, 1]),
              "mode": np.array([0, 0])}
    bad = [
        (folded, r"events\['loc'\] must be >= 0, got -1"),
        ({**ok, "phase": np.array([0, -1])}, r"events\['phase'\] must be >= 0"),
        ({**ok, "loc": np.array([3.0, 3.5])}, r"events\['loc'\] must be a 1-D integer array"),
        ({**ok, "chunk": np.array([[0, 1]])}, r"events\['chunk'\] must be a 1-D"),
        ({**ok, "mode": np.array([0, 7])}, r"events\['mode'\] must be 0 \(plain\)"),
        ({**ok, "chunk": np.array([0, 1, 2])}, "must have one length, got 2, 3, 2, 2"),
        ({k: v for k, v in ok.items() if k != "phase"}, "no 'phase' array"),
        ({**ok, "loc": np.array([2**62, 1]), "phase": np.array([0, 3])}, "too large to key"),
        ({**ok, "loc": np.array([2**63, 1], dtype=np.uint64)}, r"must be < 2\*\*63"),
    ]
    for events, message in bad:
        with pytest.raises(ValueError, match=message):
            schedule.find_conflicts(events)
    with pytest.raises(TypeError, match="dict of arrays"):
        schedule.find_conflicts([1, 2])


@pytest.mark.parametrize("method", ["full-list", "private", "atomic"])
def test_row_chunks_are_balanced_by_the_models_weight(method):
    """The row chunks are cut so that entries plus TOUCH_COST x touching ones are even:
    each chunk within two rows' cost of the ideal share, for the half and the full
    list (cut by entries alone, the full list is 2% uneven at 16 on a settled bed)."""
    s = dempar.settle(12, 6)
    s.step(3000)
    s.engine.rebuild(1)          # the chunks' touching counts are those of now
    i, j, _, _ = s.engine.half_list()
    per_row = np.bincount(i, minlength=s.n) + (np.bincount(j, minlength=s.n)
                                               if method == "full-list" else 0)
    row_max = (1 + schedule.TOUCH_COST) * per_row.max()
    code = method_code(method)
    for t in (4, 16):
        w = s.engine.work_counts(code, t)[:, 0, :]
        cost = w[0] + schedule.TOUCH_COST * w[1]
        assert np.abs(cost - cost.sum() / t).max() <= 2 * row_max, (t, cost)


def test_bounds_for_many_thread_counts_are_the_single_bounds():
    """speedup_bounds over a list of thread counts gives each speedup_bound, and refuses
    what is not a list of counts."""
    s = dempar.settle(12, 6)
    s.step(3000)
    for method in ("critical-boundary", "hybrid", "multicolour"):
        assert schedule.speedup_bounds(s, method, [1, 3, 16]) == [
            schedule.speedup_bound(s, method, t) for t in (1, 3, 16)]
    with pytest.raises(ValueError, match="list of thread counts"):
        schedule.speedup_bounds(s, "private", 4)
