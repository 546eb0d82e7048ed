"""The closed-loop batch engine steps K points with the models' own code on numpy arrays: each
element equals its scalar run bit for bit (the scalar models equal the FMU binaries:
tests/test_pure_vs_binary.py), and the engine equals the FMU binaries point for point."""
from __future__ import annotations

import math
import random

import numpy as np
import pytest

from fmus.controller.model import Controller
from orchestrator.batch_stack import stack
from tests.conftest import c_form_or_skip

H = 1e-3


def _controllers(params):
    out = []
    for p in params:
        c = Controller()
        c.mode = 1
        for k, v in p.items():
            setattr(c, k, v)
        c.initialize(0.0)
        c._schedule = c.gait_schedule()
        out.append(c)
    return out


@pytest.mark.parametrize("path", ["numpy", "C form"])
def test_controller_pid_gait_on_arrays_equals_each_scalar_controller(path):
    from orchestrator import batch_kernels

    rng = random.Random(3)
    params = [dict(protrusion_time=pt, stance_time=st, p_ref_central_2=pc, kp_rear=kp, ki_front=ki, pid_tt=tt)
              for pt, st, pc, kp, ki, tt in ((1.6, 2.4, 20684.0, 4e-4, 8e-3, 0.05),
                                             (0.7345, 1.66, 18000.0, 5e-4, 0.0, 0.05),  # no integrator
                                             (0.3, 3.5, 22000.0, 4e-4, 8e-3, 0.02),
                                             (1.6, 2.4, 20684.0, 4e-4, 8e-3, 0.05))]
    scalars = _controllers(params)
    batch = stack(_controllers(params))
    assert isinstance(batch.protrusion_time, np.ndarray) and not isinstance(batch.kd_rear, np.ndarray)
    if path == "C form":  # as the batch engine steps it: _pid_gait's C form, one call a step
        batch._pid_gait_c = c_form_or_skip(batch_kernels.controller(), batch_kernels.controller_reason())
    meas = [[0.0, 0.0, 0.0] for _ in params]
    seen = set()
    for n in range(9000):
        t = n * H
        if n == 4000:  # a kp change between steps in two of the points (bumpless transfer)
            for c in scalars[:2]:
                c.kp_central = 7e-4
            batch.kp_central = np.array([7e-4, 7e-4, scalars[2].kp_central, scalars[3].kp_central])
        for j, c in enumerate(scalars):
            refs = (c.p_ref_rear, c.p_ref_central, c.p_ref_front)  # a plant that follows its reference
            meas[j] = [m + 0.004 * (r - m) + rng.gauss(0.0, 50.0) for m, r in zip(meas[j], refs)]
            c.p_rear_meas, c.p_central_meas, c.p_front_meas = meas[j]
            c.step(t, H)
        batch.p_rear_meas, batch.p_central_meas, batch.p_front_meas = (np.array([m[a] for m in meas]) for a in range(3))
        batch.step(t, H)
        for name in ("duty_rear", "duty_central", "duty_front", "p_ref_rear", "p_ref_central", "p_ref_front",
                     "gait_phase", "stride_count"):
            got = np.broadcast_to(getattr(batch, name), (len(params),))
            want = [getattr(c, name) for c in scalars]
            assert got.tolist() == want, (n, name, got.tolist(), want)
        if n % 997 == 0:
            seen.update(c.duty_central for c in scalars if 0.0 < c.duty_central < 1.0)
    assert len(seen) > 10 and len({c.stride_count for c in scalars}) > 1


