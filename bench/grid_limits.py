"""Two beds that the cell grid serves badly, each beside the bed it spoils.

    python bench/grid_limits.py [--repeats 5]

Cells are as wide as the largest contact distance (largest diameter + skin),
and on an open axis the grid spans the spheres' extent with at most 8 N + 4096
cells.  So one sphere ten times larger than the others puts ~1,000 small ones
in each cell, and one sphere far out on open axes stretches the cells until the
bed falls into a few of them: the list build then compares most pairs of a
cell's neighbourhood.  Prints milliseconds per neighbour-list build (one
thread, median of ``--repeats``) for each pair of beds.
"""

from __future__ import annotations

import argparse
import statistics
import sys

import numpy as np

import dempar
from dempar import Box, ContactModel, ParticleSystem, Periodic, Walls
from dempar.bench.args import positive_int
from dempar.bench.timing import seconds


def build_ms(system: ParticleSystem, repeats: int) -> float:
    """Median milliseconds of one list build (binning, sort and list) on one thread."""
    times = [seconds(lambda: system.engine.rebuild(1)) for _ in range(repeats)]
    return 1e3 * statistics.median(times)


def beds():
    """(name, system) pairs: each spoiled bed follows the one it spoils."""
    contact = ContactModel(2000.0, 50.0)
    axis = np.arange(30) * 0.11 + 0.055
    small = np.stack(np.meshgrid(axis, axis, np.arange(15) * 0.11 + 0.055, indexing="ij"),
                     -1).reshape(-1, 3)
    box = Box(Periodic(0, 3.3), Periodic(0, 3.3), Walls(0.0, None))
    yield ("13,500 spheres of radius 0.05",
           ParticleSystem(small, 0.05, 1.0, box=box, contact=contact, dt=1e-4))
    yield ("the same and one of radius 0.5 above them",
           ParticleSystem(np.vstack([small, [[1.65, 1.65, 3.0]]]),
                          np.append(np.full(len(small), 0.05), 0.5), 1.0,
                          box=box, contact=contact, dt=1e-4))
    bed = dempar.settle(20, 10)
    floor = Box(z=Walls(0.0, None))               # x and y open
    yield ("settle 20 x 10 (4,000 spheres), x and y open",
           ParticleSystem(bed.positions, 0.5, 1.0, box=floor, contact=contact, dt=bed.dt))
    yield ("the same and one sphere at (1e4, 1e4, 5)",
           ParticleSystem(np.vstack([bed.positions, [[1e4, 1e4, 5.0]]]), 0.5, 1.0, box=floor,
                          contact=contact, dt=bed.dt))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=positive_int, default=5, help="builds timed per bed")
    args = p.parse_args(argv)
    print("| bed | ms per list build |\n|---|---|")
    for name, system in beds():
        print(f"| {name} | {build_ms(system, args.repeats):.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
