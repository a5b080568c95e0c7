"""Draw the multicolour block sweep (docs/figures/block_sweep.png and .svg).

    python docs/figures/block_sweep.py

The picture is the 2D analogue of dempar's 3D rule (blocks of 2x2 cells and 4
colours in 2D; 2x2x2 cells and 8 colours in 3D).  The module also holds the
brute-force checks that docs/methods.md quotes and tests/docs/test_docs.py runs: the
block rule covers every neighbouring cell pair exactly once with disjoint
same-colour write sets, and the usual half stencil with the same colours does not.
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path


HERE = Path(__file__).resolve().parent


# --------------------------------------------------------------------------
# the rules, in any dimension, by brute force


def _wrap(c, shape, periodic):
    out = []
    for x, n, p in zip(c, shape, periodic):
        if p:
            x %= n
        elif not 0 <= x < n:
            return None
        out.append(x)
    return tuple(out)


def neighbour_pairs(shape, periodic):
    """Every unordered pair of cells at Chebyshev distance <= 1 (self pairs included)."""
    pairs = set()
    dim = len(shape)
    for p in itertools.product(*(range(n) for n in shape)):
        for d in itertools.product((-1, 0, 1), repeat=dim):
            q = _wrap(tuple(a + b for a, b in zip(p, d)), shape, periodic)
            if q is not None:
                pairs.add((min(p, q), max(p, q)))
    return pairs


def block_rule(shape, periodic):
    """Block C: cells C + {0,1}^dim; it handles the pairs whose component-wise minimum
    (taken across a periodic seam as the lower of the two neighbouring coordinates)
    is C.  Returns {block corner: list of cell pairs}."""
    dim = len(shape)
    blocks = {}
    for c in itertools.product(*(range(n) for n in shape)):
        cells = [_wrap(tuple(a + b for a, b in zip(c, o)), shape, periodic)
                 for o in itertools.product((0, 1), repeat=dim)]
        cells = [x for x in cells if x is not None]
        handled = set()
        for p, q in itertools.combinations_with_replacement(cells, 2):
            # the pair's lower corner, per axis, is C's coordinate when both cells
            # lie in {C, C+1} on that axis: the rule "min(P, Q) = C"
            key = (min(p, q), max(p, q))
            lower = []
            for ax in range(dim):
                a, b = p[ax], q[ax]
                lo = c[ax]
                hi = (lo + 1) % shape[ax] if periodic[ax] else lo + 1
                if {a, b} <= {lo, hi} and (a == lo or b == lo or shape[ax] == 1):
                    lower.append(True)
                else:
                    lower.append(False)
            if all(lower):
                handled.add(key)
        blocks[c] = sorted(handled)
    return blocks


def writes(cells_pairs):
    return {x for pair in cells_pairs for x in pair}


def check_block_rule(shape, periodic=None):
    """(each neighbour pair handled exactly once, number of same-colour write conflicts)."""
    periodic = periodic or (False,) * len(shape)
    blocks = block_rule(shape, periodic)
    count = {}
    for pairs in blocks.values():
        for pr in pairs:
            count[pr] = count.get(pr, 0) + 1
    once = count.keys() == neighbour_pairs(shape, periodic) and set(count.values()) == {1}
    return once, _conflicts({c: writes(p) for c, p in blocks.items() if p})


def check_half_stencil(shape):
    """Write conflicts of parity colours with the usual half stencil (walled grid)."""
    dim = len(shape)
    half = [d for d in itertools.product((-1, 0, 1), repeat=dim) if d[::-1] >= (0,) * dim]
    ws = {}
    for c in itertools.product(*(range(n) for n in shape)):
        w = {_wrap(tuple(a + b for a, b in zip(c, d)), shape, (False,) * dim) for d in half}
        ws[c] = {x for x in w if x is not None}
    return _conflicts(ws)


def _conflicts(write_sets):
    n = 0
    by_colour = {}
    for c, w in write_sets.items():
        by_colour.setdefault(tuple(x % 2 for x in c), []).append(w)
    for sets in by_colour.values():
        seen = {}
        for w in sets:
            for x in w:
                seen[x] = seen.get(x, 0) + 1
        n += sum(1 for v in seen.values() if v > 1)
    return n


# --------------------------------------------------------------------------
# the picture

COLOURS = ["#4c72b0", "#dd8452", "#55a868", "#c44e52"]  # parity (0,0) (1,0) (0,1) (1,1)


def _grid(ax, nx, ny, title):
    for i in range(nx + 1):
        ax.plot([i, i], [0, ny], color="0.75", lw=0.8, zorder=1)
    for j in range(ny + 1):
        ax.plot([0, nx], [j, j], color="0.75", lw=0.8, zorder=1)
    ax.set_xlim(-0.3, nx + 0.3)
    ax.set_ylim(-0.3, ny + 0.3)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(title, fontsize=10, loc="left")


def _cell(ax, c, color, alpha=0.6, hatch=None, lw=0.0, zorder=2):
    from matplotlib.patches import Rectangle

    ax.add_patch(Rectangle(c, 1, 1, facecolor=color, alpha=alpha, hatch=hatch, lw=lw,
                           edgecolor="k" if lw else "none", zorder=zorder))


def draw(path_stem: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    matplotlib.rcParams["svg.hashsalt"] = "dempar"  # reproducible SVG ids
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, Rectangle

    fig, axs = plt.subplots(2, 2, figsize=(10, 9))
    nx, ny = 8, 6

    # (a) one block and the cell pairs it handles (a smaller grid: bigger cells)
    ax = axs[0, 0]
    ga = (5, 4)
    _grid(ax, *ga, "(a) block C = cells C + {0,1}²: the pairs whose minimum is C")
    ax.set_xlim(-0.2, ga[0] + 0.2)
    ax.set_ylim(-0.2, ga[1] + 0.2)
    c = (1, 1)
    for o in itertools.product((0, 1), repeat=2):
        _cell(ax, (c[0] + o[0], c[1] + o[1]), COLOURS[0], 0.25)
    _cell(ax, c, COLOURS[0], 0.55)
    ax.text(c[0] + 0.3, c[1] + 0.3, "C", ha="center", va="center", fontsize=13,
            weight="bold", zorder=5)
    centre = lambda q: (q[0] + 0.5, q[1] + 0.5)  # noqa: E731
    pairs = block_rule(ga, (False, False))[c]
    for p, q in pairs:
        if p == q:
            ax.add_patch(FancyArrowPatch((p[0] + 0.62, p[1] + 0.42), (p[0] + 0.42, p[1] + 0.62),
                                         arrowstyle="->", mutation_scale=10, color="k",
                                         lw=1.2, zorder=4, connectionstyle="arc3,rad=-1.6"))
            continue
        ax.add_patch(FancyArrowPatch(centre(p), centre(q), arrowstyle="<->",
                                     mutation_scale=14, color="k", lw=1.5, zorder=4,
                                     shrinkA=6, shrinkB=6, connectionstyle="arc3,rad=0.1"))
    ax.text(0.05, -0.2, f"{len(pairs)} cell pairs (the self pair C-C included); in 3D "
            "1 + 13 = 14,\nthe same work as the 13-neighbour half stencil",
            fontsize=8.5, va="top")

    # (b) the colours and the sweep order
    ax = axs[0, 1]
    _grid(ax, nx, ny, "(b) colour of a block = parity of its corner; colours run in turn")
    for i in range(nx):
        for j in range(ny):
            k = (i % 2) + 2 * (j % 2)
            _cell(ax, (i, j), COLOURS[k], 0.55)
            ax.text(i + 0.5, j + 0.5, str(k + 1), ha="center", va="center", fontsize=9,
                    zorder=5)
    ax.text(0.1, -0.25, "phase k: every block whose corner has colour k, in parallel,\n"
            "full action-reaction, no locks; a barrier between phases (8 in 3D)",
            fontsize=8.5, va="top")

    # (c) one phase: disjoint write sets
    ax = axs[1, 0]
    _grid(ax, nx, ny, "(c) phase 1: the blocks' write sets are disjoint")
    tints = ["#1f3f7a", "#4c72b0", "#8fb0e0", "#2a5599"]
    n = 0
    for i in range(0, nx, 2):
        for j in range(0, ny, 2):
            ax.add_patch(Rectangle((i + 0.06, j + 0.06), 1.88, 1.88, facecolor=tints[n % 4],
                                   alpha=0.55, edgecolor="k", lw=1.2, zorder=3))
            ax.text(i + 0.5, j + 0.5, "C", ha="center", va="center", fontsize=9,
                    color="w", weight="bold", zorder=5)
            n += 1
    ax.text(0.1, -0.25, "corners of one colour are 2 apart on some axis, and a block\n"
            "writes only its own 2x2 cells: no particle has two writers",
            fontsize=8.5, va="top")

    # (d) why the half stencil races with 8 (here 4) colours
    ax = axs[1, 1]
    _grid(ax, nx, ny, "(d) half stencil + parity colours races")
    half = [d for d in itertools.product((-1, 0, 1), repeat=2) if d[::-1] >= (0, 0)]
    a, b = (2, 2), (4, 2)
    for base, col in ((a, COLOURS[0]), (b, COLOURS[3])):
        for d in half:
            _cell(ax, (base[0] + d[0], base[1] + d[1]), col, 0.35)
    clash = (3, 3)
    _cell(ax, clash, "none", 1.0, hatch="xxx", lw=2.0, zorder=4)
    ax.text(a[0] + 0.5, a[1] + 0.5, "A", ha="center", va="center", fontsize=12, weight="bold")
    ax.text(b[0] + 0.5, b[1] + 0.5, "B", ha="center", va="center", fontsize=12, weight="bold")
    ax.text(0.1, -0.25, "A and B = A + (2, 0) share a colour; A writes A + (1, 1), B writes\n"
            "B + (-1, 1): the same cell, from two threads at once",
            fontsize=8.5, va="top")

    fig.suptitle("dempar multicolour: the block sweep (2D picture of the 3D rule)", fontsize=12)
    fig.tight_layout(rect=(0, 0, 1, 0.97), h_pad=3.0)
    out = []
    for ext in ("png", "svg"):
        p = path_stem.with_suffix("." + ext)
        fig.savefig(p, dpi=110, metadata={"Date": None} if ext == "svg" else None)
        out.append(p)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    assert check_block_rule((8, 6)) == (True, 0)
    assert check_half_stencil((8, 6)) > 0
    for p in draw(HERE / "block_sweep"):
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
