"""Each thread's busy time in the force phase, repeat by repeat: where a 2-thread run loses.

    python bench/thread_balance.py --out docs/results/<machine>/thread-balance/thread-balance-large --size large

One ``settle`` bed is warmed up; then every repeat times each method and thread
count on a copy of it (interleaved, as the other side-by-side scripts) and keeps,
besides the wall time, the force phase's time and every thread's busy time in it
(``ParticleSystem.thread_timings``: barrier waits left out).  A repeat in which
one thread's busy time grows while the other's stays at its share shows a core
that ran slower for a while: a method with static chunks (``private``) waits for
it at the barrier, one that shares pieces out (``multicolour``) does not.
Writes ``<out>.json`` and ``<out>.md``.
"""

from __future__ import annotations

import json
import statistics
import sys

import dempar
from dempar.bench.args import output_paths, side_by_side_parser, warmup_steps
from dempar.bench.machine import software_info
from dempar.bench.report import OVER
from dempar.bench.timing import step_seconds
from dempar.threads import physical_cores


def sample(bed, method: str, threads: int, steps: int) -> dict:
    """Wall and force-phase seconds of ``steps`` steps on a copy, and each thread's busy time."""
    s = bed.copy()
    s.step(20, method, threads)
    s.reset_timings()
    wall = step_seconds(s, steps, method, threads)
    busy = s.thread_timings["force"]
    return {"wall": wall, "force": s.timings["force"], "busy": [float(b) for b in busy]}


def markdown(res: dict) -> str:
    lines = [f"# Force-phase busy time per thread: settle {res['size']}, N = {res['n']}, "
             f"{res['steps']} steps per sample", "",
             f"Command: `{res['command']}`; software: {res['software']}", "",
             "| method @ threads | repeat | wall s | force s | busy s per thread | busiest / mean |",
             "|---|---|---|---|---|---|"]
    phys = physical_cores()
    for key, runs in res["samples"].items():
        # more threads than cores: they share one, so their balance is not scaling's
        over = f" ({OVER})" if int(key.split("@")[1]) > phys else ""
        for k, r in enumerate(runs):
            mean = statistics.mean(r["busy"])
            lines.append(f"| {key}{over} | {k + 1} | {r['wall']:.3f} | {r['force']:.3f} | "
                         + ", ".join(f"{b:.3f}" for b in r["busy"])
                         + f" | {max(r['busy']) / mean:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = side_by_side_parser(__doc__, methods_default="private,multicolour", repeats_default=6)
    args = p.parse_args(argv)
    json_path, md_path = output_paths(p, args.out)
    bed = dempar.settle(size=args.size)
    bed.step(warmup_steps(args), "multicolour", max(args.threads))
    samples: dict[str, list[dict]] = {f"{m}@{t}": [] for m in args.methods for t in args.threads}
    for r in range(args.repeats):
        for m in args.methods:
            for t in args.threads:
                samples[f"{m}@{t}"].append(sample(bed, m, t, args.steps))
        print(f"repeat {r + 1}/{args.repeats} done", file=sys.stderr)
    res = {"command": "python " + " ".join([sys.argv[0]] + (argv or sys.argv[1:])),
           "software": software_info(), "size": args.size, "n": bed.n, "steps": args.steps,
           "repeats": args.repeats, "samples": samples}
    json_path.write_text(json.dumps(res, indent=1))
    md_path.write_text(markdown(res))
    print(md_path.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
