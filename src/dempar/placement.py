"""Random sequential placement of spheres in a box region.

One engine serves scene files' ``kind = "random"`` groups (no overlap, a
``min_gap``, clear of the groups above) and :func:`dempar.scenes.random_dense`
(test scenes with overlaps up to a fraction of the smaller radius).  Spheres are
placed one after another in the order of their radii; each draws batches of
candidate centres, uniform in the region less the wall margin, and takes the
first candidate of a batch that keeps clear of every sphere placed or present.
A batch of candidates costs about what one does in numpy, and near jamming, where
most candidates fail, the batch is what keeps the search fast.

Earlier spheres are kept by cell of a grid whose cells are at least the farthest
reach of a contact (``2 rmax + min_gap``), so that a candidate is tested against
those in the 27 cells around it: the same offenders as a test against all of
them.  Spheres already present that are larger than every new one are tested
against every candidate instead: cells sized for them would hold thousands of
small ones each.
"""

from __future__ import annotations

import numpy as np

#: candidates drawn at a time for one sphere
BATCH = 32


def lattice(counts, spacing, origin=None, jitter: float = 0.0, seed: int = 0) -> np.ndarray:
    """Jittered simple-cubic lattice of ``counts = (nx, ny, nz)`` sites, (nx*ny*nz, 3).

    Row ``ix + nx * (iy + ny * iz)`` sits at ``origin + spacing * (ix, iy, iz)``
    (``spacing`` a number or three; ``origin`` by default half a spacing) plus a
    uniform jitter in ``[-jitter, jitter)`` per coordinate from
    ``numpy.random.default_rng(seed)``.  Raises ValueError (message without the
    key's name) for a jitter over 10^6 half-spacings: the lattice would be lost, and
    the uniform draw's width ``2 jitter`` could overflow.
    """
    if jitter > 0.5 * float(np.min(spacing)) * 1e6:
        raise ValueError(f"{jitter:g} is over 10^6 half-spacings: the lattice would be lost")
    nx, ny, nz = counts
    if origin is None:
        origin = 0.5 * np.asarray(spacing, dtype=float) * np.ones(3)
    iz, iy, ix = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    idx = np.stack([ix.ravel(), iy.ravel(), iz.ravel()], axis=1)
    pos = idx * np.asarray(spacing) + origin
    rng = np.random.default_rng(seed)
    return pos + rng.uniform(-jitter, jitter, size=pos.shape)


class Jammed(Exception):
    """The search ran out of candidates: ``placed`` of the spheres were placed, in
    ``batches`` batches of :data:`BATCH` candidates."""

    def __init__(self, placed: int, batches: int):
        super().__init__(f"placed {placed} spheres in {batches} batches of candidates")
        self.placed, self.batches = placed, batches


class _Cells:
    """Indices of spheres by cell of the grid, slots growing as a cell fills."""

    def __init__(self, cells: int, width: int):
        self.slots = np.full((cells, width), -1, dtype=np.int64)
        self.count = np.zeros(self.slots.shape[0], dtype=np.int64)

    def add(self, cell: int, index: int) -> None:
        if self.count[cell] == self.slots.shape[1]:
            grown = np.full((self.slots.shape[0], 2 * self.slots.shape[1]), -1, dtype=np.int64)
            grown[:, :self.slots.shape[1]] = self.slots
            self.slots = grown
        self.slots[cell, self.count[cell]] = index
        self.count[cell] += 1


