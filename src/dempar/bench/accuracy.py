"""``python -m dempar.bench accuracy``: error against cost, determinism, LAMMPS cross-check.

Three parts, each optional (see ``--help``):

sweep
    Every knob of dempar that could trade accuracy for speed, on the collision
    tests and on a ``settle`` bed: the time step (as a fraction of the contact
    time t_c), the neighbour skin, and the force method.  Error: restitution and
    contact-time error of damped head-on collisions (pair, sphere on a wall, each
    over ``--phases`` impact phases), kinetic-energy drift of an undamped
    collision, and the deviation of a settle bed from a fine-dt reference at a
    fixed simulated time.  Cost: wall seconds per simulated time unit and
    nanoseconds per particle-step.  Pareto fronts per scenario.
determinism (``--determinism``)
    Per method of ``dempar.METHODS``: whether runs are bitwise identical run to
    run and across thread counts, and the largest difference otherwise.
lammps (``--lammps``, default ``auto``: when LAMMPS is installed)
    The same small scenes in LAMMPS (gran/hooke, fix wall/gran, fix nve/sphere)
    and dempar, trajectories compared frame by frame.

Outputs in ``--out``: ``accuracy.json`` (everything; the figure reads only it),
``accuracy.md`` (tables), ``accuracy_sweep.csv``, ``determinism.csv``,
``lammps.csv``, ``accuracy_pareto.png`` and ``.svg``.  ``--plot JSON`` redraws
the figure from a results JSON alone.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import io
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import dempar
from dempar import Box, ContactModel, ParticleSystem, Periodic, Walls
from dempar.scenes import SETTLE_CONTACT
from dempar.bench import args as argtypes
from dempar.bench import report
from dempar.bench.timing import ns_per_particle_step, step_seconds

SCHEMA = "dempar-bench-accuracy/1"

DEFAULT_DT_FRACS = (10, 15, 20, 30, 50, 75, 100, 150, 200)
DEFAULT_SKINS = (0.05, 0.1, 0.2, 0.3, 0.5, 0.8)     # in particle diameters
DEFAULT_DET_THREADS = (1, 2, 3, 4, 8)

#: error targets for the dt rules (relative, or diameters for settle)
TARGETS = (0.1, 0.03, 0.01, 0.001)

#: scenario -> (label, primary error key, its description)
SCENARIOS = {
    "pair-damped": ("two spheres, damped", "e_err_worst",
                    "restitution error, worst impact phase"),
    "wall-damped": ("sphere on a wall, damped", "e_err_worst",
                    "restitution error, worst impact phase"),
    "pair-elastic": ("two spheres, undamped", "ke_err_worst",
                     "kinetic energy after / before - 1, worst impact phase"),
    "settle": ("settle bed", "rms_dev",
               "RMS position deviation from the fine-dt reference (diameters)"),
}


# ----------------------------------------------------------------------------- helpers

def _jsonable(obj):
    """numpy scalars/arrays to Python; non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def pareto(costs, errors, rtol=1e-9) -> list[bool]:
    """True for rows no other row beats in both cost and error.

    Errors within ``rtol`` of each other count as equal (rows that differ by
    round-off only, like the skin and method rows): of those the cheapest wins.
    """
    c = np.asarray(costs, dtype=float)
    e = np.asarray(errors, dtype=float)
    out = []
    for i in range(len(c)):
        no_worse = (c <= c[i]) & (e <= e[i] * (1 + rtol))
        better = (c < c[i]) | (e < e[i] * (1 - rtol))
        out.append(bool(not np.any(no_worse & better)))
    return out


def _time_once(system, steps, method, threads):
    """Wall seconds of ``steps`` steps from a copy of ``system``, its forces evaluated
    untimed (a copy of a stepped system carries them; step(0) computes missing ones)."""
    c = system.copy()
    c.step(0, method, threads)
    return step_seconds(c, steps, method, threads)


def time_rows(rows, repeats, log=lambda msg: None) -> None:
    """Time every row ``repeats`` times, repeats as the outer loop.

    Each row carries ``_timer = (system, steps, method, threads)``.  Interleaving
    spreads slow drifts of a shared machine over all rows instead of one.  Fills
    wall_s (fastest), wall_s_median, sec_per_time and ns_per_particle_step.
    """
    times = [[] for _ in rows]
    for rep in range(repeats):
        for k, r in enumerate(rows):
            times[k].append(_time_once(*r["_timer"]))
        log(f"  timing round {rep + 1}/{repeats} done")
    for r, ts in zip(rows, times):
        system, steps, _, _ = r.pop("_timer")
        wall = min(ts)
        r.update(wall_s=wall, wall_s_median=statistics.median(ts), wall_s_all=ts,
                 sec_per_time=wall / (steps * system.dt),
                 ns_per_particle_step=ns_per_particle_step(wall, steps, max(system.n, 1)))


# ----------------------------------------------------------------------------- collisions

def collision(kind, contact, dt, phase, speed=1.0):
    """A fresh head-on collision: (system, gap(s), normal velocity(s), spring energy(s)).

    kind "pair": two unit spheres (radius 0.5) closing along x at relative ``speed``;
    kind "wall": one unit sphere falling onto a floor at z = 0, no gravity.  The
    first touch falls ``phase`` of the way through the third step.
    """
    gap0 = speed * dt * (2 + phase)
    if kind == "pair":
        s = ParticleSystem([[0.0, 0.0, 0.0], [1.0 + gap0, 0.0, 0.0]], [0.5, 0.5], [1.0, 1.0],
                           [[0.5 * speed, 0, 0], [-0.5 * speed, 0, 0]], contact=contact, dt=dt)

        def gap(s):
            x = s.positions
            return x[1, 0] - x[0, 0] - 1.0

        def un(s):
            v = s.velocities
            return v[1, 0] - v[0, 0]
    elif kind == "wall":
        s = ParticleSystem([[0.0, 0.0, 0.5 + gap0]], [0.5], [1.0], [[0.0, 0.0, -speed]],
                           box=Box(z=Walls(lo=0.0)), contact=contact, dt=dt)

        def gap(s):
            return s.positions[0, 2] - 0.5

        def un(s):
            return s.velocities[0, 2]
    else:
        raise ValueError(f"collision kind must be 'pair' or 'wall', got {kind!r}")

    def pot(s):
        d = max(0.0, -gap(s))
        return 0.5 * contact.kn * d * d

    return s, gap, un, pot


