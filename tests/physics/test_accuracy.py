"""Verification against analytic results (docs/accuracy.md).

Every tolerance is stated beside its check (or in tests/data) with the value this
build gives.  The contact law is the settle scene's (kn = 2000, gamma_n = 50, unit
spheres) unless a test says otherwise.

Impact phase.  Where a contact begins and ends inside a time step changes the
discrete result: the dashpot force jumps from 0 to ``m_eff gamma_n v_n`` when
the spheres touch, and the last step of a contact may still pull with it.  One
collision therefore says little; each check runs ``PHASES`` collisions whose
first touch falls at evenly spaced fractions of a step and reports the mean over
phases (what a bed of random impacts sees) and the worst phase.
"""

import json
import math

import numpy as np
import pytest

import dempar
from dempar import Box, ContactModel, ParticleSystem, Walls

from tests import helpers

KN, GN = 2000.0, 50.0
DAMPED = ContactModel(KN, GN)
ELASTIC = ContactModel(KN, 0.0)
#: impact phases per check: first touch at (k + 0.5) / PHASES of a step
PHASES = 16


# --------------------------------------------------------------- helpers

def collide(system, gap, normal_velocity, potential, max_steps=200_000):
    """Step one at a time through one contact.

    ``gap(s)`` is the surface gap (negative while in contact), ``normal_velocity(s)``
    the relative normal velocity, ``potential(s)`` the spring energy.  Returns the
    contact duration (gap zero crossings interpolated linearly within the step),
    the restitution ``-u_after / u_before``, and the largest relative change of
    (kinetic + spring) energy during the contact.
    """
    dt = system.dt
    e0 = system.kinetic_energy()
    u0 = normal_velocity(system)
    g_prev, k, state, worst = gap(system), 0, 0, 0.0
    t_in = t_out = None
    while k < max_steps:
        system.step(1, "full-list", 1)
        k += 1
        g = gap(system)
        en = system.kinetic_energy() + system.rotational_energy() + potential(system)
        worst = max(worst, abs(en / e0 - 1.0))
        if state == 0 and g < 0:
            t_in, state = (k - 1 + g_prev / (g_prev - g)) * dt, 1
        elif state == 1 and g >= 0:
            t_out = (k - 1 + g_prev / (g_prev - g)) * dt
            break
        g_prev = g
    assert t_out is not None, "the contact did not end"
    system.step(1, "full-list", 1)
    return dict(duration=t_out - t_in, restitution=-normal_velocity(system) / u0,
                energy_during=worst, ke_after=system.kinetic_energy() / e0 - 1.0,
                system=system)


def pair_case(contact, dt, phase, radii=(0.5, 0.5), masses=(1.0, 1.0), speed=1.0):
    """Two spheres closing head-on along x at relative ``speed``, zero momentum."""
    r0, r1 = radii
    m0, m1 = masses
    reach = r0 + r1
    gap0 = speed * dt * (2 + phase)           # first touch in step 3 at this phase
    s = ParticleSystem([[0.0, 0.0, 0.0], [reach + gap0, 0.0, 0.0]], radii, masses,
                       [[speed * m1 / (m0 + m1), 0, 0], [-speed * m0 / (m0 + m1), 0, 0]],
                       contact=contact, dt=dt)

    def gap(s):
        x = s.positions
        return x[1, 0] - x[0, 0] - reach

    def un(s):
        v = s.velocities
        return v[1, 0] - v[0, 0]

    def pot(s):
        d = max(0.0, -gap(s))
        return 0.5 * contact.kn * d * d

    return s, gap, un, pot


def wall_case(contact, dt, phase, radius=0.5, mass=1.0, speed=1.0):
    """A sphere falling (no gravity) onto a floor at z = 0 at ``speed``."""
    s = ParticleSystem([[0.0, 0.0, radius + speed * dt * (2 + phase)]], [radius], [mass],
                       [[0.0, 0.0, -speed]], box=Box(z=Walls(lo=0.0)), contact=contact, dt=dt)

    def gap(s):
        return s.positions[0, 2] - radius

    def un(s):
        return s.velocities[0, 2]

    def pot(s):
        d = max(0.0, -gap(s))
        return 0.5 * contact.kn * d * d

    return s, gap, un, pot