def place_random(rng: np.random.Generator, radii, lo, hi, periods, *, overlap: float = 0.0,
                 min_gap: float = 0.0, wall_margin: float = 1.0, present=None,
                 max_batches: int | None = None, max_cells: int | None = None) -> np.ndarray:
    """Centres for spheres of ``radii`` (N,), placed in that order; (N, 3).

    ``lo``, ``hi``: the region, 3-vectors; ``periods``: per axis the period of a
    periodic axis, which the region spans, or None on a walled or open one, where
    a centre keeps ``wall_margin`` x its radius from ``lo`` and ``hi``.  Two
    spheres i, j are accepted at a centre distance of at least ``r_i + r_j +
    min_gap - overlap * min(r_i, r_j)``: ``overlap`` is the deepest overlap
    allowed, as a fraction of the smaller radius (0: none).  ``present``
    (positions (M, 3), radii (M,)) are spheres already there, which the new ones
    keep clear of by the same rule.  ``max_batches`` (default 50 N + 200) bounds
    the batches of :data:`BATCH` candidates, beyond which :class:`Jammed` is
    raised; ``max_cells`` caps the grid's cells per axis (larger cells give the
    same result; the grid holds a row per cell, so a region much larger than its
    spheres wants a cap).  Candidates come from ``rng.random``, so a seeded generator
    gives the same centres every time.
    """
    radii = np.asarray(radii, dtype=float)
    count = len(radii)
    if count == 0:
        return np.zeros((0, 3))
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    periodic = [p is not None for p in periods]
    per = np.asarray(periodic)
    period = np.array([p if p is not None else 0.0 for p in periods], dtype=float)
    gap = float(min_gap)
    ext = hi - lo
    rmax = float(radii.max())
    bx, br = ((np.zeros((0, 3)), np.zeros(0)) if present is None
              else (np.asarray(present[0], dtype=float), np.asarray(present[1], dtype=float)))
    # the present spheres that can touch one placed in the region: on walled or open
    # axes within their radius + rmax + gap of it
    near = np.ones(len(bx), dtype=bool)
    for d in range(3):
        if not periodic[d]:
            near &= (bx[:, d] > lo[d] - br - rmax - gap) & (bx[:, d] < hi[d] + br + rmax + gap)
    bx, br = bx[near], br[near]
    big = br > rmax
    big_x, big_r = bx[big], br[big]
    bx, br = bx[~big], br[~big]
    ncell_f = np.maximum(1.0, np.floor(ext / (2.0 * rmax + gap)))
    if max_cells is not None:
        ncell_f = np.minimum(ncell_f, float(max(max_cells, 1)))
    csize = ext / ncell_f
    ncell = ncell_f.astype(int)
    # the present spheres are entries 0..m-1, kept in their cells (clamped at the
    # region's faces; wrapped on periodic axes), the new ones follow
    m = len(bx)
    flat = np.zeros(0, dtype=np.int64)
    if m:
        wrapped = np.where(per, lo + np.mod(bx - lo, np.where(per, ext, 1.0)), bx)
        bci = np.clip(np.floor((wrapped - lo) / csize), 0, ncell - 1).astype(np.int64)
        flat = np.ravel_multi_index(bci.T, tuple(ncell))
    cells = _Cells(int(np.prod(ncell)), max(8, int(np.bincount(flat).max()) if m else 0))
    for k in range(m):
        cells.add(int(flat[k]), k)
    offs = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)])
    pos = np.empty((m + count, 3))
    pos[:m] = bx
    all_r = np.concatenate([br, radii])
    if max_batches is None:
        max_batches = 50 * count + 200
    placed, batches = 0, 0
    while placed < count:
        batches += 1
        if batches > max_batches:
            raise Jammed(placed, batches - 1)
        r = radii[placed]
        margin = np.where(per, 0.0, wall_margin * r)
        c = lo + margin + rng.random((BATCH, 3)) * (ext - 2 * margin)
        ci = np.minimum(((c - lo) // csize).astype(np.int64), ncell - 1)
        nb = ci[:, None, :] + offs[None, :, :]
        valid = np.ones(nb.shape[:2], dtype=bool)
        for d in range(3):
            if periodic[d]:
                nb[..., d] %= ncell[d]
            else:
                valid &= (nb[..., d] >= 0) & (nb[..., d] < ncell[d])
                np.clip(nb[..., d], 0, ncell[d] - 1, out=nb[..., d])
        idx = cells.slots[np.ravel_multi_index((nb[..., 0], nb[..., 1], nb[..., 2]),
                                               tuple(ncell))]
        idx[~valid] = -1
        cand = np.nonzero(idx >= 0)[0]
        other = idx[idx >= 0]
        dv = pos[other] - c[cand]
        for d in range(3):
            if periodic[d]:
                dv[:, d] -= period[d] * np.round(dv[:, d] / period[d])
        close = np.einsum("ij,ij->i", dv, dv) < _reach(all_r[other], r, gap, overlap) ** 2
        ok = np.ones(BATCH, dtype=bool)
        ok[cand[close]] = False
        if len(big_x):
            db = big_x[None, :, :] - c[:, None, :]
            for d in range(3):
                if periodic[d]:
                    db[..., d] -= period[d] * np.round(db[..., d] / period[d])
            ok &= ~(np.einsum("ijk,ijk->ij", db, db)
                    < _reach(big_r[None, :], r, gap, overlap) ** 2).any(axis=1)
        if not ok.any():
            continue
        k = int(np.argmax(ok))
        pos[m + placed] = c[k]
        cells.add(int(np.ravel_multi_index(tuple(ci[k]), tuple(ncell))), m + placed)
        placed += 1
    return pos[m:]


def _reach(others: np.ndarray, r: float, gap: float, overlap: float) -> np.ndarray:
    """The least centre distance accepted between a sphere of radius ``r`` and ``others``."""
    reach = others + r + gap
    if overlap:
        reach = reach - overlap * np.minimum(others, r)
    return reach