def measure_collision(system, gap, un, pot, max_steps=1_000_000):
    """Step one at a time through the contact; duration, restitution, energy errors, steps."""
    dt = system.dt
    e0, u0 = system.kinetic_energy(), un(system)
    g_prev, k, inside, worst = gap(system), 0, False, 0.0
    t_in = t_out = None
    while k < max_steps:
        system.step(1, "full-list", 1)
        k += 1
        g = gap(system)
        worst = max(worst, abs((system.kinetic_energy() + pot(system)) / e0 - 1.0))
        if not inside and g < 0:
            t_in, inside = (k - 1 + g_prev / (g_prev - g)) * dt, True
        elif inside and g >= 0:
            t_out = (k - 1 + g_prev / (g_prev - g)) * dt
            break
        g_prev = g
    if t_out is None:
        raise RuntimeError("the collision did not end")
    system.step(1, "full-list", 1)
    k += 1
    return dict(duration=t_out - t_in, restitution=-un(system) / u0,
                energy_during=worst, ke_after=system.kinetic_energy() / e0 - 1.0, steps=k)


def collision_row(kind, contact, frac, phases, threads):
    """One dt of a collision scenario: errors over impact phases and the cost."""
    meff = 0.5 if kind == "pair" else 1.0
    t_c = contact.contact_time(meff)
    e_exact = contact.restitution(meff) if contact.gamma_n > 0 else 1.0
    dt = t_c / frac
    rows = [measure_collision(*collision(kind, contact, dt, (k + 0.5) / phases))
            for k in range(phases)]
    e = np.array([r["restitution"] for r in rows]) / e_exact - 1.0
    d = np.array([r["duration"] for r in rows]) / t_c - 1.0
    ke = np.array([r["ke_after"] for r in rows])
    during = np.array([r["energy_during"] for r in rows])
    steps = max(r["steps"] for r in rows)
    s, *_ = collision(kind, contact, dt, 0.5)
    return dict(
        knob="dt", dt=dt, dt_frac=frac, skin=s.skin, method="full-list", threads=threads,
        t_c=t_c, e_exact=e_exact,
        e_err_mean=float(e.mean()), e_err_absmean=float(np.abs(e).mean()),
        e_err_worst=float(np.abs(e).max()),
        tc_err_mean=float(d.mean()), tc_err_worst=float(np.abs(d).max()),
        ke_err_mean=float(ke.mean()), ke_err_worst=float(np.abs(ke).max()),
        energy_during_worst=float(during.max()),
        steps=steps, n=s.n, _timer=(s, steps, "full-list", threads),
    )


# ----------------------------------------------------------------------------- settle

def settle_row(nx, nz, t_end, dt_target, skin, method, threads, reference=None,
               baseline=None, knob="dt", dt_frac=None):
    """A settle bed advanced to ``t_end`` (dt = t_end / n just below ``dt_target``)."""
    steps = int(math.ceil(t_end / dt_target - 1e-9))
    dt = t_end / steps
    bed = dempar.settle(nx, nz, dt=dt, skin=skin)
    run = bed.copy()
    run.step(steps, method, threads)
    row = dict(knob=knob, dt=dt, dt_frac=dt_frac, skin=bed.skin,
               skin_d=bed.skin / 1.0, method=method, threads=threads, steps=steps, n=bed.n,
               t_end=t_end, _timer=(bed, steps, method, threads),
               ke=run.kinetic_energy(), mean_z=float(run.positions[:, 2].mean()),
               contacts=run.contacts(), builds=run.neighbour_builds)
    row["_state"] = (run.positions, run.velocities)
    L = 1.1 * nx
    for name, ref in (("", reference), ("_same_dt", baseline)):
        if ref is None:
            continue
        xr, vr = ref["_state"]
        d = run.positions - xr
        d[:, :2] -= L * np.round(d[:, :2] / L)
        dist = np.sqrt((d * d).sum(axis=1))
        row["rms_dev" + name] = float(np.sqrt((dist**2).mean()))
        row["max_dev" + name] = float(dist.max())
        row["ke_rel_dev" + name] = abs(row["ke"] / ref["ke"] - 1.0)
        row["mean_z_dev" + name] = abs(row["mean_z"] - ref["mean_z"])
    return row