#: name -> (builder, keyword arguments, m_eff)
POLY_MASSES = (8.0, 0.008)          # radius 1.0 and 0.1 at one density: mass ratio 1000
CASES = {
    "pair": (pair_case, {}, 0.5),
    "wall": (wall_case, {}, 1.0),
    "poly": (pair_case, dict(radii=(1.0, 0.1), masses=POLY_MASSES),
             POLY_MASSES[0] * POLY_MASSES[1] / sum(POLY_MASSES)),
}


def sweep(case, contact, dt):
    """Collisions at PHASES impact phases: arrays of each measured quantity."""
    build, kw, _ = CASES[case]
    rows = [collide(*build(contact, dt, (k + 0.5) / PHASES, **kw)) for k in range(PHASES)]
    return {key: np.array([r[key] for r in rows])
            for key in ("duration", "restitution", "energy_during", "ke_after")}


def place_spheres(radii, L, seed=0, max_overlap=0.2):
    """Random centres in a periodic cube of side L; overlaps < max_overlap x smaller radius."""
    rng = np.random.default_rng(seed)
    x = np.empty((len(radii), 3))
    for i, r in enumerate(radii):
        for _ in range(10_000):
            c = rng.uniform(0.0, L, 3)
            d = x[:i] - c
            d -= L * np.round(d / L)
            ov = radii[:i] + r - np.sqrt((d * d).sum(axis=1))
            if not np.any(ov > max_overlap * np.minimum(radii[:i], r)):
                break
        else:
            raise RuntimeError("could not place the spheres")
        x[i] = c
    return np.asarray(radii, dtype=float), x


# --------------------------------------------------------------- damped head-on collisions

# Limits at dt = t_c/50 on the phase mean of e and t_c and on the worst phase, with
# the values observed, are data: tests/data/accuracy-collisions.json.  "Within 3% at
# t_c/50" holds for t_c everywhere and for e of the pair and the polydisperse pair;
# the more strongly damped wall contact needs t_c/100 for 3% in e.
COLLISIONS = json.loads((helpers.DATA / "accuracy-collisions.json").read_text())
TOL50 = COLLISIONS["limits_tc50"]  # case: (mean e, worst e, mean t_c, worst t_c)


@pytest.mark.parametrize("case", list(CASES))
def test_damped_collision_restitution_and_duration(case):
    """Damped head-on collisions at t_c/50 give the analytic restitution and contact time
    within the limits of tests/data/accuracy-collisions.json, and the errors fall at
    first order in dt."""
    _, _, meff = CASES[case]
    t_c, e = DAMPED.contact_time(meff), DAMPED.restitution(meff)
    # analytic damped oscillator, independently of ContactModel
    beta = GN / 2.0
    omega_d = math.sqrt(KN / meff - beta**2)
    assert t_c == pytest.approx(math.pi / omega_d, rel=1e-14)
    assert e == pytest.approx(math.exp(-math.pi * beta / omega_d), rel=1e-14)

    errs = {}
    for frac in (50, 100):
        r = sweep(case, DAMPED, t_c / frac)
        de, dt_ = r["restitution"] / e - 1.0, r["duration"] / t_c - 1.0
        errs[frac] = (de.mean(), np.abs(de).max(), dt_.mean(), np.abs(dt_).max())
    tol = TOL50[case]
    for name, got, lim in zip(("mean e", "worst e", "mean t_c", "worst t_c"), errs[50], tol):
        assert abs(got) < lim, f"{case}: {name} error {got:.3g} at t_c/50 (limit {lim})"
    # first order: halving dt halves the error.  Observed ratios t_c/50 -> t_c/100
    # (order = log2 ratio): worst e 2.03 / 2.01 / 2.01 (pair / wall / poly), mean
    # t_c 2.04 / 2.03 / 2.10, mean e 2.04 / 1.88 / 2.08.  The wall's mean e is order
    # 0.91 there (second-order terms still visible), 2.01 from t_c/100 to t_c/200.
    for idx, name, least in ((1, "worst e", 1.95), (2, "mean t_c", 1.95),
                             (3, "worst t_c", 1.95), (0, "mean e", 1.8)):
        ratio = abs(errs[50][idx]) / abs(errs[100][idx])
        assert ratio >= least, f"{case}: {name} error fell only {ratio:.3f}x on halving dt"