def _closed_loop_group(fmu_dir, stop_time=0.4):
    """run_closed_loop_group on four paper-experiment points that differ in their gaits and gains."""
    from fmus.common.vartable import PSI
    from orchestrator.batch import _params, run_closed_loop_group
    from orchestrator.scenario import load_scenario
    from tests.conftest import SCENARIOS

    sc = load_scenario(SCENARIOS / "paper_experiment.toml", {"simulation.stop_time": stop_time}, fmu_dir)
    params = []
    for pt, st, pc, kp in ((1.6, 2.4, 3.0, None), (0.1, 0.15, 2.6, 9e-4), (0.2, 0.12, 3.2, None), (0.15, 0.3, 3.0, 2e-4)):
        p = {c: dict(_params(sc, c)) for c in ("controller", "pneumatics", "worm_dynamics")}
        p["controller"].update(protrusion_time=pt, stance_time=st, p_ref_central_2=pc * PSI, p_ref_central_3=pc * PSI)
        if kp is not None:
            p["controller"].update(kp_central=kp, ki_front=0.0)
        params.append(p)
    finals = ["worm_dynamics.x1", "pneumatics.p_central", "controller.duty_central", "controller.duty_front",
              "controller.gait_phase", "controller.stride_count"]
    out = run_closed_loop_group(params, finals, sc.step_size, sc.n_steps, sc.start_time)
    return sc.n_steps, {f: [float(v).hex() for v in out[f]] for f in finals}


def test_the_batch_steps_the_controller_through_the_c_form_of_pid_gait(fmu_dir, monkeypatch):
    """One call of _pid_gait's C form a step, and the very values of the numpy path (which equals the
    FMU binaries: the tests above); a kernel off by one ulp in one duty of one point is seen."""
    from orchestrator import batch_kernels

    kernel = c_form_or_skip(batch_kernels.controller(), batch_kernels.controller_reason())
    monkeypatch.setenv("WORM_BATCH_C", "0")
    assert batch_kernels.controller() is None and batch_kernels.controller_path() == "numpy: WORM_BATCH_C=0"
    _, numpy_path = _closed_loop_group(fmu_dir)
    monkeypatch.delenv("WORM_BATCH_C")
    calls = []

    def spy(*args):
        calls.append(len(args))
        return kernel(*args)

    monkeypatch.setattr(batch_kernels, "controller", lambda: spy)
    n_steps, c_path = _closed_loop_group(fmu_dir)
    assert calls == [len(kernel.params)] * n_steps
    assert c_path == numpy_path
    assert len(set(c_path["controller.gait_phase"])) > 1 and len(set(c_path["controller.duty_central"])) > 2

    def broken(*args):
        out = kernel(*args)
        out[13][1] = np.nextafter(out[13][1], 2.0)  # the central duty of point 1
        return out

    monkeypatch.setattr(batch_kernels, "controller", lambda: broken)
    assert _closed_loop_group(fmu_dir)[1] != numpy_path


def test_without_a_compiler_the_batch_controller_steps_in_numpy_and_says_why(monkeypatch):
    from fmus.common import c_form
    from orchestrator import batch_kernels

    monkeypatch.delenv(batch_kernels.ENV, raising=False)
    monkeypatch.setattr(batch_kernels, "_controller", None)
    monkeypatch.setattr(c_form, "compile", lambda *a, **k: None)
    monkeypatch.setattr(c_form, "reason", lambda: "no C compiler found (cc/gcc)")
    assert batch_kernels.controller() is None and batch_kernels.controller_reason() == "no C compiler found (cc/gcc)"
    assert batch_kernels.controller_path() == "numpy: no C compiler found (cc/gcc)"


def _bodies(n, **params):
    from fmus.worm_dynamics.model import WormDynamics

    out = []
    for _ in range(n):
        b = WormDynamics()
        for k, v in params.items():
            setattr(b, k, v)
        b.initialize(0.0)
        out.append(b)
    return out


def _body_kernel(path):
    """The coulomb body step's kernels of the batch for ``path``: (its C form, or None: numpy; the C
    form of its event steps, or None: the scalar loop)."""
    from orchestrator import batch_kernels

    if path == "numpy":
        return None, None
    kernel = c_form_or_skip(batch_kernels.body(), batch_kernels.body_reason())
    if path == "C form":
        return kernel, None
    return kernel, c_form_or_skip(batch_kernels.body_events(), batch_kernels.body_events_reason())


