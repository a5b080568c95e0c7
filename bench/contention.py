"""What another busy OpenMP process costs a dempar run, by libgomp wait policy.

    python bench/contention.py --out docs/results/<machine>/contention/contention [--threads 2]

Each sample is a fresh interpreter that steps a 1,000-sphere settle bed
(``--steps`` after 200 warm-up steps) on ``--threads`` threads, under one of
the environments below, alone or beside a "hog": another dempar process
stepping a 4,000-sphere bed on as many threads as the machine has CPUs, with
libgomp's default wait policy.  An OpenMP barrier's waiting threads spin
before they sleep (libgomp: ``GOMP_SPINCOUNT``, 300,000 spins by default, or
sleep at once with ``OMP_WAIT_POLICY=passive``); when the other process holds
the cores, a spinning thread can keep the one it waits for off the CPU.
Samples that exceed ``--timeout`` seconds are recorded as such.  Writes
``<out>.json`` and ``<out>.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from dempar.bench.args import output_paths, positive_int, threads
from dempar.bench.machine import machine_info, software_info

#: the environments compared: name -> variables set (a fresh copy of this process's);
#: each runs on --threads threads, and "default" on 1 thread too
SETTINGS = {
    "default": {},
    "GOMP_SPINCOUNT=10000": {"GOMP_SPINCOUNT": "10000"},
    "OMP_WAIT_POLICY=passive": {"OMP_WAIT_POLICY": "passive"},
}

_SAMPLE = """
import sys, time, dempar
s = dempar.settle(10, 10)
s.step(200, threads={threads})
t = time.perf_counter()
s.step({steps}, threads={threads})
print((time.perf_counter() - t) / ({steps} * s.n) * 1e9)
"""

_HOG = """
import dempar, os
s = dempar.settle(20, 10)
while True:
    s.step(200, threads=len(os.sched_getaffinity(0)))
"""


def _env(extra: dict) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    return {**env, **extra}


def sample(threads: int, steps: int, extra: dict, timeout: float) -> float | None:
    """ns per particle-step of one fresh run, or None past the timeout."""
    code = _SAMPLE.format(threads=threads, steps=steps)
    try:
        r = subprocess.run([sys.executable, "-c", code], env=_env(extra), capture_output=True,
                           text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None
    if r.returncode != 0:
        why = (r.stderr.strip().splitlines() or [f"exit status {r.returncode}"])[-1]
        raise SystemExit(f"contention.py: a sample run failed: {why}")
    return float(r.stdout.split()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="output prefix (writes .json and .md)")
    p.add_argument("--threads", type=threads, default=2, help="threads of the measured run")
    p.add_argument("--steps", type=positive_int, default=300, help="measured steps per sample")
    p.add_argument("--repeats", type=positive_int, default=3, help="samples per cell (default 3)")
    p.add_argument("--timeout", type=float, default=30.0, help="seconds before a sample is "
                   "given up (default 30)")
    args = p.parse_args(argv)
    if not args.timeout > 0 or args.timeout == float("inf"):
        p.error(f"--timeout: expected a finite number of seconds > 0, got {args.timeout}")
    json_path, md_path = output_paths(p, args.out)
    cells: dict[str, dict[str, list]] = {"alone": {}, "beside a busy process": {}}
    for load in cells:
        hog = None
        if load != "alone":
            hog = subprocess.Popen([sys.executable, "-c", _HOG], env=_env({}),
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            time.sleep(2.0)
        try:
            for r in range(args.repeats):
                for name, extra in SETTINGS.items():
                    cells[load].setdefault(f"{args.threads} threads, {name}", []).append(
                        sample(args.threads, args.steps, extra, args.timeout))
                cells[load].setdefault("1 thread, default", []).append(
                    sample(1, args.steps, {}, args.timeout))
                print(f"{load}: repeat {r + 1}/{args.repeats} done", file=sys.stderr)
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()
    result = {"threads": args.threads, "steps": args.steps, "repeats": args.repeats,
              "timeout_s": args.timeout, "machine": machine_info(), "software": software_info(),
              "ns_per_particle_step": cells}
    json_path.write_text(json.dumps(result, indent=2))

    def show(v: list) -> str:
        done = [x for x in v if x is not None]
        if not done:
            return f"all > {args.timeout:g} s"
        cell = f"{statistics.median(done):.1f} ({min(done):.1f}-{max(done):.1f})"
        return cell + (f", {len(v) - len(done)} > {args.timeout:g} s" if len(done) < len(v) else "")

    sw, mach = result["software"], result["machine"]
    lines = [f"settle 10 x 10 (1,000 spheres), {args.steps} steps on {args.threads} threads after "
             f"200 warm-up steps, each sample a fresh process; ns per particle-step, median "
             f"(min-max) of {args.repeats}; {mach.get('cpu_model')}, {mach.get('usable_cores')} "
             f"usable CPUs; dempar commit {str(sw['git_commit'])[:12]}"
             + (" + uncommitted changes" if sw["git_dirty"] else ""), "",
             "| run | " + " | ".join(cells) + " |", "|---|" + "---|" * len(cells)]
    for name in cells["alone"]:
        lines.append(f"| {name} | " + " | ".join(show(cells[c][name]) for c in cells) + " |")
    md_path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