def test_polydisperse_pair_uses_the_effective_mass():
    """t_c extrapolated to dt -> 0 (Richardson, first order) matches m_eff, not m_small.

    m_eff = 0.0079920 against m_small = 0.008: t_c differs by 5.0e-4.  The
    extrapolated duration is within 1e-4 of t_c(m_eff) (observed 2e-5).
    """
    _, _, meff = CASES["poly"]
    t_c = DAMPED.contact_time(meff)
    d = {frac: sweep("poly", DAMPED, t_c / frac)["duration"].mean() for frac in (100, 200)}
    extrapolated = 2.0 * d[200] - d[100]
    assert abs(extrapolated / t_c - 1.0) < 1e-4
    wrong = DAMPED.contact_time(min(POLY_MASSES))
    assert abs(extrapolated / wrong - 1.0) > 4e-4
    # each sphere's velocity change is the same impulse over its own mass
    s, *_ = pair_case(DAMPED, t_c / 100, 0.5, radii=(1.0, 0.1), masses=POLY_MASSES)
    v0 = s.velocities[:, 0]
    r = collide(*pair_case(DAMPED, t_c / 100, 0.5, radii=(1.0, 0.1), masses=POLY_MASSES))
    dv = r["system"].velocities[:, 0] - v0
    assert POLY_MASSES[0] * dv[0] == pytest.approx(-POLY_MASSES[1] * dv[1], rel=1e-12)


def test_polydisperse_cells_sized_by_largest_radius():
    """Cells are at least the largest contact distance plus the skin on every axis."""
    from dempar import Periodic
    L = 12.0
    radii, x = place_spheres(np.where(np.arange(300) % 10 == 0, 1.0, 0.1), L, seed=1)
    s = ParticleSystem(x, radii, density=6 / math.pi, contact=DAMPED, dt=1e-4, skin=0.05,
                       box=Box(Periodic(0, L), Periodic(0, L), Walls()))
    counts, _, widths = s.engine.grid()
    edge = 2.0 * radii.max() + s.skin
    for nc, w in zip(counts, widths):
        assert nc == 1 or w >= edge * (1 - 1e-12)
    # and the stable dt is set by the lightest pair: m_eff = m_min / 2
    m_min = s.masses.min()
    assert s.max_stable_dt() == pytest.approx(DAMPED.contact_time(m_min / 2) / 10, rel=1e-14)


# --------------------------------------------------------------- undamped collisions

# Kinetic energy after the contact, relative to before (observed; the three cases
# give the same numbers to 3 digits, as they must: with dt = t_c/N the discrete
# map is the same in units of t_c):
#           phase mean (t_c/50)   worst phase t_c/50   t_c/100    t_c/200
#   all     -2.7e-7               3.07e-5              3.82e-6    4.77e-7
# The loss depends on where inside a step the contact starts and ends (a kink of
# the force at zero overlap): it is linear in the phase, of both signs, and falls
# as dt^3 (ratio 8 on halving).  The 1e-5 at t_c/50 holds for the phase
# mean and for phases near the middle of a step; the worst phase needs t_c/100.
# Energy error during the contact (kinetic + spring): 9.8e-4 at t_c/50, 2.5e-4 at
# t_c/100, 6.1e-5 at t_c/200: dt^2 (observed ratio 4.00 on halving, order 2.00).
# Elastic contact duration: error 1.65e-4 at t_c/50, second order (ratio 4.00).