def run_sweep(cfg, log) -> dict:
    """The sweep: rows of error and cost per dt, skin and method,
    ``{"collisions": {scenario: rows}, "settle": {...}}``."""
    out = {"collisions": {}, "settle": {}}
    t_c_pair = SETTLE_CONTACT.contact_time(0.5)
    for scen, kind, contact in (("pair-damped", "pair", SETTLE_CONTACT),
                                ("wall-damped", "wall", SETTLE_CONTACT),
                                ("pair-elastic", "pair", ContactModel(SETTLE_CONTACT.kn, 0.0))):
        rows, refused = [], []
        probe, *_ = collision(kind, contact, 1e-9, 0.5)
        t_c = contact.contact_time(0.5 if kind == "pair" else 1.0)
        for frac in cfg.dt_fracs:
            if t_c / frac > probe.max_stable_dt():
                # a sphere on a wall (m_eff = m) contacts longer than the limit's
                # stiffest contact (m_eff = m / 2): t_c/10 of it is above the limit
                refused.append(frac)
                log(f"  {scen:13s} dt = t_c/{frac:<4g} refused: above max_stable_dt()")
                continue
            r = collision_row(kind, contact, frac, cfg.phases, cfg.threads)
            rows.append(r)
            log(f"  {scen:13s} dt = t_c/{frac:<4g} e err worst {r['e_err_worst']:.3g} "
                f"mean {r['e_err_mean']:+.3g}  t_c err {r['tc_err_mean']:+.3g}  "
                f"KE after worst {r['ke_err_worst']:.3g}")
        out["collisions"][scen] = rows
        out.setdefault("refused", {})[scen] = refused
    # settle: the fine reference, then dt, skin and method sweeps
    nx, nz, T = cfg.settle_nx, cfg.settle_nz, cfg.settle_time
    log(f"  settle nx={nx} nz={nz} to t = {T}: reference at dt = t_c/{cfg.ref_frac:g}")
    ref = settle_row(nx, nz, T, t_c_pair / cfg.ref_frac, None, "multicolour", cfg.threads,
                     knob="reference", dt_frac=cfg.ref_frac)
    base_dt = 0.001
    base = settle_row(nx, nz, T, base_dt, None, "multicolour", cfg.threads,
                      reference=ref, knob="baseline", dt_frac=t_c_pair / base_dt)
    rows = []
    limit = dempar.settle(nx, nz).max_stable_dt()
    out["refused"]["settle"] = []
    for frac in cfg.dt_fracs:
        if T / math.ceil(T / (t_c_pair / frac) - 1e-9) > limit:
            out["refused"]["settle"].append(frac)
            log(f"  settle dt = t_c/{frac:<4g} refused: above max_stable_dt() = {limit:.4g}")
            continue
        r = settle_row(nx, nz, T, t_c_pair / frac, None, "multicolour", cfg.threads,
                       reference=ref, knob="dt", dt_frac=frac)
        rows.append(r)
        log(f"  settle dt = t_c/{frac:<4g} rms dev {r['rms_dev']:.3g}  KE dev "
            f"{r['ke_rel_dev']:.3g}")
    for skin_d in cfg.skins:
        r = settle_row(nx, nz, T, base_dt, skin_d * 1.0, "multicolour", cfg.threads,
                       reference=ref, baseline=base, knob="skin",
                       dt_frac=t_c_pair / base_dt)
        rows.append(r)
        log(f"  settle skin = {skin_d:g} d: rms dev {r['rms_dev']:.3g} (vs same dt "
            f"{r['rms_dev_same_dt']:.2g})  builds {r['builds']}")
    for m in cfg.methods:
        r = settle_row(nx, nz, T, base_dt, None, m, cfg.threads, reference=ref,
                       baseline=base, knob="method", dt_frac=t_c_pair / base_dt)
        rows.append(r)
        log(f"  settle method {m:17s} rms dev {r['rms_dev']:.3g} (vs multicolour "
            f"{r['rms_dev_same_dt']:.2g})")
    for r in [ref, base] + rows:
        r.pop("_state", None)
    ref.pop("_timer", None)                     # the reference is not a cost row
    timed = [r for scen in out["collisions"].values() for r in scen] + [base] + rows
    log(f"  timing {len(timed)} rows, {cfg.repeats} interleaved rounds")
    time_rows(timed, cfg.repeats, log)
    out["settle"] = {"reference": ref, "baseline": base, "rows": rows,
                     "nx": nx, "nz": nz, "t_end": T, "t_c": t_c_pair}
    return out


def scenario_rows(sweep: dict, scen: str) -> list[dict]:
    """The sweep's rows of scenario ``scen`` (a collision scenario or "settle")."""
    return sweep["settle"]["rows"] if scen == "settle" else sweep["collisions"][scen]


def dt_rules(sweep: dict) -> dict:
    """Per scenario and error target: the largest dt (smallest t_c/dt) that meets it."""
    rules = {}
    for scen, (_, key, _) in SCENARIOS.items():
        rows = [r for r in scenario_rows(sweep, scen) if r["knob"] == "dt"]
        rules[scen] = {}
        for target in TARGETS:
            ok = [r["dt_frac"] for r in rows if r.get(key) is not None and r[key] <= target]
            rules[scen][str(target)] = min(ok) if ok else None
    return rules


def mark_pareto(sweep: dict) -> None:
    """Set every sweep row's ``pareto`` flag: on its scenario's cost-error front (in place)."""
    for scen, (_, key, _) in SCENARIOS.items():
        rows = scenario_rows(sweep, scen)
        flags = pareto([r["sec_per_time"] for r in rows],
                       [max(r[key], 1e-300) for r in rows])
        for r, f in zip(rows, flags):
            r["pareto"] = f


# ----------------------------------------------------------------------------- determinism

