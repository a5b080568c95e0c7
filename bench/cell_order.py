"""Rows cut across the axis with the most cells (the default) against across z, in one run.

    python bench/cell_order.py --out docs/results/<machine>/cell-order/cell-order-small [--size small]

The row methods' chunks are runs of layers of the cell index's outermost axis,
the axis with the most cells; the alternative is z, the height of a ``settle``
bed.  This script warms one bed, then builds two systems of
that same state, one per order (``Engine.force_outer_axis``), and reports for each:
the outer axis and grid; private's buffered rows per particle at T chunks (rows its
buffers zero and reduce every step: the interface between chunks); the schedule
model's bound (``dempar.schedule.speedup_bound``) at T; and ns per particle-step of
each method and thread count, the two orders interleaved (A B A B ...) so that
machine noise hits both alike.  Writes ``<out>.json`` and ``<out>.md``.
"""

from __future__ import annotations

import json
import statistics
import sys

import numpy as np

import dempar
import dempar.schedule
from dempar.bench.args import output_paths, side_by_side_parser, thread_list, warmup_steps
from dempar.bench.machine import software_info
from dempar.bench.timing import ns_per_particle_step, step_seconds

ORDERS = {"most cells": -1, "z": 2}


def rebuilt(bed: dempar.ParticleSystem, axis: int) -> dempar.ParticleSystem:
    """A system in bed's state whose rows are cut across ``axis`` (-1: the default)."""
    s = dempar.ParticleSystem(bed.positions, bed.radii, bed.masses, bed.velocities,
                              box=bed.box, contact=bed.contact, gravity=bed.gravity,
                              dt=bed.dt, skin=bed.skin)
    s.engine.force_outer_axis(axis)
    s.engine.rebuild()
    return s


def buffered_rows(s: dempar.ParticleSystem, chunks: int) -> float:
    b = s.engine.private_bands(chunks)
    return float((b[:, :, 1] - b[:, :, 0]).clip(0).sum()) / s.n


def main(argv=None) -> int:
    p = side_by_side_parser(__doc__, methods_default="multicolour,private", repeats_default=9)
    p.add_argument("--chunks", type=thread_list, default="2,4,8,16,32",
                   help="chunk counts of the band and model rows")
    args = p.parse_args(argv)
    json_path, md_path = output_paths(p, args.out)
    methods, threads, chunks, warmup = args.methods, args.threads, args.chunks, warmup_steps(args)
    bed = dempar.settle(size=args.size)
    bed.step(warmup, "multicolour", max(threads))
    systems = {name: rebuilt(bed, axis) for name, axis in ORDERS.items()}
    layout = {}
    for name, s in systems.items():
        strides = s.engine.cell_strides()
        layout[name] = {
            "grid": list(s.engine.grid()[0]), "outer": "xyz"[int(np.argmax(strides))],
            "buffered_rows_per_particle": {str(c): buffered_rows(s, c) for c in chunks},
            "bound": {m: {str(c): dempar.schedule.speedup_bound(s, m, c) for c in chunks}
                      for m in methods},
        }
    samples = {name: {f"{m}@{t}": [] for m in methods for t in threads} for name in systems}
    for r in range(args.repeats):
        for m in methods:
            for t in threads:
                for name, s in systems.items():
                    s.step(20, m, t)
                    samples[name][f"{m}@{t}"].append(ns_per_particle_step(
                        step_seconds(s, args.steps, m, t), args.steps, s.n))
        print(f"repeat {r + 1}/{args.repeats} done", file=sys.stderr)
    res = {"command": "python " + " ".join([sys.argv[0]] + (argv or sys.argv[1:])),
           "software": software_info(), "size": args.size, "n": bed.n, "warmup": warmup,
           "steps": args.steps, "repeats": args.repeats, "layout": layout, "samples": samples}
    json_path.write_text(json.dumps(res, indent=1))
    md_path.write_text(markdown(res, methods, threads, chunks))
    print(md_path.read_text())
    return 0


def markdown(res: dict, methods, threads, chunks) -> str:
    lay, smp = res["layout"], res["samples"]
    lines = [f"# Cell order: settle {res['size']} ({res['n']:,} spheres), warmed {res['warmup']:,} steps",
             "", f"`{res['command']}`", "",
             "| rows cut across | grid | " + " | ".join(
                 f"buffered rows / particle, {c} chunks" for c in chunks) + " |",
             "|---|---|" + "---|" * len(chunks)]
    for name, d in lay.items():
        lines.append(f"| {d['outer']}: {name} | {' x '.join(map(str, d['grid']))} | "
                     + " | ".join(f"{d['buffered_rows_per_particle'][str(c)]:.3f}" for c in chunks) + " |")
    lines += ["", "Schedule model bound (`speedup_bound`):", "",
              "| rows cut across | method | " + " | ".join(f"{c}" for c in chunks) + " |",
              "|---|---|" + "---|" * len(chunks)]
    for name, d in lay.items():
        for m in methods:
            lines.append(f"| {d['outer']}: {name} | {m} | "
                         + " | ".join(f"{d['bound'][m][str(c)]:.2f}" for c in chunks) + " |")
    lines += ["", f"ns per particle-step, median (min-max) of {res['repeats']} interleaved repeats "
              f"of {res['steps']} steps:", "",
              "| rows cut across | " + " | ".join(f"{m}@{t}" for m in methods for t in threads) + " |",
              "|---|" + "---|" * (len(methods) * len(threads))]
    for name, d in lay.items():
        cells = []
        for m in methods:
            for t in threads:
                v = smp[name][f"{m}@{t}"]
                cells.append(f"{statistics.median(v):.1f} ({min(v):.1f}-{max(v):.1f})")
        lines.append(f"| {d['outer']}: {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
