"""What each optimisation bought: build several commits side by side and time them in one run.

    python tools/history.py --out /tmp/history [--size small] [--friction]
                            [--rebuild | --phase neighbour] [--commits A B ...]
                            [--dense --size N]

Each commit is checked out into a temporary git worktree, built by pip (in its own
isolated build environment) into a folder of that worktree with the same compiler
flags, and timed on the same warmed ``settle`` state in the same invocation,
repeats interleaved across commits (A B C A B C ...) so that machine noise hits
all of them alike.  Medians and min-max are reported in ns per particle-step
(``--dense``: a fully periodic ``random_dense`` bed of N spheres instead of
``settle``; with ``--rebuild``: ns per particle of one neighbour-list rebuild, sort and list
build, of the warmed bed; with ``--phase P``: only the kernels' own clock of phase
P of the steps, ``neighbour``, ``force`` or ``integrate``, per particle-step).  The default commits are the optimisation steps of the
kernels (see CHANGELOG.md for what each one changed).  The builds fetch
their build requirements (setuptools, Cython, numpy) from the package index or
pip's cache.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

from dempar.bench import args as argtypes

ROOT = Path(__file__).resolve().parents[1]

#: (commit, what it changed), oldest first
DEFAULT_COMMITS = [
    ("84a0f6b", "first correct version: two-pass list build over 27 cells, multicolour by blocks, prange loops"),
    ("1b7cc0e", "single-pass list build over the 14 higher cells, flat multicolour rows, fused walls+gravity+kick, per-thread workers"),
    ("e71594b", "parallel wrap/binning/reorder at rebuilds, overlap check in the pair law, one contact law for pairs and walls"),
    ("3173f5f", "chunks as flat entry ranges in slabs: touching entries kept without a branch, then the contact law; 64-bit index pointers; displacement check fused into the drift"),
    ("a09ede6", "uniform masses: one precomputed m_eff, no division per contact"),
    ("41cabe5", "uniform systems: one dt/2m and rotational kick factor; sticking frictional contacts without square root and division"),
    ("474e1b9", "private writes its own rows directly, buffers only the partners beyond them"),
    ("7b83d9f", "component sweeps for kick and drift; one sweep per wall, then gravity and kick"),
    ("63230d4", "one thread team per run() call, phases separated by barriers (was three parallel regions per step)"),
    ("63544ef", "frictional law over slab columns: gather, vectorised branch-free law, scatter"),
    ("a43d8fa", "per-particle phases in blocks of 256; forces zeroed in the drift sweep (no memset pass, one barrier less)"),
    ("318adad", "row chunks weigh touching entries twice; the per-particle split follows measured thread time"),
    ("604b151", "uniform radii: one contact distance, no radius loads in the entry loop"),
    ("bfb4af4", "uniform systems: their own copy of the slab loop, no radius, mass or m_eff per pair"),
    ("88fb813", "list build: a cell's candidates gathered into columns, one branch-free selection loop per row"),
    ("e8026f9", "multicolour: threads take pieces of each colour from shared counters, chunks weighted by touching entries; "
                "steps without a rebuild or new plan skip two barriers"),
    ("ce3367f", "final kick as component sweeps, vectorised for uniform masses"),
    ("e9a2277", "kernels built twice from one source, portable and -mavx2 -mno-fma, the AVX2 build picked at import where the CPU has it"),
    ("767b6d0", "multicolour's plan at rebuilds: the colour sweep counted and filled by the whole team (was serial)"),
    ("cb3fbc7", "the colour sweep filled without a counting pass by one thread; a block's cells with one division per axis"),
    ("cda65f7", "the list build's per-thread entry buffers padded to 128 bytes (no cache line shared by two threads)"),
    ("98de0a7", "rebuilds by the team: the counting sort, the list's offsets and zeroing, private's bands"),
    ("f7d21f9", "private: a second buffer band for the z wrap (periodic z; no change on settle)"),
    ("7087c8d", "cell index with the axis of most cells outermost: row chunks are slabs across a shallow bed's width"),
]

TIMER = textwrap.dedent('''
    import json, sys, time, dempar
    size, steps, warmup, methods, threads, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4].split(","), [int(t) for t in sys.argv[5].split(",")], int(sys.argv[6])
    phase = sys.argv[9]
    if sys.argv[10]:
        # a bed made once by the running checkout (random_dense), rebuilt from its arrays
        import numpy as np
        z = np.load(sys.argv[10])
        L = float(z["L"])
        box = dempar.Box(*[dempar.Periodic(0.0, L)] * 3)
        bed = dempar.ParticleSystem(z["x"], z["r"], z["m"], z["v"], box=box,
                                    contact=dempar.ContactModel(float(z["kn"]), float(z["gn"])),
                                    dt=float(z["dt"]), skin=float(z["skin"]))
    else:
        bed = dempar.settle(size=size, friction=sys.argv[7] == "1")
    bed.step(warmup, "multicolour", 1)
    out = {}
    for m in (methods if sys.argv[8] == "0" else ["rebuild"]):
        for t in threads:
            c = bed.copy(); c.step(1, "multicolour" if m == "rebuild" else m, t)
            c.reset_timings()
            t0 = time.perf_counter()
            if m == "rebuild":
                for k in range(steps):
                    c._engine.rebuild(t)
            else:
                c.step(steps, m, t)
            dt = time.perf_counter() - t0 if not phase else c.timings[phase]
            out[f"{m}@{t}"] = 1e9 * dt / (steps * bed.n)
    print(json.dumps(out))
''')


def checkout(commit: str, workdir: Path) -> Path:
    """Check ``commit`` out as a git worktree under ``workdir``; return its folder."""
    sha = subprocess.check_output(["git", "-C", str(ROOT), "rev-parse", "--short", commit], text=True).strip()
    tree = workdir / sha
    if not tree.exists():
        subprocess.check_call(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), sha],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return tree


def install(tree: Path) -> Path:
    """Build the package of worktree ``tree`` and install it into a folder there; return that folder."""
    # pip builds in an isolated environment with the build requirements each commit's
    # pyproject.toml names, so the setuptools of the Python running this script does not matter
    site = tree / "_site"
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target",
                           str(site), str(tree)], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"building {tree.name} failed:\n{done.stderr[-4000:]}")
    return site


def save_dense_bed(n: int, path: str) -> None:
    """random_dense(n) by this checkout's dempar, saved as arrays any commit can load."""
    import numpy as np

    import dempar

    s = dempar.random_dense(n)
    np.savez(path, x=s.positions, v=s.velocities, r=s.radii, m=s.masses, L=s.box.x.hi,
             kn=s.contact.kn, gn=s.contact.gamma_n, dt=s.dt, skin=s.skin)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="output prefix (writes .json and .md)")
    p.add_argument("--size", default="small", help="settle size (default small); with --dense, N")
    p.add_argument("--dense", action="store_true",
                   help="a fully periodic random_dense bed of --size spheres instead of settle "
                        "(made once by this checkout, the same arrays for every commit)")
    p.add_argument("--steps", type=argtypes.positive_int, default=1000,
                   help="timed steps per sample (default 1000)")
    p.add_argument("--warmup", type=argtypes.nonneg_int, default=3000,
                   help="warm-up steps (default 3000)")
    p.add_argument("--methods", type=argtypes.methods, default="multicolour,private",
                   help="comma-separated methods")
    p.add_argument("--threads", type=argtypes.thread_list, default="1,2",
                   help="comma-separated thread counts")
    p.add_argument("--repeats", type=argtypes.positive_int, default=5,
                   help="interleaved repeats (default 5)")
    p.add_argument("--commits", nargs="*", help="commits to compare (default: the optimisation steps)")
    p.add_argument("--friction", action="store_true", help="the friction variant of settle")
    p.add_argument("--rebuild", action="store_true",
                   help="time --steps neighbour-list rebuilds instead of steps (ns per particle per rebuild)")
    p.add_argument("--phase", choices=["neighbour", "force", "integrate"], default="",
                   help="time only this phase of the steps, by the kernels' own clock")
    p.add_argument("--render", action="store_true",
                   help="only rewrite <out>.md from <out>.json, with today's descriptions of the commits")
    args = p.parse_args(argv)
    if args.phase and args.rebuild:
        p.error("--phase times phases of steps; --rebuild times rebuilds alone: give one of them")
    known = dict(DEFAULT_COMMITS)
    if args.render:
        src = args.out.with_suffix(".json")
        try:
            result = json.loads(src.read_text())
            if not isinstance(result, dict) or not result.get("commits"):
                raise ValueError("no commits in it")
        except (OSError, ValueError) as exc:
            p.error(f"--render: {src} is not a history result ({exc})")
        for row in result["commits"]:
            row["change"] = known.get(row["commit"], row["change"])
        args.out.with_suffix(".json").write_text(json.dumps(result, indent=2))
        write_table(result, args.out)
        return 0
    commits = [(c, known.get(c, "")) for c in args.commits] if args.commits else DEFAULT_COMMITS
    if args.dense and args.friction:
        p.error("--dense beds are frictionless")
    # everything the children would trip on, checked before any commit is built
    if args.dense and not (args.size.isdigit() and int(args.size) >= 1):
        p.error(f"--size: with --dense, a particle count >= 1, got {args.size!r}")
    if not args.dense and args.size not in ("small", "large", "huge"):
        p.error(f"--size: small, large or huge, got {args.size!r}")
    for c, _ in commits:
        if subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", "--quiet",
                           f"{c}^{{commit}}"], capture_output=True).returncode != 0:
            p.error(f"--commits: {c!r} is not a commit of this repository")
    args.methods, args.threads = ",".join(args.methods), ",".join(map(str, args.threads))
    samples: dict[str, dict[str, list[float]]] = {}
    with tempfile.TemporaryDirectory(prefix="dempar-history-") as tmp:
        bed_file = ""
        if args.dense:
            bed_file = str(Path(tmp) / "bed.npz")
            save_dense_bed(int(args.size), bed_file)
        trees, sites = [], []
        try:
            for c, _ in commits:
                print(f"building {c} ...", file=sys.stderr)
                trees.append(checkout(c, Path(tmp)))
                sites.append(install(trees[-1]))
            for r in range(args.repeats):
                for (c, _), site in zip(commits, sites):
                    env = dict(os.environ, PYTHONPATH=str(site))
                    res = subprocess.run([sys.executable, "-c", TIMER, args.size, str(args.steps),
                                          str(args.warmup), args.methods, args.threads, "1",
                                          "1" if args.friction else "0", "1" if args.rebuild else "0",
                                          args.phase, bed_file],
                                         env=env, capture_output=True, text=True, cwd=tmp)
                    if res.returncode != 0:
                        sys.exit(f"history.py: timing {c} failed (rc {res.returncode}):\n"
                                 + "\n".join(res.stderr.splitlines()[-15:]))
                    for k, v in json.loads(res.stdout).items():
                        samples.setdefault(c, {}).setdefault(k, []).append(v)
                print(f"repeat {r + 1}/{args.repeats} done", file=sys.stderr)
        finally:
            for tree in trees:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    keys = list(next(iter(samples.values())))
    result = {"size": args.size, "dense": args.dense, "friction": args.friction, "rebuild": args.rebuild, "phase": args.phase, "steps": args.steps, "warmup": args.warmup, "repeats": args.repeats,
              "commits": [{"commit": c, "change": d,
                           "ns_per_particle_step": {k: {"median": statistics.median(samples[c][k]),
                                                        "min": min(samples[c][k]), "max": max(samples[c][k])}
                                                    for k in keys}} for c, d in commits]}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=2))
    write_table(result, args.out)
    return 0


def write_table(result: dict, out: Path) -> None:
    """<out>.md: one row per commit, median (min-max) per method and thread count; also printed."""
    keys = list(result["commits"][0]["ns_per_particle_step"])
    # results written before a key existed (rebuild, phase, dense) had its default
    what = f"ns per particle of one rebuild ({result['steps']} rebuilds)" if result.get("rebuild") else \
        f"ns per particle-step ({result['steps']} steps)"
    if result.get("phase"):
        what = f"{result['phase']} phase (kernels' clock), {what}"
    scene = f"periodic random_dense N = {result['size']}" if result.get("dense") else f"settle {result['size']}"
    lines = [f"{what}, {scene}{' (friction)' if result.get('friction') else ''}, "
             f"median of {result['repeats']} interleaved repeats "
             f"(min-max), after {result['warmup']} warm-up steps", "",
             "| commit | change | " + " | ".join(keys) + " |", "|---|---|" + "---|" * len(keys)]
    for row in result["commits"]:
        cells = [f"{v['median']:.1f} ({v['min']:.1f}-{v['max']:.1f})" for v in row["ns_per_particle_step"].values()]
        lines.append(f"| {row['commit']} | {row['change']} | " + " | ".join(cells) + " |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
