"""Figures from a scaling results JSON, and nothing else: ``plots(json_path, outdir)``.

* ``fig7_time``: the study's Fig 7: time per method, grouped by method, one bar per
  thread count (min-max whiskers; oversubscribed bars hatched), LAMMPS beside it
  when it was run.
* ``fig8_speedup``: the study's Fig 8/9: measured speed-up against each method's own
  1-thread time, with the ideal line; the oversubscribed range is shaded and its
  points hollow, labelled as not scaling.
* ``fig9_model``: the schedule model's speed-up bound for T = 1..64, labelled as a
  model, with the measured points on top.

Each is written as PNG and SVG with matplotlib's Agg backend.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from . import report  # noqa: E402

FIGURES = report.FIGURES
FORMATS = ("png", "svg")


def _title(result, what: str) -> str:
    m = result["machine"]
    return (f"{what}\nsettle N = {result['n']:,}, {result['run']['steps']} steps — "
            f"{m['cpu_model']}, {m['physical_cores']} physical cores")


def _colours(methods):
    cmap = plt.get_cmap("tab10")
    return {m: cmap(i % 10) for i, m in enumerate(methods)}


def _save(fig, outdir: Path, name: str) -> list[Path]:
    paths = []
    for ext in FORMATS:
        p = outdir / f"{name}.{ext}"
        fig.savefig(p, dpi=150, bbox_inches="tight")
        paths.append(p)
    plt.close(fig)
    return paths


def fig_time(result) -> plt.Figure:
    methods = result["run"]["methods"]
    threads = result["run"]["threads"]
    phys = report.physical_cores(result)
    rows = report._rows(result)
    groups = list(methods)
    peer = result.get("peer") or {}
    peer_runs = {r["threads"]: r for r in peer.get("runs", [])} if peer.get("available") else {}
    if peer_runs:
        groups.append("LAMMPS")
    nb = len(threads)
    width = 0.8 / nb
    cmap = plt.get_cmap("viridis")
    tcol = {t: cmap(0.1 + 0.8 * i / max(1, nb - 1)) for i, t in enumerate(threads)}
    fig, ax = plt.subplots(figsize=(max(8, 1.4 * len(groups) + 2), 4.8))
    for i, t in enumerate(threads):
        xs, ys, lo, hi = [], [], [], []
        for g, name in enumerate(groups):
            if name == "LAMMPS":
                r = peer_runs.get(t)
                s = r["loop_seconds"] if r else None
            else:
                r = rows.get((name, t))
                s = r["seconds"] if r else None
            if s is None:
                continue
            xs.append(g - 0.4 + width * (i + 0.5))
            ys.append(s["median"])
            lo.append(s["median"] - s["min"])
            hi.append(s["max"] - s["median"])
        over = t > phys
        ax.bar(xs, ys, width * 0.95, color=tcol[t], alpha=0.45 if over else 1.0,
               hatch="//" if over else None, edgecolor="black" if over else tcol[t],
               linewidth=0.5, yerr=[lo, hi], capsize=2, error_kw={"linewidth": 0.8})
    ax.set_xticks(range(len(groups)))
    ax.set_xticklabels(groups, rotation=20, ha="right")
    ax.set_ylabel(f"time for {result['run']['steps']} steps, s\n"
                  f"(median of {result['run']['repeats']}; whiskers min–max)")
    ax.set_xlabel("force-accumulation method")
    handles = [Patch(facecolor=tcol[t], alpha=0.45 if t > phys else 1.0,
                     hatch="//" if t > phys else None, edgecolor="black" if t > phys else tcol[t],
                     label=f"{t} thread{'s' if t > 1 else ''}"
                           + (" (oversubscribed)" if t > phys else ""))
               for t in threads]
    ax.legend(handles=handles, title="threads", fontsize=8, ncol=2 if nb > 4 else 1)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(_title(result, "Execution time per method and thread count (Fig 7 style)"),
                 fontsize=10)
    return fig


def _shade_oversubscribed(ax, phys: int, threads) -> None:
    above = [t for t in threads if t > phys]
    if above:
        start = (phys * min(above)) ** 0.5   # half-way on the log axis
        ax.axvspan(start, max(threads) * 1.3, color="0.88", zorder=0,
                   label=f"oversubscribed: T > {phys} physical cores (not scaling)")


def fig_speedup(result) -> plt.Figure:
    methods = result["run"]["methods"]
    threads = result["run"]["threads"]
    phys = report.physical_cores(result)
    sp = report.speedups(result)
    col = _colours(methods)
    fig, ax = plt.subplots(figsize=(9.5, 5))
    tmax = max(threads)
    _shade_oversubscribed(ax, phys, threads)
    real = [t for t in threads if t <= phys]
    base = result["run"]["baseline_threads"]
    ideal_t = sorted(set(real) | {base, max(real) if real else base})
    ax.plot(ideal_t, [t / base for t in ideal_t], "k--", lw=1,
            label="ideal (speed-up = threads)" if base == 1 else f"ideal (threads / {base})")
    for m in methods:
        pts = [(t, sp[m].get(t)) for t in threads if sp[m].get(t) is not None]
        rt = [(t, s) for t, s in pts if t <= phys]
        ot = [(t, s) for t, s in pts if t >= max(real or [1])]
        if rt:
            ax.plot(*zip(*rt), "-o", color=col[m], label=m)
        if len(ot) > 1:
            ax.plot(*zip(*ot), ":", color=col[m], lw=1)
            over = [(t, s) for t, s in ot if t > phys]
            ax.plot(*zip(*over), "o", mfc="none", color=col[m])
    ax.set_xscale("log", base=2)
    ax.set_xticks(threads)
    ax.set_xticklabels([str(t) for t in threads])
    ax.set_xlim(min(threads) / 1.3, tmax * 1.3)
    ax.set_xlabel("OpenMP threads")
    ax.set_ylabel(f"speed-up against the method's own {result['run']['baseline_threads']}-thread "
                  "time (×)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax.set_title(_title(result, "Measured speed-up (Fig 8/9 style); hollow points: oversubscribed"),
                 fontsize=10)
    return fig


def fig_model(result) -> plt.Figure:
    model = result["model"]
    methods = result["run"]["methods"]
    phys = report.physical_cores(result)
    sp = report.speedups(result)
    bounds = report.model_bounds(result)
    col = _colours(methods)
    ts = model["threads"]
    fig, ax = plt.subplots(figsize=(10, 5.5))
    base = result["run"]["baseline_threads"]
    ax.plot(ts, [t / base for t in ts], "k--", lw=1,
            label="ideal (speed-up = threads)" if base == 1 else f"ideal (threads / {base})")
    for m in methods:
        ax.plot(ts, bounds[m], "-", color=col[m], lw=1.5, label=f"{m}: model bound")
        meas = [(t, s) for t, s in sp[m].items() if s is not None]
        if meas:
            real = [(t, s) for t, s in meas if t <= phys]
            over = [(t, s) for t, s in meas if t > phys]
            if real:
                ax.plot(*zip(*real), "o", color=col[m])
            if over:
                ax.plot(*zip(*over), "o", mfc="none", color=col[m])
    ax.axvline(phys, color="0.5", lw=1, ls=":", label=f"{phys} physical cores")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log", base=2)
    ticks = [2**k for k in range(0, 11) if 2**k <= max(ts)]
    ax.set_xticks(ticks)
    ax.set_xticklabels([str(t) for t in ticks])
    lo, hi = ax.get_ylim()
    yt = [2.0**k for k in range(math.floor(math.log2(lo)), math.ceil(math.log2(hi)) + 1)]
    ax.set_yticks(yt)
    ax.set_yticklabels([f"{v:g}" for v in yt])
    ax.set_ylim(lo, hi)
    ax.set_xlabel("threads (chunks in the schedule)")
    ax.set_ylabel("speed-up (×)" if base == 1 else f"speed-up against {base} threads (×)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax.set_title(_title(result, "Schedule MODEL (load balance + serialised locks): an upper bound, "
                                "not a measurement;\ndots: measured (hollow: oversubscribed)"),
                 fontsize=9)
    return fig


def plots(json_path, outdir) -> list[Path]:
    """Write every figure for the results JSON into ``outdir``; returns the files."""
    result = report.load(json_path)
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    # every figure drawn before any is saved: results that do not fit together leave
    # the folder's figures as they were
    figs = [(fig_time(result), "fig7_time"), (fig_speedup(result), "fig8_speedup")]
    if result.get("model"):
        figs.append((fig_model(result), "fig9_model"))
    paths = []
    for fig, name in figs:
        paths += _save(fig, outdir, name)
    return paths