@pytest.mark.parametrize("case", list(CASES))
def test_elastic_collision_conserves_energy(case):
    """Elastic collisions keep their energy (to dt^3 after, dt^2 during the contact), with
    e = 1 and t_c = pi sqrt(m_eff / kn)."""
    _, _, meff = CASES[case]
    t_c = ELASTIC.contact_time(meff)
    assert t_c == pytest.approx(math.pi * math.sqrt(meff / KN), rel=1e-14)
    r50 = sweep(case, ELASTIC, t_c / 50)
    r100 = sweep(case, ELASTIC, t_c / 100)
    assert abs(r50["ke_after"].mean()) < 1e-5
    assert np.abs(r50["ke_after"]).max() < 4e-5
    assert np.abs(r100["ke_after"]).max() < 1e-5
    assert np.abs(r50["ke_after"]).max() / np.abs(r100["ke_after"]).max() > 6.0  # dt^3
    # elastic: e = 1 and t_c = pi sqrt(m_eff / kn), to first order in dt
    assert np.abs(r50["restitution"] - 1.0).max() < 2e-5
    d50, d100 = r50["duration"].mean() / t_c - 1.0, r100["duration"].mean() / t_c - 1.0
    assert abs(d50) < 3e-4 and 3.6 < d50 / d100 < 4.4
    # during the contact: second order
    during50, during100 = r50["energy_during"].max(), r100["energy_during"].max()
    assert during50 < 2e-3
    ratio = during50 / during100
    assert 3.6 < ratio < 4.4, f"energy error during contact fell {ratio:.3f}x on halving dt"


# --------------------------------------------------------------- static column

@pytest.mark.parametrize("k", [1, 8])
def test_static_column_overlaps(k):
    """k unit spheres stacked on the floor: contact i from the top carries i m g.

    Started exactly touching; after 60,000 steps (dt = 1e-3) every overlap is
    within 1e-8 relative of i m g / kn (observed 3.3e-13 and 7.8e-13), and the error fell by
    more than 1e4 from its value at t = 12.
    """
    m, g = 1.0, 1.0
    x = np.zeros((k, 3))
    x[:, 2] = 0.5 + np.arange(k)
    s = ParticleSystem(x, np.full(k, 0.5), np.full(k, m), box=Box(z=Walls(lo=0.0)),
                       contact=DAMPED, gravity=(0, 0, -g), dt=1e-3)

    def rel_error():
        z = np.sort(s.positions[:, 2])
        err = abs((0.5 - z[0]) / (k * m * g / KN) - 1.0)  # the floor carries all k
        if k > 1:
            carried = (k - 1 - np.arange(k - 1)) * m * g  # bottom pair carries k-1 above it
            err = max(err, np.abs((1.0 - np.diff(z)) / (carried / KN) - 1.0).max())
        return err

    s.step(12_000, "full-list", 1)
    early = rel_error()
    s.step(48_000, "full-list", 1)
    late = rel_error()
    assert late < 1e-8
    assert k == 1 or late < early * 1e-4
    assert np.all(s.positions[:, :2] == 0.0)    # the column stays exactly vertical
    assert s.kinetic_energy() < 1e-15


# --------------------------------------------------------------- sliding to rolling

@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.6, -0.8)])
def test_sliding_sphere_ends_rolling_at_five_sevenths(direction):
    """Launched sliding (no spin) on a floor with Coulomb friction mu = 0.5.

    Slipping: the speed falls as v0 - mu g t (to 1e-9; Coulomb limit, F_n = m g
    exactly at the static overlap).  It rolls without slipping from t = 2 v0 /
    (7 mu g); the final speed is 5/7 v0 to 1e-10 relative (observed 3e-14: the
    discrete kicks conserve angular momentum about the contact point exactly, so
    only the slip decay matters), with omega x r_c = -v at the contact point.
    """
    R, m, g, mu, v0 = 0.5, 1.0, 1.0, 0.5, 1.0
    c = ContactModel(KN, GN, friction=mu)
    vdir = np.array([direction[0], direction[1], 0.0])
    s = ParticleSystem([[0.0, 0.0, R - m * g / KN]], [R], [m], [v0 * vdir],
                       box=Box(z=Walls(lo=0.0)), contact=c, gravity=(0, 0, -g), dt=1e-3)
    s.step(300, "full-list", 1)                         # t = 0.3, still slipping
    v = s.velocities[0]
    assert v == pytest.approx((v0 - mu * g * 0.3) * vdir, abs=1e-9)
    s.step(1700, "full-list", 1)                        # t = 2.0 > 4/7
    v, w = s.velocities[0], s.angular_velocities[0]
    np.testing.assert_allclose(v, 5.0 / 7.0 * v0 * vdir, rtol=0, atol=1e-10)
    contact_point_velocity = v + np.cross(w, [0.0, 0.0, -R])
    assert np.abs(contact_point_velocity).max() < 1e-10
    # 2/7 of the kinetic energy is lost to sliding
    e = s.kinetic_energy() + s.rotational_energy()
    assert e == pytest.approx(5.0 / 7.0 * 0.5 * m * v0**2, rel=1e-9)


