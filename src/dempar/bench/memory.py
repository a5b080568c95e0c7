"""Peak memory of one method's run, measured in a process of its own.

``ru_maxrss`` is the peak resident set size of the whole process over its whole
life, so it can only be read honestly in a fresh process that does nothing
else: ``python -m dempar.bench memory --state S.pkl --method M --threads T``.
On Linux the worker reads the same high-water mark as ``VmHWM`` (see
:func:`_peak_bytes` for why not ``ru_maxrss`` itself).
After its imports (the interpreter, numpy, dempar) the worker resets the
kernel's high-water mark to the current RSS (Linux: ``5`` into
``/proc/self/clear_refs``), so the temporary memory of the imports does not hide
the run's; that RSS is the baseline.  It then loads the state, builds the
system, runs the steps, and prints one JSON line with the baseline, the peak
and their difference per particle.  Where the reset is not allowed the baseline
is the peak after the imports, and the difference a lower bound (``exact`` false).
"""

from __future__ import annotations

import argparse
import json
import pickle
import resource
import sys

import numpy as np  # noqa: F401  (part of the baseline)

import dempar
from dempar.bench import args as argtypes


def _peak_bytes() -> tuple[int, str]:
    """This process's peak resident set size in bytes, and where it was read.

    Linux: ``VmHWM`` of /proc/self/status, the address space's high-water mark
    (what ``ru_maxrss`` reports, minus one trap: across fork + exec the kernel
    keeps the *parent's* peak as a floor of ``ru_maxrss``, so a worker started by
    a large process would report the parent's size).  Elsewhere ``ru_maxrss``.
    """
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024, "VmHWM"
    except (OSError, ValueError, IndexError):
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    # Linux reports KiB, macOS bytes
    return (int(peak) if sys.platform == "darwin" else int(peak) * 1024), "ru_maxrss"


def _reset_peak() -> bool:
    """Set the high-water mark to the current RSS; False where the kernel refuses."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m dempar.bench memory",
        description="Peak RSS of one run, minus this process's peak after its imports "
                    "(a worker the scaling benchmark starts once per method; usable alone).")
    p.add_argument("--state", help="pickled system state written by the scaling benchmark "
                   "(default: a fresh settle bed of --size)")
    p.add_argument("--size", default="small", choices=sorted(dempar.SIZES),
                   help="settle size when no --state is given (default: small)")
    p.add_argument("--method", type=_method, default="multicolour",
                   help="force method (default: multicolour)")
    p.add_argument("--threads", type=argtypes.threads, default=1, help="thread count (default: 1)")
    p.add_argument("--steps", type=argtypes.nonneg_int, default=20,
                   help="steps to run (default: 20)")
    return p


def _method(text: str) -> str:
    try:
        return dempar.methods.step_method(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


_KEYS = ("positions", "radii", "masses", "velocities", "angular_velocities")


def main(argv=None) -> int:
    p = parser()
    args = p.parse_args(argv)
    exact = _reset_peak()
    baseline, source = _peak_bytes()
    if args.state:
        try:
            with open(args.state, "rb") as fh:
                state = pickle.load(fh)
            if not isinstance(state, dict) or not set(_KEYS) <= set(state):
                raise ValueError(f"it lacks {', '.join(_KEYS)}")
        except (OSError, pickle.UnpicklingError, EOFError, ValueError, AttributeError) as exc:
            p.error(f"--state {args.state}: not a state the scaling benchmark writes ({exc})")
        input_bytes = sum(v.nbytes for v in state.values() if isinstance(v, np.ndarray))
        system = dempar.ParticleSystem(
            state.pop("positions"), state.pop("radii"), state.pop("masses"),
            state.pop("velocities"), state.pop("angular_velocities"), **state)
        del state
    else:
        system = dempar.settle(size=args.size)
        input_bytes = 0
    method = args.method
    system.step(args.steps, method=method, threads=args.threads)
    peak, _ = _peak_bytes()
    out = {"method": method, "threads": args.threads, "steps": args.steps, "n": system.n,
           "baseline_rss_bytes": baseline, "peak_rss_bytes": peak,
           "bytes": peak - baseline, "bytes_per_particle": (peak - baseline) / system.n,
           "input_bytes": input_bytes, "exact": exact, "counter": source,
           "rotation_state_bytes": system.rotation_state_bytes}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