def run_determinism(cfg, log) -> dict:
    """Per method: bitwise identity run to run and across thread counts."""
    bed = dempar.settle(cfg.det_nx, cfg.det_nz)
    bed.step(cfg.det_warmup, "full-list", 1)
    results = {}
    states = {}
    touched = bed.contacts()
    for m in cfg.methods:
        for t in cfg.det_threads:
            for rep in range(cfg.det_repeats):
                c = bed.copy()
                c.step(cfg.det_steps, m, t)
                touched = max(touched, c.contacts())
                states[(m, t, rep)] = (c.positions, c.velocities)
    warning = None
    if touched == 0:
        # the bed has not landed: no method sums a contact force, so every one is
        # "bitwise" for want of anything to add in another order
        warning = (f"no contacts at the start or the end of any run (the bed has not "
                   f"landed after {cfg.det_warmup} warm-up steps): the methods add no "
                   "contact forces, so 'bitwise' here says nothing; give more "
                   "--det-warmup steps")
        log(f"  warning: {warning}")
    x_ref, v_ref = states[("full-list", cfg.det_threads[0], 0)] if "full-list" in cfg.methods \
        else states[(cfg.methods[0], cfg.det_threads[0], 0)]

    def diff(a, b):
        return float(np.abs(a[0] - b[0]).max()), float(np.abs(a[1] - b[1]).max())

    for m in cfg.methods:
        first = states[(m, cfg.det_threads[0], 0)]
        run_to_run = {}
        worst_rr = (0.0, 0.0)
        for t in cfg.det_threads:
            same = True
            for rep in range(1, cfg.det_repeats):
                dx, dv = diff(states[(m, t, rep)], states[(m, t, 0)])
                same &= dx == 0.0 and dv == 0.0
                worst_rr = (max(worst_rr[0], dx), max(worst_rr[1], dv))
            run_to_run[str(t)] = same
        across = True
        worst_t = (0.0, 0.0)
        for t in cfg.det_threads:
            for rep in range(cfg.det_repeats):
                dx, dv = diff(states[(m, t, rep)], first)
                across &= dx == 0.0 and dv == 0.0
                worst_t = (max(worst_t[0], dx), max(worst_t[1], dv))
        vs_ref = (0.0, 0.0)
        for t in cfg.det_threads:
            for rep in range(cfg.det_repeats):
                dx, dv = diff(states[(m, t, rep)], (x_ref, v_ref))
                vs_ref = (max(vs_ref[0], dx), max(vs_ref[1], dv))
        results[m] = dict(run_to_run=run_to_run, run_to_run_all=all(run_to_run.values()),
                          across_threads=across, max_dx_run_to_run=worst_rr[0],
                          max_dv_run_to_run=worst_rr[1], max_dx_across_threads=worst_t[0],
                          max_dv_across_threads=worst_t[1], max_dx_vs_full_list=vs_ref[0],
                          max_dv_vs_full_list=vs_ref[1])
        r = results[m]
        log(f"  {m:17s} run-to-run {'bitwise' if r['run_to_run_all'] else 'DIFFERS'}  "
            f"across threads {'bitwise' if across else 'differs'} (max |dx| {worst_t[0]:.3g})"
            f"  vs full-list T=1 max |dx| {vs_ref[0]:.3g}")
    return {"warning": warning,
            "scene": f"settle nx={cfg.det_nx} nz={cfg.det_nz} (N = {bed.n}), "
                     f"{cfg.det_warmup} warm-up steps (full-list, 1 thread), then "
                     f"{cfg.det_steps} steps per run",
            "n": bed.n, "warmup": cfg.det_warmup, "steps": cfg.det_steps,
            "threads": list(cfg.det_threads), "repeats": cfg.det_repeats,
            "methods": results}


# ----------------------------------------------------------------------------- LAMMPS

def crosscheck_scenes() -> dict:
    """name -> (dempar system factory, total steps, frame interval, description)."""
    c = SETTLE_CONTACT
    fr = dempar.scenes.SETTLE_FRICTION

    def pair():
        return ParticleSystem([[0.0, 0.0, 0.0], [1.05, 0.0, 0.0]], [0.5, 0.5], [1.0, 1.0],
                              [[0.5, 0, 0], [-0.5, 0, 0]], contact=c, dt=1e-3, skin=0.1)

    def wall():
        return ParticleSystem([[0.3, -0.2, 0.6]], [0.5], [1.0], [[0.0, 0.0, -1.0]],
                              box=Box(z=Walls(lo=0.0)), contact=c, gravity=(0, 0, -1.0),
                              dt=1e-3, skin=0.1)

    def oblique():
        return ParticleSystem([[0.0, 0.0, 0.0], [0.95, 0.45, 0.1]], [0.5, 0.4], [1.0, 0.6],
                              [[0.5, 0.1, 0], [-0.5, 0, 0.05]], [[0, 0, 2.0], [1.0, 0, 0]],
                              contact=fr, dt=1e-3, skin=0.1)

    def settle1000():
        return dempar.settle(10, 10)

    def settle1000_friction():
        return dempar.settle(10, 10, friction=True)

    return {
        "pair": (pair, 150, 1, "two unit spheres head-on at relative speed 1 (settle law)"),
        "wall": (wall, 250, 1, "a sphere falling onto the floor under gravity (fix wall/gran)"),
        "oblique-friction": (oblique, 300, 1, "oblique pair with spin, radii 0.5/0.4, "
                             "friction 0.5, gamma_t 25 (settle friction law)"),
        "settle1000": (settle1000, 2000, 500, "settle nx=10 nz=10 (1,000 spheres), "
                       "LAMMPS 1,000 steps then run 1,000 pre no"),
        "settle1000-friction": (settle1000_friction, 2000, 500, "as settle1000 with the "
                                "friction variant (mu 0.5, gamma_t 25): rotation on"),
    }


