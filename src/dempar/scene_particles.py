"""The particle sources of a scene file: one ``[particles]`` table (or one of
several ``[[particles]]`` groups) made into spheres.

A group is a simple cubic lattice, a random sequential placement (through
:func:`dempar.placement.place_random`, clear of the groups above it), a particle
file (``.npz``, ``.csv`` or a LAMMPS data file) or a list given in the table, with masses from
``mass`` or ``density`` where the source gives none, and a ``velocity`` and a
``fixed`` flag for the whole group.  Each reads its keys through the checked
table of :mod:`dempar.scenefile`, so that a bad value is named with its file, line
and key.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ._checks import positive
from .lammps import read_data
from .model import Box, Periodic
from .placement import Jammed, lattice, place_random
from .system import MAX_PARTICLES

if TYPE_CHECKING:
    from .scenefile import Table



def _masses_for(t: Table, radii: np.ndarray, given: np.ndarray | None) -> np.ndarray:
    if given is not None:
        has_m, has_d = t.has("mass"), t.has("density")
        if has_m or has_d:
            raise t.err("mass" if has_m else "density",
                        "masses are given per particle already; remove this key")
        if np.any(given <= 0):
            raise t.err("masses", "masses must be > 0")
        return given
    key = t.exactly_one("mass", "density")
    if key == "mass":
        m = np.full(radii.shape, t.number("mass", lo=0, lo_open=True))
    else:
        m = t.number("density", lo=0, lo_open=True) * (4.0 / 3.0) * math.pi * radii**3
    try:
        # the system's own bounds (m_i m_j must stay finite and nonzero), named here
        positive("masses", m, 1e150)
    except ValueError as exc:
        raise t.err(key, str(exc)) from None
    return m


def _lattice(t: Table):
    counts = t.vector("counts", required=True, integer=True, lo=1)
    radius = t.number("radius", required=True, lo=0, lo_open=True)
    t.present("spacing", True)           # a misspelling is named, as for other keys
    sp = t.get("spacing")
    spacing = (t.vector("spacing", lo=0, lo_open=True) if isinstance(sp, list)
               else t.number("spacing", lo=0, lo_open=True))
    half = 0.5 * np.asarray(spacing, dtype=float) * np.ones(3)
    origin = np.asarray(t.vector("origin", default=list(half)))
    jitter = t.number("jitter", 0.0, lo=0)
    seed = t.integer("seed", 0, lo=0)
    nx, ny, nz = counts
    if nx * ny * nz > MAX_PARTICLES:
        raise t.err("counts", f"{nx * ny * nz} particles is more than dempar supports")
    try:
        pos = lattice(counts, spacing, origin, jitter, seed)
    except ValueError as exc:
        raise t.err("jitter", str(exc)) from None
    return pos, np.full(len(pos), radius), None, None


#: the largest volume fraction a random group is placed at: random sequential addition
#: of equal spheres jams near 0.38, and this search (batches of candidates, a bounded
#: number of tries) reached 0.35 in seconds but not 0.36 in a periodic 10^3 box of
#: radius-0.5 spheres
RANDOM_FILL_LIMIT = 0.35


def _random(t: Table, box: Box, before: tuple[np.ndarray, np.ndarray]):
    """Random sequential placement; ``before`` (positions, radii) are the spheres of the
    groups above, which the new ones keep clear of (min_gap included)."""
    count = t.integer("count", required=True, lo=1)
    if t.exactly_one("radius", "radius_range") == "radius":
        rmin = rmax = t.number("radius", lo=0, lo_open=True)
    else:
        rmin, rmax = t.vector("radius_range", length=2, lo=0, lo_open=True)
        if rmax < rmin:
            raise t.err("radius_range", f"expected [min, max] with min <= max, got {[rmin, rmax]}")
    lo = np.array(t.vector("lo", required=True))
    hi = np.array(t.vector("hi", required=True))
    gap = t.number("min_gap", 0.0, lo=0)
    seed = t.integer("seed", 0, lo=0)
    with np.errstate(over="ignore"):
        ext = hi - lo
    if not np.isfinite(ext).all():
        raise t.err("hi", f"the region's extent hi - lo overflows a double, got lo = "
                    f"{lo.tolist()}, hi = {hi.tolist()}")
    periodic = [isinstance(a, Periodic) for a in box.axes]
    period = np.zeros(3)
    for d, ax in enumerate(box.axes):
        if isinstance(ax, Periodic):
            if not (math.isclose(lo[d], ax.lo) and math.isclose(hi[d], ax.hi)):
                raise t.err("lo" if not math.isclose(lo[d], ax.lo) else "hi",
                            f"on the periodic {'xyz'[d]} axis the region must span the box "
                            f"[{ax.lo:g}, {ax.hi:g}], got [{lo[d]:g}, {hi[d]:g}]")
            period[d] = ax.hi - ax.lo
        elif hi[d] - lo[d] < 2 * rmax:
            raise t.err("hi", f"the region is thinner than a sphere along {'xyz'[d]}")
    def refuse_fill(frac: float) -> None:
        if frac > RANDOM_FILL_LIMIT:
            raise t.err("count", f"{count} spheres would fill {frac:.3g} of the room the region "
                        f"gives them (less half a diameter per walled axis, with the earlier "
                        f"groups' spheres in it); random sequential placement stops near "
                        f"{RANDOM_FILL_LIMIT} (and slows well before it): enlarge the region, "
                        "place fewer spheres or use a lattice")

    # refuse at once what sequential placement cannot reach (it would try for hours).  A
    # wall keeps centres a radius away, so each walled axis loses half a diameter of room
    # (a walled 10^3 box of radius-0.5 spheres jammed at 0.32 of its whole volume, 0.375
    # of this one).  First for the radii's expected volume, before they are drawn (a
    # count of 10^18 would allocate them), then for the drawn ones and earlier groups'
    a, b = np.float64(rmin + 0.5 * gap), np.float64(rmax + 0.5 * gap)
    with np.errstate(over="ignore", invalid="ignore"):
        # in numpy floats: 1e300 overflows to inf, and is refused, not raised
        mean_r3 = (b**4 - a**4) / (4.0 * (b - a)) if rmax > rmin else a**3
    room = np.where(periodic, ext, ext - 0.5 * (rmin + rmax) - 0.5 * gap)
    if (room <= 0).any():
        # a negative room made the fraction negative, and the search ran on
        d = int(np.argmax(room <= 0))
        raise t.err("min_gap" if gap > 0 else "hi", f"the region leaves no room along "
                    f"{'xyz'[d]} for spheres of radius up to {rmax:g} kept {gap:g} apart")
    refuse_fill(float(4.0 / 3.0 * math.pi * count * mean_r3 / math.prod(room.tolist())))
    rng = np.random.default_rng(seed)
    radii = rng.uniform(rmin, rmax, size=count) if rmax > rmin else np.full(count, rmin)
    bx, br = before
    room = np.where(periodic, ext, ext - float(np.mean(radii)) - 0.5 * gap)
    inside = np.all((bx >= lo) & (bx <= hi), axis=1) if len(bx) else np.zeros(0, dtype=bool)
    refuse_fill(4.0 / 3.0 * math.pi * float(np.sum((radii + 0.5 * gap) ** 3)
                                            + np.sum((br[inside] + 0.5 * gap) ** 3))
                / math.prod(room.tolist()))
    # the placement grid's cells are 2 rmax + gap wide; in floats first: a huge
    # region's cell count overflows an int
    ncell_f = np.maximum(1.0, np.floor(ext / (2.0 * rmax + gap)))
    # a cell of side c holds at most this many centres 2 rmin apart (packing bound)
    ratio = (float(np.max(ext / ncell_f)) + 2 * rmin) / rmin
    cap_f = 0.7405 * ratio**3 / (4.0 / 3.0 * math.pi) + 1 if ratio < 1e100 else math.inf
    if not math.prod(ncell_f.tolist()) * cap_f <= 50_000_000:
        # cells are sized by the largest sphere, their capacity by the smallest
        raise t.err("hi", f"the region is too large for the random generator's grid, or "
                    f"the radii too unequal (largest / smallest {rmax / rmin:.3g}; the "
                    "groups of a scene can hold one size each)")
    try:
        pos = place_random(rng, radii, lo, hi, [period[d] if periodic[d] else None
                                                for d in range(3)],
                           min_gap=gap, present=before, max_batches=50 * count + 200)
    except Jammed as exc:
        raise t.err("count", f"placed only {exc.placed} of {count} spheres in the region "
                    f"(random sequential placement jams near a volume fraction of "
                    f"{RANDOM_FILL_LIMIT} of the room the region gives); enlarge the "
                    "region or use a lattice") from None
    return pos, radii, None, None


def _read_file(t: Table):
    name = t.string("path", required=True)
    p = Path(name)
    if not p.is_absolute():
        p = t.ctx.base_dir / p
    if not p.exists():
        raise t.err("path", f"file not found: {p}")
    vel = mass = held = None
    if p.suffix.lower() == ".npz":
        try:
            with np.load(p, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception as exc:  # noqa: BLE001 - any unreadable file
            raise t.err("path", f"cannot read {p} as .npz: {exc}") from None
        for k in ("positions", "radii"):
            if k not in data:
                raise t.err("path", f"{p} has no array '{k}' (found: {', '.join(data) or 'none'})")
        unknown = [k for k in data if k not in _FILE_ARRAYS]
        if unknown:
            # as a .csv's unknown column: a misspelt 'velocity' would be dropped unseen
            raise t.err("path", f"{p}: unknown array '{unknown[0]}' (a particle file holds "
                        f"{', '.join(_FILE_ARRAYS)})")
        if "fixed" in data:
            held = data["fixed"]
            if held.dtype != np.bool_:
                raise t.err("path", f"{p}: array 'fixed' holds {held.dtype} values, not booleans")
        def real(k):
            if k not in data:
                return None
            if data[k].dtype.kind not in "iuf":       # booleans are not radii
                raise t.err("path", f"{p}: array '{k}' holds {data[k].dtype} values, not real numbers")
            return np.asarray(data[k], float)

        pos, rad, mass, vel = real("positions"), real("radii"), real("masses"), real("velocities")
    elif p.suffix.lower() == ".csv":
        try:
            # utf-8-sig: spreadsheets write a byte-order mark before the header
            with open(p, newline="", encoding="utf-8-sig") as fh:
                reader = csv.reader(fh)
                rows, lines = [], []
                for r in reader:
                    if r and not r[0].lstrip().startswith("#"):
                        rows.append(r)
                        lines.append(reader.line_num)
        except UnicodeDecodeError as exc:
            raise t.err("path", f"{p}: not UTF-8 text (byte {exc.start})") from None
        if not rows:
            raise t.err("path", f"{p} is empty")
        head = [h.strip().lower() for h in rows[0]]
        if "r" in head and "radius" not in head:
            head[head.index("r")] = "radius"
        missing = [h for h in ("x", "y", "z", "radius") if h not in head]
        if missing:
            raise t.err("path", f"{p}: the header row must name x, y, z, radius "
                        f"(and optionally mass, vx, vy, vz, fixed); missing {', '.join(missing)}")
        unknown = [h for h in head if h not in ("x", "y", "z", "radius", "mass", "vx", "vy", "vz",
                                                "fixed")]
        if unknown:
            raise t.err("path", f"{p}: unknown column '{unknown[0]}'")
        twice = [h for i, h in enumerate(head) if h in head[:i]]
        if twice:
            raise t.err("path", f"{p}: column '{twice[0]}' appears twice")
        body = np.empty((len(rows) - 1, len(head)))
        for k, (r, line) in enumerate(zip(rows[1:], lines[1:])):
            if len(r) != len(head):
                raise t.err("path", f"{p}:{line}: {len(r)} fields, the header has {len(head)}")
            for c, (h, cell) in enumerate(zip(head, r)):
                try:
                    body[k, c] = float(cell)
                except ValueError:
                    raise t.err("path", f"{p}:{line}: column '{h}': not a number: {cell.strip()!r}"
                                + (" (fixed is 0 or 1)" if h == "fixed" else "")) from None
        if body.shape[0] == 0:
            raise t.err("path", f"{p}: no rows after the header")
        col = {h: body[:, i] for i, h in enumerate(head)}
        pos = np.column_stack([col["x"], col["y"], col["z"]])
        rad = col["radius"]
        mass = col.get("mass")
        if any(h in col for h in ("vx", "vy", "vz")):
            if not all(h in col for h in ("vx", "vy", "vz")):
                raise t.err("path", f"{p}: give all of vx, vy, vz or none")
            vel = np.column_stack([col["vx"], col["vy"], col["vz"]])
        if "fixed" in col:
            bad = np.flatnonzero(~np.isin(col["fixed"], (0.0, 1.0)))
            if bad.size:
                raise t.err("path", f"{p}:{lines[1 + bad[0]]}: column 'fixed' must hold 0 or "
                            f"1, got {col['fixed'][bad[0]]:g}")
            held = col["fixed"] == 1.0
    elif _lammps_data(p):
        try:
            data = read_data(p)
        except ValueError as exc:
            raise t.err("path", str(exc)) from None
        pos, rad, mass, vel = data["positions"], data["radii"], data["masses"], data["velocities"]
        if t.has("fixed_types"):
            held = _fixed_types(t, p, data["types"])
    else:
        what = "a folder" if p.is_dir() else str(p)
        raise t.err("path", f"expected a .npz, .csv or LAMMPS data (.data, .data.gz) file, got "
                    f"{what}")
    n = len(pos) if pos.ndim == 2 else 0
    if pos.ndim != 2 or pos.shape[1] != 3 or n == 0:
        raise t.err("path", f"{p}: positions must be (N, 3) with N >= 1, got {pos.shape}")
    for label, arr, shape in (("radii", rad, (n,)), ("masses", mass, (n,)), ("velocities", vel, (n, 3)),
                              ("fixed", held, (n,))):
        if arr is not None and arr.shape != shape:
            raise t.err("path", f"{p}: {label} must have shape {shape}, got {arr.shape}")
        if arr is not None and not np.all(np.isfinite(arr)):
            raise t.err("path", f"{p}: {label} has non-finite values")
    if not np.all(np.isfinite(pos)):
        raise t.err("path", f"{p}: positions has non-finite values")
    def where(k: int) -> str:
        if p.suffix.lower() == ".csv":
            return f"{p}:{lines[1 + k]}"
        return f"{p}: atom {data['ids'][k]}" if _lammps_data(p) else f"{p}: row {k}"

    for label, arr in (("radius", rad), ("mass", mass)):
        if arr is not None and np.any(arr <= 0):
            k = int(np.flatnonzero(arr <= 0)[0])
            raise t.err("path", f"{where(k)}: {label} must be > 0, got {arr[k]:g}")
    if held is not None and vel is not None and (vel[held] != 0).any():
        k = int(np.flatnonzero(held & (vel != 0).any(axis=1))[0])
        raise t.err("path", f"{where(k)}: a fixed sphere must be at rest, got velocity "
                    f"{vel[k].tolist()}")
    if held is not None and t.has("fixed"):
        raise t.err("fixed", f"{p} gives each row's fixed flag: drop this key (or the "
                    "file's fixed flags)")
    return pos, rad, mass, vel, held


def _lammps_data(p: Path) -> bool:
    """Whether ``p`` is named as a LAMMPS data file: ``*.data``, ``*.data.gz`` or, as
    LAMMPS's own examples name theirs, ``data.*``."""
    name = p.name.lower()
    return name.endswith((".data", ".data.gz")) or name.startswith("data.")


