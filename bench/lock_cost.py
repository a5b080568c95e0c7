"""What a critical section costs one pair update, in the schedule model's entry-units.

    python bench/lock_cost.py --out docs/results/<machine>/lock-cost/lock-cost-small [--size small]

The settle bed is built and warmed up once; then each repeat times ``--evals``
force evaluations at 1 thread of ``critical`` (every touching pair's two
writes inside one critical section) and of the unprotected variant (the same
chunk loop with plain writes, which cannot race on one thread), interleaved.
With E entries and C touching ones, the unprotected time over E +
TOUCH_COST C is the model's entry-unit, and (critical - unprotected) / C in
those units is the lock's cost per pair update, uncontended: the
``LOCK_COST`` default of :func:`dempar.schedule.speedup_bound`.  Writes
``<out>.json`` and ``<out>.md``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import dempar
from dempar import schedule
from dempar.bench.args import nonneg_int, output_paths, positive_int, warmup_steps
from dempar.bench.machine import software_info
from dempar.scenes import SIZES
from dempar.methods import method_code


def force_seconds(bed, method: str, evals: int) -> float:
    """Seconds of one force evaluation of ``method`` at 1 thread, the mean of ``evals``."""
    c = bed.copy()
    c.compute_forces(method, 1)
    c.reset_timings()
    for _ in range(evals):
        c.compute_forces(method, 1)
    return c.timings["force"] / evals


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True,
                   help="output prefix (writes .json and .md)")
    p.add_argument("--size", default="small", choices=list(SIZES), help="settle size (default small)")
    p.add_argument("--warmup", type=nonneg_int, default=None,
                   help="warm-up steps (default: the benchmark's, 5000 at small)")
    p.add_argument("--evals", type=positive_int, default=200, help="force evaluations per sample")
    p.add_argument("--repeats", type=positive_int, default=7, help="interleaved repeats (default 7)")
    args = p.parse_args(argv)
    json_path, md_path = output_paths(p, args.out)
    warmup = warmup_steps(args)
    bed = dempar.settle(size=args.size)
    bed.step(warmup, "multicolour", 2)
    w = bed.engine.work_counts(method_code("critical"), 1)
    entries, touching, locked = (int(w[k].sum()) for k in range(3))
    if locked == 0:
        p.error(f"after {warmup} warm-up steps no spheres touch, so no update takes the lock; "
                "warm up longer (the default packs the bed)")
    samples: dict[str, list[float]] = {"unprotected": [], "critical": []}
    for r in range(args.repeats):
        for m in samples:
            samples[m].append(force_seconds(bed, m, args.evals))
        print(f"repeat {r + 1}/{args.repeats} done", file=sys.stderr)
    med = {m: statistics.median(v) for m, v in samples.items()}
    unit = med["unprotected"] / (entries + schedule.TOUCH_COST * touching)
    lock = (med["critical"] - med["unprotected"]) / locked / unit
    result = {"size": args.size, "n": bed.n, "warmup": warmup, "evals": args.evals,
              "repeats": args.repeats, "software": software_info(),
              "entries": entries, "touching": touching, "locked_pair_updates": locked,
              "touch_cost": schedule.TOUCH_COST, "seconds_per_evaluation": samples,
              "ns_per_entry_unit": 1e9 * unit, "lock_cost_entry_units": lock,
              "model_default_lock_cost": schedule.LOCK_COST}
    json_path.write_text(json.dumps(result, indent=2))
    sw = result["software"]
    lines = [f"settle {args.size} (N = {bed.n}) after {warmup} warm-up steps: {entries} half-list "
             f"entries, {touching} touching; force evaluations at 1 thread, {args.evals} per sample, "
             f"median of {args.repeats} interleaved repeats (min-max); dempar commit "
             f"{str(sw['git_commit'])[:12]}" + (" + uncommitted changes" if sw["git_dirty"] else "")
             + f", {sw['kernels']} kernels", "",
             "| variant | ms per evaluation |", "|---|---|"]
    for m, v in samples.items():
        lines.append(f"| {m} | {1e3 * med[m]:.3f} ({1e3 * min(v):.3f}-{1e3 * max(v):.3f}) |")
    lines += ["", f"Entry-unit (unprotected / (entries + {schedule.TOUCH_COST:g} touching)): "
              f"{1e9 * unit:.2f} ns.  Lock cost per pair update: **{lock:.2f}** entry-units "
              f"({1e9 * lock * unit:.1f} ns); the model's default is {schedule.LOCK_COST:g}."]
    md_path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