def test_a_stiff_tangential_dashpot_rolls_at_the_time_step_limit():
    """The stable dt includes the tangential bound 1 / (3.5 gamma_t): with gamma_t =
    1000 (gamma_n 10) a dt of t_c / 10 = 7e-3 is refused (there the slip overshoots
    every step, the friction force flips between -0.5 and 0.5 and the sphere rolls at
    0.71348 for 5/7 = 0.71429, in LAMMPS too), and at the limit it rolls at 5/7."""
    c = ContactModel(2000.0, 10.0, friction=0.5, gamma_t=1000.0)
    assert c.max_stable_dt(1.0) == pytest.approx(1.0 / 3500.0, rel=1e-15)
    assert ContactModel(2000.0, 10.0, friction=0.5).max_stable_dt(1.0) == pytest.approx(
        c.contact_time(0.5) / 10.0, rel=1e-15)         # the default gamma_t is not binding
    dt = c.max_stable_dt(1.0)
    s = ParticleSystem([[0.0, 0.0, 0.4995]], [0.5], [1.0], [[1.0, 0.0, 0.0]],
                       box=Box(z=Walls(lo=0.0)), contact=c, gravity=(0, 0, -1), dt=dt)
    s.step(int(8.0 / dt), "full-list", 1)
    assert s.velocities[0, 0] == pytest.approx(5.0 / 7.0, abs=1e-9)
    assert abs(s.forces[0, 0]) < 1e-9
    with pytest.raises(ValueError, match="stable limit"):
        ParticleSystem([[0.0, 0.0, 0.4995]], [0.5], [1.0], box=Box(z=Walls(lo=0.0)), contact=c,
                       dt=7e-3)


@pytest.mark.parametrize("args", [(2000.0, 0.0, 0.5), (2000.0, 50.0, 0.5, 0.0)])
def test_friction_without_a_tangential_dashpot_is_refused(args):
    """gran/hooke's tangential force is -m_eff gamma_t v_t capped at friction |F_n|: with
    gamma_t = 0 (the default gamma_n / 2 of gamma_n = 0) a sliding sphere would slide
    on and never spin, so friction without a tangential dashpot is refused."""
    with pytest.raises(ValueError, match="gamma_t = 0 .* no tangential force"):
        ContactModel(*args)


# --------------------------------------------------------------- the accuracy command

