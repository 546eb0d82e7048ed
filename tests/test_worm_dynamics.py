"""Section III physics: checks against independent references (analytic, conservation, scipy, the paper)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from fmus.common.linalg import expm, zoh
from fmus.controller.model import Controller
from fmus.worm_dynamics.model import COULOMB, PAPER, WormDynamics
from orchestrator import run_scenario
from tests.conftest import SCENARIOS


def body(**kw):
    w = WormDynamics()
    for k, v in kw.items():
        setattr(w, k, v)
    w.initialize()
    return w


def test_expm_and_zoh_match_scipy():
    rng = np.random.default_rng(1)
    for scale in (1e-3, 0.3, 5.0, 80.0):
        a = rng.normal(size=(5, 5)) * scale
        ref = scipy.linalg.expm(a)
        assert np.allclose(expm(a.tolist()), ref, rtol=1e-10, atol=1e-13 * np.abs(ref).max())
    w = body(c=0.7)
    a, b = w.matrices()
    ad, bd = zoh(a, b, 1e-3)
    aug = np.zeros((7, 7))
    aug[:4, :4], aug[:4, 4:] = a, b
    e = scipy.linalg.expm(aug * 1e-3)
    assert np.allclose(ad, e[:4, :4], rtol=0, atol=1e-15)
    assert np.allclose(bd, e[:4, 4:], rtol=0, atol=1e-15)


def test_free_oscillation_matches_the_analytic_solution():
    """No friction, c = 0, x2 released 1 cm from rest: the relative mode oscillates at sqrt(k (1/m1 + 1/m2))."""
    m1, m2, k = 0.2, 0.3, 200.0
    w = body(m1=m1, m2=m2, k=k, x2_start=0.01, mu1=0.0, mu2=0.0)
    w_n = math.sqrt(k * (1 / m1 + 1 / m2))
    h = 1e-3
    err = 0.0
    for n in range(1, 3001):
        w.step((n - 1) * h, h)
        t = n * h
        rel = 0.01 * math.cos(w_n * t)
        cm = m2 * 0.01 / (m1 + m2)
        x1 = cm - m2 / (m1 + m2) * rel
        x2 = cm + m1 / (m1 + m2) * rel
        err = max(err, abs(w.x1 - x1), abs(w.x2 - x2))
    assert err < 1e-12


def test_damped_forced_response_matches_an_ode_solver():
    """c > 0, constant f_a, no friction: the ZOH map is exact for held inputs; compare with RK45 at tight tolerance."""
    w = body(c=0.8, mu1=0.0, mu2=0.0)
    w.f_a = 3.0
    a, b = (np.array(m) for m in w.matrices())
    sol = solve_ivp(lambda t, x: a @ x + b @ [3.0, 0.0, 0.0], (0, 2.0), [0, 0, 0, 0], rtol=1e-12, atol=1e-14,
                    dense_output=True)
    for n in range(2000):
        w.step(n * 1e-3, 1e-3)
    assert np.allclose([w.x1, w.v1, w.x2, w.v2], sol.sol(2.0), atol=1e-10)


@pytest.mark.parametrize("h", [0.5e-3, 2e-3])
def test_other_step_sizes_agree_with_a_fine_reference(h):
    """Coulomb stick-slip with a held sinusoid: the result converges with the step of the input hold only."""
    def run(step, T=4.0):
        w = body(m1=0.2, m2=0.2, friction_model=COULOMB)
        c = Controller()
        c.initialize()
        for n in range(int(round(T / step))):
            t = n * step
            w.f_a, w.mu1, w.mu2 = c.feedforward(t)
            w.step(t, step)
        return w.x1
    fine = run(0.05e-3)
    assert run(h) == pytest.approx(fine, rel=0.01 if h > 1e-3 else 0.005)


def test_stuck_mass_stays_exactly_still_below_the_friction_limit_and_slides_above():
    """Both masses at rest, f_a ramps up: m1 (limit mu1 m1 g = 1.962 N) must stay exactly still while
    f_a <= 1.962 N and slide in the first step after; m2 (limit 3.924 N) stays put throughout."""
    w = body(friction_model=COULOMB, mu1=1.0, mu2=2.0)
    limit = 1.0 * 0.2 * 9.81
    h, rate = 1e-3, 0.5  # N/s
    first = math.ceil(limit / (rate * h) + 1e-9)  # first step whose held f_a exceeds the limit
    for n in range(first + 50):
        w.f_a = rate * n * h
        w.step(n * h, h)
        if n < first:
            assert w.x1 == 0.0 and w.v1 == 0.0 and w.stuck1 == 1, n
        else:
            assert w.x1 < 0.0 and w.v1 < 0.0 and w.stuck1 == 0, n
        assert w.x2 == 0.0 and w.v2 == 0.0 and w.stuck2 == 1
    assert w.f2 == pytest.approx(w.k * (w.x1 - w.x2) + w.f_a, rel=1e-12)  # static friction holds m2


def test_paper_loop_chatters_and_coulomb_does_not():
    """A mass that should stick: the literal Fig. 3 loop gives a sawtooth velocity with many sign changes."""
    def sign_changes(model):
        w = body(friction_model=model, mu1=1.0, mu2=0.1)
        w.f_a = 1.0  # 1 N < mu1 m1 g: m1 should not move
        v = []
        for n in range(1000):
            w.step(n * 1e-3, 1e-3)
            v.append(w.v1)
        s = np.sign(np.array(v))
        return int(np.count_nonzero(s[1:] * s[:-1] < 0)), max(abs(x) for x in v)
    changes_paper, vmax_paper = sign_changes(PAPER)
    changes_coulomb, vmax_coulomb = sign_changes(COULOMB)
    assert changes_paper > 100  # per second
    assert vmax_paper > 1e-3
    assert changes_coulomb == 0 and vmax_coulomb == 0.0


def _ff_speed(model, h, T=20.0, amplitude=19.0):
    w = body(friction_model=model)
    c = Controller()
    c.ff_bias = c.ff_amplitude = amplitude
    c.initialize()
    for n in range(int(round(T / h))):
        t = n * h
        w.f_a, w.mu1, w.mu2 = c.feedforward(t)
        w.step(t, h)
    return w.x1 / T


def test_paper_loop_is_slower_than_stick_slip_and_converges_as_the_step_shrinks():
    coulomb = _ff_speed(COULOMB, 1e-3)
    gaps = [(coulomb - _ff_speed(PAPER, h)) / coulomb for h in (1e-3, 0.25e-3)]
    assert 0.01 < gaps[0] < 0.05  # ~2.5 % slower at 1 kHz
    assert abs(gaps[1]) < 0.5 * gaps[0]


@pytest.mark.parametrize("kind", ["sine", "square", "random"])
def test_centre_of_mass_is_fixed_without_friction_through_the_fmus(fmu_dir, tmp_path, kind):
    """Section III-A: without friction the centre of mass never moves (< 1e-9 m over 60 s)."""
    over = {"controller.mu_low": 0.0, "controller.mu_high": 0.0, "worm_dynamics.k": 200.0}
    if kind == "square":
        over.update({"controller.ff_frequency": 0.0, "controller.ff_bias": 0.0, "controller.ff_amplitude": 0.0})
    factory = None
    if kind == "random":
        from tests.helpers import RandomForce

        factory = RandomForce.factory(seed=3)
    if kind == "square":
        from tests.helpers import SquareForce

        factory = SquareForce.factory(amplitude=15.0, frequency=1.3)
    res = run_scenario(SCENARIOS / "fig4a.toml", tmp_path, overrides=over, fmu_dir=fmu_dir, plots=False,
                       factory=factory, write_csv=False)
    xcm = res["worm_dynamics.x_cm"]
    assert np.max(np.abs(xcm)) < 1e-9
    assert np.max(np.abs(res["worm_dynamics.x1"])) > 1e-3  # the body did move


def test_fmu_through_its_binary_is_bit_identical_to_the_pure_model(fmu_dir, tmp_path):
    res = run_scenario(SCENARIOS / "fig4a.toml", tmp_path, overrides={"simulation.stop_time": 5.0},
                       fmu_dir=fmu_dir, plots=False)
    w = body(friction_model=PAPER)
    c = Controller()
    c.initialize()
    x1 = [w.x1]
    v2 = [w.v2]
    for n in range(5000):
        t = n * 1e-3
        c.step(t, 1e-3)
        w.f_a, w.mu1, w.mu2 = c.f_a, c.mu1, c.mu2
        w.step(t, 1e-3)
        x1.append(w.x1)
        v2.append(w.v2)
    assert np.array_equal(res["worm_dynamics.x1"], np.array(x1))
    assert np.array_equal(res["worm_dynamics.v2"], np.array(v2))


def test_fig4a_speed_reproduces_the_calibration_of_the_amplitude(fmu_dir, tmp_path):
    """CALIBRATED, not a validation: the paper gives no amplitude of f_a, and A = 19 N is the value
    fitted so that Fig. 4a's gait gives the paper's 10.52 cm/s.  This checks that the calibration
    still holds (the scenario's A reproduces its target within 2 %), nothing more."""
    res = run_scenario(SCENARIOS / "fig4a.toml", tmp_path, fmu_dir=fmu_dir)
    a = res.summary["analysis"]
    assert a["average_speed_cm_s"] == pytest.approx(10.52, rel=0.02)  # calibration target (Fig. 4a)
    assert (tmp_path / "fig4a.png").exists() and (tmp_path / "results.csv").exists()
    header = (tmp_path / "results.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "time" and "worm_dynamics.x1" in header


def test_fig4c_direction_reverses_with_phi(fmu_dir, tmp_path):
    from orchestrator.sweep import run_sweep

    over = {"simulation.stop_time": 20.0}
    table = run_sweep(SCENARIOS / "fig4c.toml", tmp_path, workers=2, overrides=over, fmu_dir=fmu_dir)
    import json

    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["failed"] == 0 and s["points"] == 50
    for g in s["groups"].values():
        assert g["direction_reversal"]
    assert (tmp_path / "fig4c.png").exists() and table.exists()


def test_controllability_ranks_match_the_paper():
    from orchestrator.controllability import analyze

    for m1, m2, c in ((0.2, 0.2, 0.0), (0.1, 0.3, 1.5)):
        r = analyze(m1, m2, 200.0, c)
        assert (r["rank_C0"], r["rank_C1"]) == (2, 4)
        assert r["chi_residual"] < 1e-9 and r["cm_of_reachable"] < 1e-9


@pytest.mark.parametrize("start", [dict(x2_start=0.02), dict(v1_start=0.3),
                                   dict(f_a=0.25, v2_start=-0.4, mu1=0.05)])
def test_coulomb_events_do_not_depend_on_the_step(start):
    """Constant inputs: stick-slip solved inside the step gives the same state for 1, 10 and 50 ms steps
    (events inside long steps are found: velocities that cross zero and come back, exact roots)."""
    def run(h, T=1.0):
        w = body(friction_model=COULOMB, **start)
        for n in range(int(round(T / h))):
            w.step(n * h, h)
        return [w.x1, w.v1, w.x2, w.v2]
    ref = run(1e-3)
    for h in (1e-2, 5e-2):
        assert run(h) == pytest.approx(ref, abs=1e-12)


def test_initial_contact_outputs_account_for_the_spring_preload():
    w = body(friction_model=COULOMB, x2_start=0.02)  # the spring pushes with 4 N against 0.196 N of grip
    assert (w.stuck1, w.stuck2) == (0, 0)
    assert w.f1 == pytest.approx(0.2 * 9.81 * 0.1) and w.f2 == pytest.approx(-0.2 * 9.81 * 0.1)
    w = body(friction_model=COULOMB)
    assert (w.stuck1, w.stuck2, w.f1, w.f2) == (1, 1, 0.0, 0.0)


# ------------------------------------------------------------------ outputs and small laws (mutation run)
@pytest.mark.parametrize("model", [PAPER, COULOMB])
def test_centre_of_mass_and_elongation_outputs_follow_their_definitions(model):
    w = body(friction_model=model, m1=0.13, m2=0.31, mu1=0.2, mu2=0.05, f_a=3.0)
    for n in range(300):
        w.f_a = 3.0 * math.sin(7.0 * n * 1e-3)
        w.step(n * 1e-3, 1e-3)
        assert w.x_cm == pytest.approx((0.13 * w.x1 + 0.31 * w.x2) / 0.44, rel=1e-12, abs=1e-18)
        assert w.elongation == pytest.approx(w.x2 - w.x1, rel=1e-12, abs=1e-18)
    assert w.x1 != 0.0 and w.x2 != 0.0


def test_friction_limits_follow_the_surface_under_each_mass():
    """mu_i m_i g times the factor of the surface under mass i (m2 sits body_length ahead of m1)."""
    w = body(surface_boundary=0.05, surface_scale_0=0.5, surface_scale_1=2.0, mu1=0.3, mu2=0.4,
             m1=0.1, m2=0.2, body_length=0.08)
    g = w.g
    assert w.friction_limits() == pytest.approx((0.3 * 0.1 * g * 0.5, 0.4 * 0.2 * g * 2.0), rel=1e-14)
    w.x1 = 0.06  # m1 past the boundary too
    assert w.friction_limits()[0] == pytest.approx(0.3 * 0.1 * g * 2.0, rel=1e-14)
    w.x2 = -0.04  # m2 back behind it (0.08 - 0.04 < 0.05)
    assert w.friction_limits()[1] == pytest.approx(0.4 * 0.2 * g * 0.5, rel=1e-14)


def test_paper_loop_initial_outputs_are_kinetic_friction_of_the_start_velocities():
    w = body(friction_model=PAPER, v1_start=-0.2, v2_start=0.3, mu1=0.5, mu2=0.25, m1=0.1, m2=0.2)
    assert (w.f1, w.f2) == pytest.approx((-0.5 * 0.1 * w.g, 0.25 * 0.2 * w.g), rel=1e-14)
    assert (w.stuck1, w.stuck2) == (0, 0)


@pytest.mark.parametrize("horizon", [1e-3, 2e-2, 0.1])  # the Taylor series and, past norm1(A) h = 8, the nodes
def test_one_row_of_the_exact_solution_is_that_row_of_the_whole_bit_for_bit(horizon):
    """The event solver finds a mass's stop from its velocity alone (``evaluate.row``); that must be
    the very number the whole state's evaluation gives, or the FMU's events would move."""
    import random

    body = WormDynamics()
    body.friction_model = COULOMB
    body.initialize(0.0)
    rng = random.Random(3)
    for pattern in range(4):
        a, b = body._mode(pattern)
        x = [rng.uniform(-1e-2, 1e-2), rng.uniform(-0.1, 0.1), rng.uniform(-1e-2, 1e-2), rng.uniform(-0.1, 0.1)]
        u = (rng.uniform(-3, 3), rng.uniform(-1, 1), rng.uniform(-1, 1))
        evaluate = body._solution(a, b, x, u, horizon, pattern)
        for j in range(41):
            tau = horizon * j / 40 * (1.0 - 1e-3 * rng.random())
            whole = evaluate(tau)
            for r in range(4):
                assert evaluate.row(tau, r).hex() == whole[r].hex(), (pattern, tau, r)