def _fixed_types(t: Table, p: Path, types: np.ndarray) -> np.ndarray:
    """The per-atom fixed flags of a data file's ``fixed_types = [..]`` (LAMMPS's frozen
    base is often one atom type, as type 2 of LAMMPS's chute benchmark)."""
    given = t.get("fixed_types")
    if not (isinstance(given, list) and given
            and all(isinstance(c, int) and not isinstance(c, bool) for c in given)):
        raise t.err("fixed_types", f"expected a list of atom types (integers), got {given!r}")
    absent = sorted(set(given) - set(types.tolist()))
    if absent:
        raise t.err("fixed_types", f"{p} has no atom of type {absent[0]} (its types: "
                    f"{', '.join(map(str, sorted(set(types.tolist()))))})")
    return np.isin(types, given)


def _listed(t: Table):
    pos = t.array("positions", (3,), required=True)
    n = len(pos)
    if n == 0:
        raise t.err("positions", "expected at least one particle")
    if t.exactly_one("radii", "radius", " (per particle / for all)") == "radii":
        rad = t.array("radii", ())
        if rad.shape != (n,):
            raise t.err("radii", f"expected {n} radii (one per position), got {len(rad)}")
        if np.any(rad <= 0):
            raise t.err("radii", "radii must be > 0")
    else:
        rad = np.full(n, t.number("radius", lo=0, lo_open=True))
    mass = t.array("masses", ())
    if mass is not None and mass.shape != (n,):
        raise t.err("masses", f"expected {n} masses, got {len(mass)}")
    vel = t.array("velocities", (3,))
    if vel is not None and vel.shape != (n, 3):
        raise t.err("velocities", f"expected {n} velocities, got {len(vel)}")
    return pos, rad, mass, vel