def test_accuracy_command_quick_run_and_plot_from_json(tmp_path, capsys):
    """``python -m dempar.bench accuracy --quick``: files, JSON content, plot from JSON only."""
    import json

    from dempar.bench import accuracy

    out = tmp_path / "acc"
    rc = accuracy.main(["accuracy", "--quick", "--no-lammps", "--determinism",
                        "--det-threads", "1,2", "--det-steps", "20", "--det-warmup", "20",
                        "--out", str(out), "--quiet"])
    assert rc == 0
    for name in ("accuracy.json", "accuracy.md", "accuracy_sweep.csv", "determinism.csv",
                 "accuracy_pareto.png", "accuracy_pareto.svg"):
        assert (out / name).stat().st_size > 0, name
    res = json.loads((out / "accuracy.json").read_text())
    assert res["schema"] == accuracy.SCHEMA
    pair = res["sweep"]["collisions"]["pair-damped"]
    # t_c/10 is above max_stable_dt (0.25/gamma_n = t_c/10.8): refused and listed as such
    limit = ParticleSystem([[0, 0, 0]], [0.5], [1.0], contact=DAMPED, dt=1e-6).max_stable_dt()
    t_c = DAMPED.contact_time(0.5)
    refused = res["sweep"]["refused"]["pair-damped"]
    assert refused == [f for f in (10, 25, 50, 100) if t_c / f > limit]
    assert [r["dt_frac"] for r in pair] == [f for f in (10, 25, 50, 100) if f not in refused]
    assert all(isinstance(r["pareto"], bool) for r in pair) and any(r["pareto"] for r in pair)
    # the command's numbers are the tests' numbers: worst restitution error at t_c/50
    # (4 phases here) below the 16-phase worst 5.3%
    assert 0.03 < next(r for r in pair if r["dt_frac"] == 50)["e_err_worst"] < 0.06
    # skin and method change nothing beyond round-off at the same dt
    for r in res["sweep"]["settle"]["rows"]:
        if r["knob"] in ("skin", "method"):
            assert r["rms_dev_same_dt"] < 1e-12
    det = res["determinism"]["methods"]
    assert set(det) == set(dempar.METHODS)
    assert det["full-list"]["across_threads"] and det["multicolour"]["across_threads"]
    # the figure is redrawn from the JSON alone
    alone = tmp_path / "alone"
    alone.mkdir()
    (alone / "accuracy.json").write_text((out / "accuracy.json").read_text())
    assert accuracy.main(["--plot", str(alone / "accuracy.json")]) == 0
    assert (alone / "accuracy_pareto.png").stat().st_size > 10_000
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        accuracy.main(["--help"])
    assert e.value.code == 0
    assert "--dt-fracs" in capsys.readouterr().out


def test_accuracy_quick_keeps_what_the_command_line_gives(monkeypatch, tmp_path):
    """--quick replaced --skins, --dt-fracs and --det-threads given beside it."""
    from dempar.bench import accuracy

    seen = []
    monkeypatch.setattr(accuracy, "run", lambda cfg, log: seen.append(cfg) or pytest.skip())
    with pytest.raises(pytest.skip.Exception):
        accuracy.main(["--quick", "--skins", "0.2", "--dt-fracs=20,40", "--det-threads", "3",
                       "--out", str(tmp_path / "a")])
    cfg = seen[0]
    assert cfg.skins == (0.2,) and cfg.dt_fracs == (20.0, 40.0) and cfg.det_threads == (3,)
    assert cfg.repeats == 1 and cfg.settle_nx == 5           # the rest is quick


@pytest.mark.parametrize("args, words", [
    (["--ref-frac", "inf"], "--ref-frac"),                   # ZeroDivisionError
    (["--ref-frac", "nan"], "--ref-frac"),
    (["--methods", ","], "none empty"),                      # ran with no methods
    (["--det-threads", "2000"], "up to 1024"),
    # a comparison of nothing must not read as "bitwise"
    (["--determinism", "--det-repeats", "1"], "--det-repeats must be >= 2"),
    (["--determinism", "--det-threads", "2"], "two thread counts or more"),
    (["--plot", "{bogus}"], "accuracy JSON"),                # exited 0, drew nothing
    (["--plot", "{empty}"], "no error-against-cost sweep"),
])
def test_accuracy_bad_values_are_one_line(tmp_path, capsys, args, words):
    """The accuracy command's bad arguments and files are refused in one line."""
    from dempar.bench import accuracy

    (tmp_path / "bogus.json").write_text("not json")
    (tmp_path / "empty.json").write_text("{}")
    args = [a.format(bogus=tmp_path / "bogus.json", empty=tmp_path / "empty.json") for a in args]
    with pytest.raises(SystemExit) as e:
        accuracy.main(args + ["--out", str(tmp_path / "o")])
    assert e.value.code == 2 and words in capsys.readouterr().err
