"""``python -m dempar``: a small default simulation that shows the package works.

With a command first (``run``, ``plot``, ``export-lammps``) it hands the command
line to :mod:`dempar.cli`; a word that is no command is refused with the nearest.
"""

from __future__ import annotations

import argparse
import difflib
import sys
import time

import dempar
from dempar import cli

#: the commands of :func:`dempar.cli.main`
_COMMANDS = ("run", "plot", "export-lammps")


def demo(argv: list[str] | None = None) -> int:
    """``python -m dempar``: settle a small bed and report what happened; returns the exit status."""
    p = argparse.ArgumentParser(
        prog="python -m dempar",
        description="Settle a small bed of spheres onto a floor and report what happened.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="commands (each has its own --help):\n"
               "  run SCENE.toml | --restart CHECKPOINT   run a scene file, or continue a run\n"
               "  plot SOURCE                             picture of a run, checkpoint or scene\n"
               "  export-lammps SCENE.toml OUT            the same scene as a LAMMPS input deck\n"
               "benchmarks: python -m dempar.bench --help")
    p.add_argument("--nx", type=int, default=10, help="particles per side of the bed (default 10)")
    p.add_argument("--nz", type=int, default=10, help="layers (default 10)")
    p.add_argument("--steps", type=int, default=5000, help="time steps of 0.001 (default 5000)")
    p.add_argument("--method", default="multicolour",
                   help=f"force method: {', '.join(dempar.METHODS)} (default multicolour)")
    p.add_argument("--threads", type=int, default=None,
                   help="OpenMP threads (default OMP_NUM_THREADS or all usable cores)")
    args = p.parse_args(argv)
    if args.steps < 0:
        p.error(f"--steps: expected an integer >= 0, got {args.steps}")
    try:
        threads = dempar.resolve_threads(args.threads)
        method = dempar.methods.step_method(args.method)
        bed = dempar.settle(args.nx, args.nz)
    except ValueError as e:
        p.error(str(e))
    print(f"dempar {dempar.__version__}: settle bed of {bed.n} spheres, dt={bed.dt}, "
          f"method={method}, threads={threads} (OpenMP {'on' if dempar.openmp_enabled() else 'OFF'})")
    print(f"{'step':>7} {'time':>7} {'kinetic energy':>15} {'contacts':>9} {'wall':>6} {'mean z':>8}")
    chunk = max(1, args.steps // 5)
    done = 0
    t0 = time.perf_counter()
    while done < args.steps:
        k = min(chunk, args.steps - done)
        bed.step(k, method, threads)
        done += k
        print(f"{bed.steps_done:>7} {bed.time:>7.3f} {bed.kinetic_energy():>15.6g} "
              f"{bed.contacts():>9} {bed.wall_contacts():>6} {bed.positions[:, 2].mean():>8.4f}")
    wall = time.perf_counter() - t0
    if not args.steps or not bed.n:
        # no step ran (or nothing to step): no rate and no thread team to speak of
        print(f"{args.steps} steps of {bed.n} spheres: nothing timed")
        return 0
    print(f"{args.steps} steps in {wall:.3f} s: {1e6 * wall / args.steps:.1f} us per step, "
          f"{1e9 * wall / (args.steps * bed.n):.1f} ns per particle-step, "
          f"{bed.threads_used} thread{'s' * (bed.threads_used != 1)} used, {bed.neighbour_builds} neighbour-list builds")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m dempar [COMMAND]``: a sub-command, or with none (only options) the demo."""
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    if argv and not argv[0].startswith("-") and argv[0] not in _COMMANDS:
        # the demo takes no positional arguments: a word first is a mistyped command
        near = difflib.get_close_matches(argv[0], list(_COMMANDS), n=1)
        print(f"python -m dempar: unknown command {argv[0]!r}"
              + (f" (did you mean {near[0]!r}?)" if near else "")
              + f"; commands: {', '.join(_COMMANDS)}, or none for the demo (see --help)",
              file=sys.stderr)
        return 2
    if argv and argv[0] in _COMMANDS:
        return cli.main(argv)
    return demo(argv)


if __name__ == "__main__":
    sys.exit(main())