@pytest.mark.parametrize("path", ["C forms with the event steps", "C form", "numpy"])
def test_coulomb_body_on_arrays_equals_each_scalar_body_through_stick_slip_and_a_surface_map(path):
    from orchestrator.batch_events import body_step_coulomb

    kernel, events_kernel = _body_kernel(path)

    params = dict(m1=0.18, m2=0.18, k=452.0, c=5.0, friction_model=0, surface_boundary=-0.004,
                  surface_scale_0=1.0, surface_scale_1=0.4)
    amp, freq, lag = [14.0, 9.0, 14.0, 3.0, 12.0], [0.25, 0.4, 0.31, 0.5, 0.25], [0.3, 0.1, 0.45, 0.2, 0.0]
    scalars = _bodies(len(amp), **params)
    batch = stack(_bodies(len(amp), **params))
    twins = _bodies(len(amp), **params)  # the per-element fallback's own scalar objects
    fallbacks = 0
    for n in range(6000):
        t = n * H
        fa = np.array([a * (1.0 + math.sin(2.0 * math.pi * f * t)) / 2.0 for a, f in zip(amp, freq)])
        mu1 = np.where([math.sin(2.0 * math.pi * f * t) > 0.0 for f in freq], 1.0, 0.1)
        mu2 = np.where([math.sin(2.0 * math.pi * f * (t - d)) < 0.0 for f, d in zip(freq, lag)], 1.0, 0.1)
        for j, b in enumerate(scalars):
            b.f_a, b.mu1, b.mu2 = float(fa[j]), float(mu1[j]), float(mu2[j])
            b.step(t, H)
        batch.f_a, batch.mu1, batch.mu2 = fa, mu1, mu2
        fallbacks += body_step_coulomb(batch, twins, t, H, kernel, events_kernel)
        for name in ("x1", "v1", "x2", "v2", "f1", "f2", "stuck1", "stuck2", "x_cm", "elongation"):
            got = np.broadcast_to(getattr(batch, name), (len(amp),)).tolist()
            assert got == [getattr(b, name) for b in scalars], (n, name)
    if events_kernel is None:
        assert 0 < fallbacks < 6000 * len(amp) // 20  # events happen, and are rare
    else:
        assert fallbacks == 0  # the event steps' C form spells out every one of these
    assert len({b.x1 for b in scalars}) == len(amp) and min(b.x1 for b in scalars) < -0.004  # crosses the boundary
    assert sum(b.stuck1 for b in scalars) > 0 and sum(b.events for b in scalars) > 50