_KINDS = ("lattice", "random", "file", "list")
#: the arrays a particle .npz may hold (positions and radii required)
_FILE_ARRAYS = ("positions", "radii", "masses", "velocities", "fixed")


def particle_group(t: Table, box: Box, before: tuple[np.ndarray, np.ndarray]):
    """The spheres of one [particles] table ``t`` as (positions, radii, masses,
    velocities, fixed) arrays, the table's keys checked and its leftovers refused;
    ``before`` (positions, radii) are the spheres of the groups above it."""
    kind = t.string("kind", required=True, choices=_KINDS)
    rows = None     # a file's per-row fixed flags
    if kind == "lattice":
        pos, rad, mass, vel = _lattice(t)
    elif kind == "random":
        pos, rad, mass, vel = _random(t, box, before)
    elif kind == "file":
        pos, rad, mass, vel, rows = _read_file(t)
    else:
        pos, rad, mass, vel = _listed(t)
    mass = _masses_for(t, rad, mass)
    if vel is None:
        vel = np.tile(np.array(t.vector("velocity", default=[0.0, 0.0, 0.0])), (len(pos), 1))
    elif t.has("velocity"):
        raise t.err("velocity", "velocities are given per particle already; remove this key")
    if isinstance(t.data.get("fixed"), list):
        raise t.err("fixed", "holds a whole group (true or false); to hold some of its "
                    "spheres, put them in a group of their own, or use a particle file with "
                    "a fixed column")
    held = t.boolean("fixed", False)
    if held and (vel != 0).any():
        key = "velocity" if t.has("velocity") else "path" if kind == "file" else "velocities"
        raise t.err(key, "a fixed group stays at rest: its velocities must be zero"
                    + (" (the file gives velocities)" if key == "path" else ""))
    t.finish()
    held = np.full(len(pos), held)
    return pos, rad, mass, vel, held if rows is None else held | rows