def crosscheck(name: str, method: str = "multicolour", threads: int = 1, workdir=None) -> dict:
    """Run one scene in LAMMPS and dempar; compare every frame. Needs LAMMPS."""
    from dempar import lammps

    make, steps, every, desc = crosscheck_scenes()[name]
    s = make()
    scene = s.to_scene()
    warm = steps // 2 if name.startswith("settle") else 0
    ke0 = s.kinetic_energy()
    res = lammps.run(scene, warm, steps - warm, threads=1, workdir=workdir,
                     trajectory_every=every)
    frames_x, frames_v = [s.positions], [s.velocities]
    for _ in range(steps // every):
        s.step(every, method, threads)
        frames_x.append(s.positions)
        frames_v.append(s.velocities)
    lx, lv = res["trajectory_positions"], res["trajectory_velocities"]
    if len(lx) != len(frames_x):
        raise RuntimeError(f"{name}: LAMMPS gave {len(lx)} frames, dempar {len(frames_x)}")
    dx = np.array(frames_x) - lx
    for a, ax in enumerate(s.box.axes):
        if isinstance(ax, Periodic):
            L = ax.hi - ax.lo
            dx[..., a] -= L * np.round(dx[..., a] / L)
    dv = np.array(frames_v) - lv
    out = dict(name=name, description=desc, n=s.n, steps=steps, frame_every=every,
               warmup_then_pre_no=warm, ke_initial=ke0,
               frames=len(lx), method=method, threads=threads,
               max_abs_dx=float(np.abs(dx).max()), max_abs_dv=float(np.abs(dv).max()),
               x_scale=float(np.abs(lx).max()), v_scale=float(np.abs(lv).max()))
    out["max_rel_dx"] = out["max_abs_dx"] / out["x_scale"]
    out["max_rel_dv"] = out["max_abs_dv"] / max(out["v_scale"], 1e-300)
    final = np.abs(dx[-1]).max()
    out["final_max_abs_dx"] = float(final)
    out.update(ke_dempar=s.kinetic_energy(), ke_lammps=res["ke"],
               mean_z_dempar=float(s.positions[:, 2].mean()), mean_z_lammps=res["mean_z"],
               contacts_dempar=s.contacts(), contacts_lammps=res["contacts"],
               lammps_version=res["lammps_version"])
    out["ke_rel_diff"] = abs(out["ke_dempar"] / out["ke_lammps"] - 1.0) if res["ke"] else \
        abs(out["ke_dempar"])
    out["mean_z_diff"] = abs(out["mean_z_dempar"] - out["mean_z_lammps"])
    if s.contact.has_friction and "omega" in res:
        out["final_max_abs_domega"] = float(np.abs(s.angular_velocities - res["omega"]).max())
    return out


def run_lammps(cfg, log) -> dict:
    """The LAMMPS cross-check: per scene, dempar's and LAMMPS's trajectories compared
    (``available`` False, with the reason, without LAMMPS)."""
    from dempar import lammps

    ok, why = lammps.find_lammps()
    if not ok:
        log(f"  LAMMPS skipped: {why}")
        return {"available": False, "reason": why, "scenes": []}
    rows = []
    for name in crosscheck_scenes():
        r = crosscheck(name, threads=cfg.threads)
        rows.append(r)
        log(f"  {name:17s} max rel dx {r['max_rel_dx']:.3g}  dv {r['max_rel_dv']:.3g}  "
            f"KE {r['ke_dempar']:.10g} / {r['ke_lammps']:.10g}  contacts "
            f"{r['contacts_dempar']} / {r['contacts_lammps']}")
    return {"available": True, "reason": why, "scenes": rows}


# ----------------------------------------------------------------------------- reports

def _f(v, fmt="{:.3g}"):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return fmt.format(v)
    return str(v)


def md_table(header, rows) -> str:
    """A Markdown table of the accuracy report: cells written by ``_f``, unpadded."""
    return report.md_table(header, rows, cell=_f, align=False)


def markdown(res: dict) -> str:
    L = [f"# dempar accuracy results ({res['created']})", ""]
    mi = res.get("machine", {})
    L += [f"Machine: {mi.get('cpu_model')}, {mi.get('physical_cores')} physical cores, "
          f"load average at start {mi.get('load_average_start')}.  Threads: "
          f"{res['config']['threads']}.  Cost is the fastest of "
          f"{res['config']['repeats']} repeats, timed in interleaved rounds (every row once "
          f"per round).  Errors do not depend on the machine; costs do.", ""]
    sw = res.get("sweep")
    if sw:
        for scen in ("pair-damped", "wall-damped", "pair-elastic"):
            label, key, desc = SCENARIOS[scen]
            rows = sw["collisions"][scen]
            if rows:
                label += (f" (t_c = {rows[0]['t_c']:.4g}, e = {rows[0]['e_exact']:.4g}; "
                          f"analytic pi/omega_d and exp(-pi beta/omega_d))")
            refused = sw.get("refused", {}).get(scen)
            L += [f"## {scen}: {label}", "",
                  f"Primary error: {desc}.  {res['config']['phases']} impact phases per dt.", ""]
            L += [md_table(
                ["dt", "e err worst", "e err mean", "t_c err mean", "KE after worst",
                 "energy during contact", "s / time unit", "ns / particle-step", "Pareto"],
                [[f"t_c/{r['dt_frac']:g}", r["e_err_worst"], r["e_err_mean"], r["tc_err_mean"],
                  r["ke_err_worst"], r["energy_during_worst"], r["sec_per_time"],
                  r["ns_per_particle_step"], "*" if r["pareto"] else ""] for r in rows]), ""]
            if refused:
                L += ["Refused by max_stable_dt() (above the stability limit): " +
                      ", ".join(f"t_c/{f:g}" for f in refused) + ".", ""]
        st = sw["settle"]
        ref = st["reference"]
        L += [f"## settle: nx={st['nx']} nz={st['nz']} (N = {ref['n']}) to t = {st['t_end']}", "",
              f"Reference: dt = t_c/{ref['dt_frac']:g} = {ref['dt']:.4g} (t_c = {st['t_c']:.4g}), "
              f"multicolour.  'same dt' columns compare with the multicolour, default-skin "
              f"run at the same dt (0.001): they isolate what skin and method change.", ""]
        L += [md_table(
            ["knob", "dt", "skin", "method", "RMS dev", "max dev", "KE rel dev", "mean z dev",
             "RMS dev same dt", "builds", "s / time unit", "ns / particle-step", "Pareto"],
            [[r["knob"], f"t_c/{r['dt_frac']:.3g}", r["skin"], r["method"], r["rms_dev"],
              r["max_dev"], r["ke_rel_dev"], r["mean_z_dev"], r.get("rms_dev_same_dt"),
              r["builds"], r["sec_per_time"], r["ns_per_particle_step"],
              "*" if r["pareto"] else ""] for r in st["rows"]]), ""]
        if sw.get("refused", {}).get("settle"):
            L += ["Refused by max_stable_dt() (above the stability limit): " +
                  ", ".join(f"t_c/{f:g}" for f in sw["refused"]["settle"]) + ".", ""]
        L += ["## dt rules: the largest dt meeting each error target", "",
              md_table(["scenario", "metric"] + [f"<= {t:g}" for t in TARGETS],
                       [[scen, SCENARIOS[scen][2]] +
                        [f"t_c/{v:g}" if v else f"< t_c/{max(res['config']['dt_fracs']):g}"
                         for v in (res["rules"][scen][str(t)] for t in TARGETS)]
                        for scen in SCENARIOS]), ""]
    det = res.get("determinism")
    if det:
        L += ["## Determinism", "", f"Scene: {det['scene']}.  Threads {det['threads']}, "
              f"{det['repeats']} runs each.", ""]
        if det.get("warning"):
            L += [f"**Warning:** {det['warning']}.", ""]
        L += [md_table(
            ["method", "run to run"] + [f"T={t}" for t in det["threads"]] +
            ["across threads", "largest |dx| across runs", "largest |dv| across runs",
             "largest |dx| vs full-list"],
            [[m, r["run_to_run_all"]] + [r["run_to_run"][str(t)] for t in det["threads"]] +
             [r["across_threads"], max(r["max_dx_across_threads"], r["max_dx_run_to_run"]),
              max(r["max_dv_across_threads"], r["max_dv_run_to_run"]), r["max_dx_vs_full_list"]]
             for m, r in det["methods"].items()]), ""]
    lm = res.get("lammps")
    if lm:
        L += ["## LAMMPS cross-check", ""]
        if not lm["available"]:
            L += [f"Skipped: {lm['reason']}", ""]
        else:
            L += [f"{lm['reason']}.", ""]
            L += [md_table(
                ["scene", "N", "steps", "frames", "max rel dx", "max rel dv", "max |dx|",
                 "KE dempar", "KE LAMMPS", "mean z diff", "contacts dempar", "contacts LAMMPS"],
                [[r["name"], r["n"], r["steps"], r["frames"], r["max_rel_dx"], r["max_rel_dv"],
                  r["max_abs_dx"], f"{r['ke_dempar']:.12g}", f"{r['ke_lammps']:.12g}",
                  r["mean_z_diff"], r["contacts_dempar"], r["contacts_lammps"]]
                 for r in lm["scenes"]]), ""]
    return "\n".join(L) + "\n"


SWEEP_COLUMNS = ["scenario", "knob", "dt", "dt_frac", "skin", "method", "threads", "steps", "n",
                 "e_err_worst", "e_err_mean", "e_err_absmean", "tc_err_mean", "tc_err_worst",
                 "ke_err_worst", "ke_err_mean", "energy_during_worst", "rms_dev", "max_dev",
                 "ke_rel_dev", "mean_z_dev", "rms_dev_same_dt", "max_dev_same_dt", "builds",
                 "wall_s", "wall_s_median", "sec_per_time", "ns_per_particle_step", "pareto"]


def sweep_csv(res) -> str:
    """``accuracy_sweep.csv``: one row per sweep row of every scenario."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(SWEEP_COLUMNS)
    for scen in SCENARIOS:
        for r in scenario_rows(res["sweep"], scen):
            w.writerow([scen] + [r.get(k, "") if r.get(k) is not None else ""
                                 for k in SWEEP_COLUMNS[1:]])
    return buf.getvalue()


def determinism_csv(res) -> str:
    """``determinism.csv``: per method, bitwise run-to-run and across thread counts, and
    the largest difference."""
    det = res["determinism"]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["method", "run_to_run_bitwise"] + [f"run_to_run_T{t}" for t in det["threads"]]
               + ["across_threads_bitwise", "max_dx_run_to_run", "max_dx_across_threads",
                  "max_dv_across_threads", "max_dx_vs_full_list"])
    for m, r in det["methods"].items():
        w.writerow([m, r["run_to_run_all"]] + [r["run_to_run"][str(t)] for t in det["threads"]]
                   + [r["across_threads"], r["max_dx_run_to_run"], r["max_dx_across_threads"],
                      r["max_dv_across_threads"], r["max_dx_vs_full_list"]])
    return buf.getvalue()


def lammps_csv(res) -> str:
    """``lammps.csv``: per cross-check scene, the largest differences from LAMMPS."""
    cols = ["name", "n", "steps", "frames", "max_rel_dx", "max_rel_dv", "max_abs_dx",
            "max_abs_dv", "final_max_abs_dx", "ke_dempar", "ke_lammps", "ke_rel_diff",
            "mean_z_dempar", "mean_z_lammps", "mean_z_diff", "contacts_dempar",
            "contacts_lammps", "final_max_abs_domega"]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(cols)
    for r in res["lammps"]["scenes"]:
        w.writerow([r.get(c, "") for c in cols])
    return buf.getvalue()


def plot(json_path, outdir) -> list[Path]:
    """Error against cost, log-log, Pareto front marked: from the results JSON alone."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    try:
        res = json.loads(Path(json_path).read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{json_path}: not a readable accuracy JSON ({exc})") from None
    if not isinstance(res, dict):
        raise ValueError(f"{json_path}: not an accuracy JSON of python -m dempar.bench accuracy")
    sw = res.get("sweep")
    if not sw:
        return []
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5))
    markers = {"dt": ("o", "C0"), "skin": ("s", "C1"), "method": ("^", "C2")}
    for ax, scen in zip(axes.flat, SCENARIOS):
        label, key, desc = SCENARIOS[scen]
        rows = sw["settle"]["rows"] if scen == "settle" else sw["collisions"][scen]
        if scen != "settle" and rows:
            label += f" (e = {rows[0]['e_exact']:.3g})"
        floor = 1e-17
        for knob, (mk, col) in markers.items():
            sel = [r for r in rows if r["knob"] == knob]
            if not sel:
                continue
            ax.scatter([r["sec_per_time"] for r in sel], [max(r[key], floor) for r in sel],
                       marker=mk, color=col, label=f"{knob} sweep", zorder=3, s=28)
        for r in rows:
            if r["knob"] == "dt":
                ax.annotate(f"t_c/{r['dt_frac']:g}", (r["sec_per_time"], max(r[key], floor)),
                            textcoords="offset points", xytext=(4, 3), fontsize=7)
        front = sorted((r for r in rows if r.get("pareto")), key=lambda r: r["sec_per_time"])
        if front:
            ax.plot([r["sec_per_time"] for r in front], [max(r[key], floor) for r in front],
                    "k--", lw=1, zorder=2, label="Pareto front")
            ax.scatter([r["sec_per_time"] for r in front],
                       [max(r[key], floor) for r in front], s=90, facecolors="none",
                       edgecolors="k", zorder=4)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_title(f"{scen}: {label}", fontsize=10)
        ax.set_xlabel("cost: wall seconds per simulated time unit")
        ax.set_ylabel(desc, fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    cfg = res["config"]
    fig.suptitle(f"dempar: error against cost ({res['machine'].get('cpu_model')}, "
                 f"{cfg['threads']} thread(s); settle nx={cfg['settle_nx']} nz={cfg['settle_nz']})",
                 fontsize=10)
    fig.tight_layout()
    paths = []
    for ext in ("png", "svg"):
        p = outdir / f"accuracy_pareto.{ext}"
        fig.savefig(p, dpi=130)
        paths.append(p)
    plt.close(fig)
    return paths


def write_outputs(res: dict, outdir) -> list[Path]:
    """Write the JSON, Markdown and CSV files of ``res`` into ``outdir``; the parts an
    earlier run left there that this one lacks (a CSV, the figure) are removed, so
    nothing in the folder disagrees with its accuracy.md."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    stale = [outdir / n for n in ("accuracy_sweep.csv", "determinism.csv", "lammps.csv",
                                  "accuracy_pareto.png", "accuracy_pareto.svg")]
    for path in stale:
        path.unlink(missing_ok=True)
    paths = []
    jp = outdir / "accuracy.json"
    jp.write_text(json.dumps(_jsonable(res), indent=1) + "\n")
    paths.append(jp)
    (outdir / "accuracy.md").write_text(markdown(res))
    paths.append(outdir / "accuracy.md")
    if res.get("sweep"):
        (outdir / "accuracy_sweep.csv").write_text(sweep_csv(res))
        paths.append(outdir / "accuracy_sweep.csv")
    if res.get("determinism"):
        (outdir / "determinism.csv").write_text(determinism_csv(res))
        paths.append(outdir / "determinism.csv")
    if res.get("lammps") and res["lammps"]["available"]:
        (outdir / "lammps.csv").write_text(lammps_csv(res))
        paths.append(outdir / "lammps.csv")
    return paths


# ----------------------------------------------------------------------------- command line

_float_list = argtypes.float_list
_methods = argtypes.methods
_pos_int = argtypes.positive_int


def _dt_fracs(text):
    vals = _float_list(text)
    if min(vals) < 10:
        raise argparse.ArgumentTypeError(
            f"dt fractions must be >= 10 (dt <= t_c/10 is dempar's stability limit), got {text!r}")
    return vals


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m dempar.bench accuracy``."""
    p = argparse.ArgumentParser(
        # full option names only: --quick's guard checks them (--det-thr slipped past)
        allow_abbrev=False,
        prog="python -m dempar.bench accuracy",
        description="Error against cost for every knob that could trade accuracy for speed "
                    "(time step, neighbour skin, force method), determinism per method, and "
                    "a trajectory cross-check against LAMMPS.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n"
               "  python -m dempar.bench accuracy --determinism --out docs/results/accuracy\n"
               "  python -m dempar.bench accuracy --quick --no-lammps\n"
               "  python -m dempar.bench accuracy --no-sweep --determinism --no-lammps\n"
               "  python -m dempar.bench accuracy --plot docs/results/accuracy/accuracy.json\n")
    p.add_argument("--out", default="accuracy-out", metavar="DIR",
                   help="output folder (default: accuracy-out)")
    p.add_argument("--threads", type=argtypes.threads, default=1, metavar="T",
                   help="threads for the sweep and the LAMMPS comparison (default 1)")
    p.add_argument("--repeats", type=_pos_int, default=3, metavar="R",
                   help="timing rounds (every row once per round, rounds as the outer loop); "
                        "the fastest of a row's repeats is reported (default 3)")
    p.add_argument("--dt-fracs", type=_dt_fracs, default=DEFAULT_DT_FRACS, metavar="LIST",
                   help="time steps as t_c / value, comma-separated, each >= 10 (default "
                        + ",".join(map(str, DEFAULT_DT_FRACS)) + ")")
    p.add_argument("--skins", type=_float_list, default=DEFAULT_SKINS, metavar="LIST",
                   help="neighbour skins in particle diameters (default "
                        + ",".join(map(str, DEFAULT_SKINS)) + ")")
    p.add_argument("--methods", type=_methods, default=tuple(dempar.METHODS), metavar="LIST",
                   help="force methods, comma-separated or 'all' (default all)")
    p.add_argument("--phases", type=_pos_int, default=16, metavar="K",
                   help="impact phases per collision dt (default 16)")
    p.add_argument("--settle-nx", type=_pos_int, default=10, metavar="NX",
                   help="settle bed for the sweep: nx (default 10)")
    p.add_argument("--settle-nz", type=_pos_int, default=5, metavar="NZ",
                   help="settle bed for the sweep: nz (default 5; N = nx*nx*nz)")
    p.add_argument("--settle-time", type=float, default=2.0, metavar="T",
                   help="simulated time of each settle run (default 2.0: the bed lands and "
                        "compacts)")
    p.add_argument("--ref-frac", type=float, default=2000.0, metavar="F",
                   help="settle reference time step t_c / F (default 2000)")
    p.add_argument("--no-sweep", action="store_true", help="skip the error-against-cost sweep")
    p.add_argument("--quick", action="store_true",
                   help="a fast smoke run: few dt values, skins and phases, a small bed, "
                        "one repeat")
    p.add_argument("--determinism", action="store_true",
                   help="also measure run-to-run and across-thread determinism per method")
    p.add_argument("--det-threads", type=argtypes.thread_list, default=DEFAULT_DET_THREADS,
                   metavar="LIST",
                   help="thread counts for --determinism (default 1,2,3,4,8)")
    p.add_argument("--det-repeats", type=_pos_int, default=2, metavar="R",
                   help="runs per (method, threads) for --determinism (default 2)")
    p.add_argument("--det-steps", type=_pos_int, default=1000, metavar="S",
                   help="steps per determinism run (default 1000)")
    p.add_argument("--det-warmup", type=int, default=1000, metavar="S",
                   help="warm-up steps before the determinism runs (default 1000)")
    p.add_argument("--det-nx", type=_pos_int, default=10, metavar="NX",
                   help="determinism bed nx (default 10)")
    p.add_argument("--det-nz", type=_pos_int, default=10, metavar="NZ",
                   help="determinism bed nz (default 10; N = 1,000)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--lammps", dest="lammps", action="store_const", const="yes", default="auto",
                   help="require the LAMMPS cross-check (error if LAMMPS is absent); by "
                        "default it runs when LAMMPS is installed and is reported as skipped "
                        "otherwise")
    g.add_argument("--no-lammps", dest="lammps", action="store_const", const="no",
                   help="skip the LAMMPS cross-check")
    p.add_argument("--no-plot", action="store_true", help="do not draw the figure")
    p.add_argument("--plot", metavar="JSON", dest="plot_json",
                   help="only redraw the figure from a results JSON (into --out if given, "
                        "else beside the JSON)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return p


def run(cfg, log=lambda msg: None) -> dict:
    """Run the parts ``cfg`` asks for; returns the results (what ``accuracy.json`` holds)."""
    res = {"schema": SCHEMA,
           "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
           "command": "python -m dempar.bench accuracy " + " ".join(cfg.argv),
           "config": {k: (list(v) if isinstance(v, tuple) else v)
                      for k, v in vars(cfg).items() if k not in ("argv",)}}
    try:
        from . import machine
        res["machine"] = machine.machine_info()
        res["build"] = dempar.build_info()
        res["software"] = machine.software_info()
    except Exception as exc:  # the report is still useful without the machine block
        res["machine"] = {"error": repr(exc)}
    t0 = time.perf_counter()
    if not cfg.no_sweep:
        log("sweep: collisions and settle")
        res["sweep"] = run_sweep(cfg, log)
        mark_pareto(res["sweep"])
        res["rules"] = dt_rules(res["sweep"])
    if cfg.determinism:
        log("determinism")
        res["determinism"] = run_determinism(cfg, log)
    if cfg.lammps != "no":
        log("LAMMPS cross-check")
        res["lammps"] = run_lammps(cfg, log)
        if cfg.lammps == "yes" and not res["lammps"]["available"]:
            raise SystemExit(f"dempar.bench accuracy: --lammps given but {res['lammps']['reason']}")
    res["elapsed_s"] = time.perf_counter() - t0
    try:
        res["load_average_end"] = list(__import__("os").getloadavg())
    except OSError:
        pass
    return res


def main(argv=None) -> int:
    """``python -m dempar.bench accuracy``: run, write the outputs; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "accuracy":
        argv = argv[1:]
    parser = build_parser()
    cfg = parser.parse_args(argv)
    cfg.argv = argv

    def given(option: str) -> bool:
        return any(a == option or a.startswith(option + "=") for a in argv)
    if cfg.plot_json:
        src = Path(cfg.plot_json)
        if not src.exists():
            parser.error(f"--plot: no such file {src}")
        out = Path(cfg.out) if given("--out") else src.resolve().parent
        try:
            paths = plot(src, out)
        except ValueError as exc:
            parser.error(f"--plot: {exc}")
        if not paths:
            parser.error(f"--plot: {src} holds no error-against-cost sweep to draw")
        for path in paths:
            print(path)
        return 0
    if cfg.quick:
        # a smaller run in every option the command line leaves at its default
        quick = dict(dt_fracs=(10, 25, 50, 100), skins=(0.1, 0.5),
                     phases=min(cfg.phases, 4), settle_nx=min(cfg.settle_nx, 5),
                     settle_nz=min(cfg.settle_nz, 3), settle_time=min(cfg.settle_time, 0.5),
                     ref_frac=min(cfg.ref_frac, 400.0), repeats=1,
                     det_threads=tuple(t for t in cfg.det_threads if t <= 2) or (1,),
                     det_steps=min(cfg.det_steps, 100), det_warmup=min(cfg.det_warmup, 100),
                     det_nx=min(cfg.det_nx, 5), det_nz=min(cfg.det_nz, 3))
        for key, val in quick.items():
            if not given("--" + key.replace("_", "-")):
                setattr(cfg, key, val)
    if cfg.settle_time <= 0 or not math.isfinite(cfg.settle_time):
        parser.error("--settle-time must be > 0")
    if not (math.isfinite(cfg.ref_frac) and cfg.ref_frac > 0):
        parser.error(f"--ref-frac must be a finite number > 0, got {cfg.ref_frac}")
    if cfg.no_sweep and not cfg.determinism and cfg.lammps == "no":
        parser.error("nothing to run: --no-sweep and --no-lammps leave only --determinism, "
                     "which is not given")
    argtypes.writable_folder(parser, Path(cfg.out))
    if cfg.ref_frac < max(cfg.dt_fracs):
        parser.error("--ref-frac must be at least the largest of --dt-fracs")
    if cfg.det_warmup < 0:
        parser.error("--det-warmup must be >= 0")
    # the settle box is periodic in x and y: 1.1 nx must hold 3 cells of 1 + skin
    if not cfg.no_sweep and 1.1 * cfg.settle_nx < 3 * (1.0 + max(cfg.skins + (0.3,))):
        parser.error(f"--settle-nx {cfg.settle_nx} is too small for a skin of "
                     f"{max(cfg.skins + (0.3,)):g}: the periodic box needs 3 cells of "
                     "(diameter + skin); raise --settle-nx or lower --skins")
    if cfg.determinism and 1.1 * cfg.det_nx < 3 * 1.3:
        parser.error("--det-nx must be at least 4 (3 cells of diameter + skin across the box)")
    # one run or one thread count compares nothing, and would report "bitwise" for it
    if cfg.determinism and cfg.det_repeats < 2:
        parser.error(f"--det-repeats must be >= 2 (run to run compares two runs), got "
                     f"{cfg.det_repeats}")
    if cfg.determinism and len(set(cfg.det_threads)) < 2:
        parser.error(f"--det-threads needs two thread counts or more to compare across "
                     f"threads, got {','.join(map(str, cfg.det_threads))}")

    def log(msg):
        if not cfg.quiet:
            print(msg, file=sys.stderr, flush=True)

    res = run(cfg, log)
    paths = write_outputs(res, cfg.out)
    if not cfg.no_plot and res.get("sweep"):
        paths += plot(Path(cfg.out) / "accuracy.json", cfg.out)
    print(markdown(res))
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