@pytest.mark.parametrize("path", ["C forms with the event steps", "C form", "numpy"])
def test_coulomb_body_steps_long_enough_to_look_inside_go_to_the_scalar_event_loop(path):
    """omega h > 0.2 (here ~1.8): ``_coulomb_pair`` flags every point, and each takes the scalar step
    (the event steps' C form too leaves them to it)."""
    from orchestrator.batch_events import body_step_coulomb

    kernel, events_kernel = _body_kernel(path)
    h, fa = 0.02, [19.0, 5.0, 0.0]
    scalars, twins = _bodies(3, friction_model=0), _bodies(3, friction_model=0)
    batch = stack(_bodies(3, friction_model=0))
    for n in range(60):
        mu1 = [1.0 if (n // 10 + j) % 2 else 0.1 for j in range(3)]
        for j, b in enumerate(scalars):
            b.f_a, b.mu1, b.mu2 = fa[j], mu1[j], 1.1 - mu1[j]
            b.step(n * h, h)
        batch.f_a, batch.mu1, batch.mu2 = np.array(fa), np.array(mu1), 1.1 - np.array(mu1)
        assert body_step_coulomb(batch, twins, n * h, h, kernel, events_kernel) == 3
        for name in ("x1", "v1", "x2", "v2", "f1", "f2", "stuck1", "stuck2", "x_cm", "elongation"):
            assert np.broadcast_to(getattr(batch, name), (3,)).tolist() == [getattr(b, name) for b in scalars], (n, name)
    assert len({b.x1 for b in scalars}) == 3


def _closed_loop_sweep(tmp_path, extra="", stop_time=1.0, pwm="averaged"):
    from tests.conftest import SCENARIOS

    sc = tmp_path / "gait.toml"
    sc.write_text(f'''extends = "{SCENARIOS / 'paper_experiment.toml'}"
[simulation]
stop_time = {stop_time}
[components.pneumatics.parameters]
pwm_mode = "{pwm}"
{extra}
[sweep]
kind = "list"
[sweep.parameters]
"controller.protrusion_time" = [1.6, 0.35, 0.5, 0.25]
"controller.stance_time" = [2.4, 0.5, 0.45, 0.6]
"controller.p_ref_central_2,controller.p_ref_central_3" = ["3 psi", "2.6 psi", "3.2 psi", "3 psi"]
[sweep.outputs]
final = ["worm_dynamics.x1", "worm_dynamics.x2", "worm_dynamics.v1", "worm_dynamics.stuck2", "pneumatics.p_central",
         "pneumatics.p_front_meas", "pneumatics.mu1", "controller.duty_central", "controller.gait_phase"]
''')
    return sc


FINALS = ("worm_dynamics.x1", "worm_dynamics.x2", "worm_dynamics.v1", "worm_dynamics.stuck2", "pneumatics.p_central",
          "pneumatics.p_front_meas", "pneumatics.mu1", "controller.duty_central", "controller.gait_phase")


SURFACE = '[components.worm_dynamics.parameters]\nsurface_boundary = 0.002\nsurface_scale_1 = 0.5\n'


@pytest.mark.parametrize("pwm,body", [("averaged", ""), ("averaged", SURFACE), ("resolved", SURFACE)])
def test_closed_loop_batch_sweep_equals_the_fmu_binaries_point_for_point(fmu_dir, tmp_path, pwm, body, monkeypatch):
    from orchestrator.batch import eligible, run_batch
    from orchestrator.scenario import load_scenario
    from orchestrator.sweep import run_sweep
    from tests.helpers import sweep_rows

    sc = _closed_loop_sweep(tmp_path, body, pwm=pwm)
    assert eligible(load_scenario(sc, fmu_dir=fmu_dir)) == ""
    fmu = sweep_rows(run_sweep(sc, tmp_path / "fmu", workers=2, fmu_dir=fmu_dir, batch=False))
    batch = sweep_rows(run_sweep(sc, tmp_path / "batch", workers=1, fmu_dir=fmu_dir, batch=True))
    assert len(fmu) == len(batch) == 4
    for i in fmu:
        for col in FINALS:
            assert batch[i][col] == fmu[i][col], (i, col)  # the same bits, as repr() writes them
    assert len({fmu[i]["controller.gait_phase"] for i in fmu}) > 1  # the points are in different phases
    # and run_batch itself, in this process (the sweep ran it in a worker): the same numbers
    pts = [{"controller.protrusion_time": 0.35, "controller.stance_time": 0.5,
            "controller.p_ref_central_2": "2.6 psi", "controller.p_ref_central_3": "2.6 psi"}]
    got = run_batch(sc, pts, list(FINALS), None, fmu_dir)[0]
    assert {c: repr(got[c]) for c in FINALS} == {c: fmu[1][c] for c in FINALS}
    # the sensor noise of all four points in arrays (StackedRandom's vectorised gauss, which the
    # engine takes from MIN_K points on): the same bits as the FMUs' own generators
    import orchestrator.batch_stack as bs

    calls = []
    real = bs._pairs_c
    monkeypatch.setattr(bs, "MIN_K", 1)
    monkeypatch.setattr(bs, "_pairs_c", lambda gens: calls.append(len(gens)) or real(gens))
    pts = [{"controller.protrusion_time": pt, "controller.stance_time": st, "controller.p_ref_central_2": pc,
            "controller.p_ref_central_3": pc}
           for pt, st, pc in zip((1.6, 0.35, 0.5, 0.25), (2.4, 0.5, 0.45, 0.6), ("3 psi", "2.6 psi", "3.2 psi", "3 psi"))]
    got = run_batch(sc, pts, list(FINALS), None, fmu_dir)
    assert calls.count(4) > 1000, calls[:9]  # the vectorised form, all four in step (after its probe)
    for i, row in enumerate(got):
        assert {c: repr(row[c]) for c in FINALS} == {c: fmu[i][c] for c in FINALS}, i


def test_closed_loop_batch_steps_the_body_through_its_c_form_once_a_step(fmu_dir, tmp_path, monkeypatch):
    """The batch takes the C form of ``_coulomb_pair`` and that of its event steps (spies count their
    calls), and its points still equal the FMU binaries; with WORM_BATCH_C=0 it takes none."""
    from orchestrator import batch_kernels
    from orchestrator.batch import run_batch
    from orchestrator.sweep import run_sweep
    from tests.helpers import sweep_rows

    kernel, events_kernel = _body_kernel("C forms with the event steps")
    calls, event_points = [], []

    def spy(*args):
        calls.append(len(args))
        return kernel(*args)

    def events_spy(*args):
        event_points.append(len(args[0]))
        return events_kernel(*args)

    monkeypatch.setattr(batch_kernels, "body", lambda: spy)
    monkeypatch.setattr(batch_kernels, "body_events", lambda: events_spy)
    sc = _closed_loop_sweep(tmp_path, SURFACE, stop_time=1.0)
    fmu = sweep_rows(run_sweep(sc, tmp_path / "fmu", workers=1, fmu_dir=fmu_dir, batch=False))
    pts = [{"controller.protrusion_time": pt, "controller.stance_time": st,
            "controller.p_ref_central_2": pc, "controller.p_ref_central_3": pc}
           for pt, st, pc in ((1.6, 2.4, "3 psi"), (0.35, 0.5, "2.6 psi"), (0.5, 0.45, "3.2 psi"), (0.25, 0.6, "3 psi"))]
    got = run_batch(sc, pts, list(FINALS), None, fmu_dir)
    assert len(calls) == 1000 and set(calls) == {18 + 4 * 28}  # one call a step, every argument
    assert 0 < len(event_points) < 1000  # the steps with events (of the points that have one)
    for i, row in enumerate(got):
        assert {c: repr(row[c]) for c in FINALS} == {c: fmu[i][c] for c in FINALS}, i
    monkeypatch.undo()
    monkeypatch.setenv(batch_kernels.ENV, "0")
    assert batch_kernels.body() is None and batch_kernels.body_path() == "numpy: WORM_BATCH_C=0"
    assert batch_kernels.body_events() is None


def test_eligible_says_what_is_covered_and_refuses_the_rest_with_the_reason(fmu_dir, tmp_path):
    from orchestrator.batch import eligible
    from orchestrator.scenario import load_scenario
    from tests.conftest import SCENARIOS

    exp = SCENARIOS / "paper_experiment.toml"
    avg = {"pneumatics.pwm_mode": "averaged"}
    assert eligible(load_scenario(exp, avg, fmu_dir)) == ""
    assert eligible(load_scenario(exp, dict(avg, **{"worm_dynamics.friction_model": "paper"}), fmu_dir)) == ""
    assert eligible(load_scenario(exp, None, fmu_dir)) == ""  # resolved PWM, as shipped
    assert "pid_gait" in eligible(load_scenario(exp, dict(avg, **{"controller.mode": "feedforward"}), fmu_dir))
    assert "Gauss-Seidel" in eligible(load_scenario(exp, dict(avg, **{"simulation.algorithm": "jacobi"}), fmu_dir))
    assert "vary pneumatics.pwm_mode" in eligible(load_scenario(exp, avg, fmu_dir), ["pneumatics.pwm_mode"])
    assert "simulation.stop_time" in eligible(load_scenario(exp, avg, fmu_dir), ["simulation.stop_time"])
    assert "one plant" in eligible(load_scenario(exp, avg, fmu_dir), ["controller.kp_rear,pneumatics.valve_C_supply"])
    assert eligible(load_scenario(exp, avg, fmu_dir), ["controller.kp_rear", "controller.stance_time"]) == ""


def test_cli_sweep_uses_the_batch_engine_by_default_and_says_so(fmu_dir, tmp_path, capsys):
    import json

    from orchestrator.cli import main

    sc = _closed_loop_sweep(tmp_path, stop_time=0.05)
    assert main(["sweep", str(sc), "--out", str(tmp_path / "a"), "--workers", "1", "--fmu-dir", str(fmu_dir)]) == 0
    assert "sweep: batch engine" in capsys.readouterr().err
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["engine"] == "batch"
    assert main(["sweep", str(sc), "--out", str(tmp_path / "b"), "--workers", "1", "--no-batch",
                 "--fmu-dir", str(fmu_dir)]) == 0
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["engine"] == "fmu"
    jacobi = _closed_loop_sweep(tmp_path, stop_time=0.05).read_text().replace(
        '[simulation]\n', '[simulation]\nalgorithm = "jacobi"\n')
    (tmp_path / "j.toml").write_text(jacobi)
    assert main(["sweep", str(tmp_path / "j.toml"), "--out", str(tmp_path / "c"), "--workers", "1",
                 "--fmu-dir", str(fmu_dir)]) == 0
    assert "sweep: FMUs (not the batch engine: the batch engine runs Gauss-Seidel" in capsys.readouterr().err
    assert main(["sweep", str(tmp_path / "j.toml"), "--out", str(tmp_path / "d"), "--batch",
                 "--fmu-dir", str(fmu_dir)]) == 2


def test_elementwise_rounding_and_transcendentals_on_arrays_equal_pythons(monkeypatch):
    import fmus.common.elementwise as ew

    rng = random.Random(5)
    xs = [rng.uniform(-80.0, 80.0) for _ in range(3000)]
    xs += [(n + 0.5) * 1e-9 for n in range(-500, 500)]  # near halves of the 9th decimal: Python decides
    xs += [n * 1e-3 * 0.25 for n in range(4000)]  # times on a 1 ms grid over stride periods
    got = ew.round9(np.array(xs)).tolist()
    assert got == [round(x, 9) for x in xs]
    ps = np.array([rng.uniform(1e4, 3e5) for _ in range(500)])
    for forced in (None, False):  # numpy's kernels where they are the C library's, and the mapped fallback
        if forced is not None:
            monkeypatch.setattr(ew, "_exact_libm", forced)
        e = 0.2857142857142857
        assert ew.power(ps / 101325.0, e).tolist() == [(p / 101325.0) ** e for p in ps]
        assert ew.exp(-ps / 1e5).tolist() == [math.exp(-p / 1e5) for p in ps]
        assert ew.log(ps).tolist() == [math.log(p) for p in ps]
        assert ew.expm1(-1e-3 / ps).tolist() == [math.expm1(-1e-3 / p) for p in ps]
        assert ew.sin(ps).tolist() == [math.sin(p) for p in ps]
        assert ew.cos(ps).tolist() == [math.cos(p) for p in ps]


def test_the_two_mass_zoh_rows_of_coulomb_pair_are_the_fmus_advance_bit_for_bit():
    """``_pair_segment`` writes the four rows of ``x+ = Ad x + Bd u`` out for its C form; they are the
    FMU's unrolled map (``_advance_function``, left to right) on any values, signed zeros included,
    in its float form, its numpy form and its C form."""
    from fmus.common import c_form
    from fmus.worm_dynamics import model

    rng = random.Random(11)
    pool = [0.0, -0.0, 1.0, -1.0, 1e-300, 3e300]

    def value():
        return rng.choice(pool) if rng.random() < 0.3 else rng.uniform(-2.0, 2.0) * 10.0 ** rng.randint(-8, 3)

    advance = model._advance_function(4, 4, 3)
    cases = []
    for _ in range(400):
        ad = [[value() for _ in range(4)] for _ in range(4)]
        bd = [[value() for _ in range(3)] for _ in range(4)]
        x, u = [value() for _ in range(4)], [value() for _ in range(3)]
        cases.append((ad, bd, x, u, advance((ad, bd), x, u)))

    def args(ad, bd, x, u):  # state, f_a, k, c, m1, m2, h, omega, l1, l2, s1, st1, u1, s2, st2, u2, a.., b..
        return (*x, u[0], 452.0, 5.0, 0.18, 0.18, 1e-3, 90.0, 1.0, 1.0, 1.0, False, u[1], 1.0, False, u[2],
                *sum(ad, []), *sum(bd, []))

    kernel = c_form.compile(model._pair_segment)
    columns = [np.array(col) for col in zip(*(args(*c[:4]) for c in cases))]
    for name, got in (("float form", [model._pair_segment(*args(*c[:4]))[:4] for c in cases]),
                      ("numpy", list(zip(*_quiet(model._pair_segment, columns)[:4]))),
                      ("C form", list(zip(*kernel(*columns)[:4])) if kernel is not None else None)):
        if got is None:
            continue
        for (*_, want), g in zip(cases, got):
            assert [float(v).hex() for v in g] == [float(v).hex() for v in want], name


def _quiet(fn, columns):
    with np.errstate(all="ignore"):  # the huge values overflow to inf, as in the float form
        return fn(*columns)
