"""``worm-cosim optimize`` and the standard locomotion metrics it optimises."""
from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys

import time
from pathlib import Path

import numpy as np
import pytest

import orchestrator.optimize as optimize
import orchestrator.sweep as sweep
from orchestrator import ScenarioError
from orchestrator.analysis import metrics
from orchestrator.cli import main
from orchestrator.optimize import run_optimize
from orchestrator.recorder import Result
from tests.conftest import ROOT, SCENARIOS

BIAS, AMP, F = 19.0, 19.0, 1.0
# the last row holds f_a computed at t = 1 - h (a row at t_{n+1} holds the output computed at t_n), so
# final f_a = BIAS + AMP sin(2 pi F (1 - h) + ff_phase) peaks at ff_phase = pi/2 + 2 pi F h
PHASE_OPT = math.pi / 2 + 2 * math.pi * F * 1e-3


def _phase_problem(tmp_path, budget=40, extra=""):
    """A cheap problem with a known optimum: the final actuator force over the phase of f_a."""
    sc = tmp_path / "phase.toml"
    sc.write_text(f'''extends = "{SCENARIOS / 'fig4a.toml'}"
[simulation]
stop_time = 1.0
[record]
signals = ["controller.f_a", "worm_dynamics.x_cm"]
[analysis]
kind = "timeseries"
[optimize]
objective = "final.controller.f_a"
sense = "maximize"
budget = {budget}
seed = 3
popsize = 10
[optimize.variables]
"controller.ff_phase" = {{ min = 0.0, max = "2 pi rad" }}
{extra}''')
    return sc


def _history(out):
    with open(out / "history.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_batch_search_finds_the_known_optimum(fmu_dir, tmp_path):
    s = run_optimize(_phase_problem(tmp_path, budget=150), tmp_path / "o", workers=1, fmu_dir=fmu_dir)
    assert s["engine"] == "batch"
    opt = s["optimum"]
    assert abs(opt["parameters"]["controller.ff_phase"] - PHASE_OPT) < 0.03
    assert opt["objective"] > BIAS + AMP * math.cos(0.03)
    assert s["evaluations"]["computed"] == len(_history(tmp_path / "o")) <= 150  # repeats of a point run once
    assert (tmp_path / "o" / "convergence.png").stat().st_size > 1000


def test_constraint_holds_the_optimum_below_the_unconstrained_one(fmu_dir, tmp_path):
    """Through the FMUs (in-process), with a NonlinearConstraint that cuts the peak off."""
    limit = BIAS + 0.5 * AMP
    sc = _phase_problem(tmp_path, budget=60, extra=f'''[[optimize.constraints]]
metric = "max.controller.f_a"
max = {AMP * 2.0 + BIAS}
[[optimize.constraints]]
metric = "final.controller.f_a"
max = {limit}
''')
    s = run_optimize(sc, tmp_path / "o", workers=2, fmu_dir=fmu_dir, overrides={"simulation.execution": "in-process"})
    assert s["engine"].startswith("fmu")  # max.* is not a final value: the FMU path
    assert "final values only" in s["engine_note"]
    opt = s["optimum"]
    assert opt["objective"] <= limit + 1e-9
    assert opt["objective"] > limit - 0.05 * AMP  # and it is pushed up against the limit
    rows = _history(tmp_path / "o")
    assert any(float(r["final.controller.f_a"]) > limit for r in rows)  # infeasible ones were tried, not chosen


def test_penalty_constraint_in_the_batch_engine(fmu_dir, tmp_path):
    limit = BIAS + 0.5 * AMP
    sc = _phase_problem(tmp_path, budget=120, extra=f'''[[optimize.constraints]]
metric = "final.controller.f_a"
max = {limit}
penalty = 10.0
''')
    s = run_optimize(sc, tmp_path / "o", workers=1, fmu_dir=fmu_dir)
    assert s["engine"] == "batch"
    assert limit - 0.05 * AMP < s["optimum"]["objective"] <= limit + 1e-9


def test_resume_reuses_recorded_runs_and_recomputes_only_the_rest(fmu_dir, tmp_path):
    sc = _phase_problem(tmp_path, budget=40)
    out = tmp_path / "o"
    first = run_optimize(sc, out, workers=1, fmu_dir=fmu_dir)
    n = first["evaluations"]["computed"]
    assert n == len(_history(out)) > 30  # at most 40; a point DE proposes twice runs once
    again = run_optimize(sc, out, workers=1, fmu_dir=fmu_dir)
    assert again["evaluations"]["computed"] == 0 and again["evaluations"]["reused"] == n
    assert again["optimum"] == first["optimum"]
    # a kill after 25 runs, mid-line
    lines = (out / "history.csv").read_text().splitlines(keepends=True)
    (out / "history.csv").write_text("".join(lines[:26]) + lines[26][:9])
    resumed = run_optimize(sc, out, workers=1, fmu_dir=fmu_dir)
    assert resumed["evaluations"]["computed"] == n - 25 and resumed["evaluations"]["reused"] == 25
    assert resumed["optimum"] == first["optimum"]
    assert len(_history(out)) == n
    # a larger budget continues the same search
    more = run_optimize(sc, out, workers=1, fmu_dir=fmu_dir, budget=60)
    assert more["evaluations"]["reused"] == n
    assert more["evaluations"]["computed"] == len(_history(out)) - n > 10


def test_a_smaller_budget_reports_the_best_within_it_and_says_the_history_holds_more(fmu_dir, tmp_path, capsys):
    """Resumed with --budget below what history.csv holds: the replayed search visits only the history's
    first runs; the optimum is the best of those (the first search's), with a note, not a run outside."""
    sc = _phase_problem(tmp_path, budget=20)
    out = tmp_path / "o"
    first = run_optimize(sc, out, workers=1, fmu_dir=fmu_dir)
    assert first["note"] == ""
    n = first["evaluations"]["computed"]
    more = run_optimize(sc, out, workers=1, fmu_dir=fmu_dir, budget=60)
    assert more["optimum"]["objective"] > first["optimum"]["objective"]  # the later runs found a better point
    m = len(_history(out))
    rc = main(["optimize", str(sc), "--out", str(out), "--fmu-dir", str(fmu_dir), "--workers", "1", "--budget", "20"])
    assert rc == 0
    text = capsys.readouterr().out
    again = json.loads((out / "optimum.json").read_text())
    assert again["evaluations"]["computed"] == 0 and again["evaluations"]["reused"] == n
    assert again["evaluations"]["in_budget"] == n and again["evaluations"]["recorded"] == m
    assert again["optimum"] == first["optimum"]
    note = (f"history.csv holds {m} runs, more than the {n} this search of budget 20 visits: the optimum is the "
            f"best of those {n} (raise --budget to search on; the other {m - n} are not used)")
    assert again["note"] == note and f"  note: {note}\n" in text
    assert f"controller.ff_phase = {first['optimum']['parameters']['controller.ff_phase']:.6g} rad\n" in text


def test_the_execution_mode_does_not_make_a_different_problem(fmu_dir, tmp_path):
    """--in-process, the binaries and the batch engine give the same bits: a search continues across
    them (sweeps do the same), and a history written before the mode left the identity is still taken."""
    from orchestrator.optimize import _fingerprint, parse_problem
    from orchestrator.scenario import load_scenario

    sc = _phase_problem(tmp_path, budget=20)
    out = tmp_path / "o"
    first = run_optimize(sc, out, workers=1, fmu_dir=fmu_dir, overrides={"simulation.execution": "in-process"})
    n = first["evaluations"]["computed"]
    again = run_optimize(sc, out, workers=1, fmu_dir=fmu_dir, batch=False)
    assert again["evaluations"]["computed"] == 0 and again["evaluations"]["reused"] == n
    # an older problem.json: its fingerprint included the execution mode
    scenario = load_scenario(sc, {"simulation.execution": "in-process"}, fmu_dir)
    meta = json.loads((out / "problem.json").read_text())
    meta["fingerprint"] = _fingerprint(scenario, parse_problem(scenario, None), execution=True)
    (out / "problem.json").write_text(json.dumps(meta))
    old = run_optimize(sc, out, workers=1, fmu_dir=fmu_dir, overrides={"simulation.execution": "in-process"})
    assert old["evaluations"]["computed"] == 0 and old["evaluations"]["reused"] == n


def test_a_different_problem_in_the_folder_is_refused(fmu_dir, tmp_path):
    sc = _phase_problem(tmp_path, budget=20)
    out = tmp_path / "o"
    run_optimize(sc, out, workers=1, fmu_dir=fmu_dir)
    with pytest.raises(ScenarioError, match="different optimisation"):
        run_optimize(sc, out, workers=1, fmu_dir=fmu_dir, overrides={"controller.ff_bias": 10.0})
    s = run_optimize(sc, out, workers=1, fmu_dir=fmu_dir, overrides={"controller.ff_bias": 10.0}, restart=True)
    assert s["evaluations"]["computed"] == 20
    assert s["optimum"]["objective"] < 10.0 + AMP + 1e-9


def test_problem_errors_name_what_is_wrong(fmu_dir, tmp_path):
    bad = _phase_problem(tmp_path, extra='"controller.ff_phaze" = { min = 0, max = 1 }\n')
    with pytest.raises(ScenarioError, match="ff_phaze.*did you mean"):
        run_optimize(bad, tmp_path / "a", fmu_dir=fmu_dir)
    small = _phase_problem(tmp_path, budget=5)
    with pytest.raises(ScenarioError, match="less than one generation"):
        run_optimize(small, tmp_path / "b", fmu_dir=fmu_dir)
    unknown = _phase_problem(tmp_path, extra='[[optimize.constraints]]\nmetric = "max.pneumatics.p_central"\nmax = 1\n')
    with pytest.raises(ScenarioError, match="no component 'pneumatics'"):
        run_optimize(unknown, tmp_path / "c", fmu_dir=fmu_dir)


def test_a_budget_below_one_generation_blames_where_it_came_from(fmu_dir, tmp_path, capsys):
    """--budget 5 is named as the flag (not as "[optimize] budget = 5" of the file, which says 40); a budget
    missing from the file says so; a scenario without [optimize] points to docs/optimize.md."""
    sc = _phase_problem(tmp_path, budget=40)
    assert main(["optimize", str(sc), "--out", str(tmp_path / "a"), "--fmu-dir", str(fmu_dir), "--budget", "5"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--budget 5 is less than one generation (10 runs" in err, err
    assert "[optimize] budget = 5" not in err and "raise --budget" in err, err
    small = _phase_problem(tmp_path, budget=5)
    with pytest.raises(ScenarioError, match=r"phase.toml: \[optimize\] budget = 5 is less than one generation"):
        run_optimize(small, tmp_path / "b", fmu_dir=fmu_dir)
    text = small.read_text().replace("budget = 5\n", "")
    small.write_text(text)
    with pytest.raises(ScenarioError, match=r"\[optimize\] has no budget .* at least 10 runs"):
        run_optimize(small, tmp_path / "c", fmu_dir=fmu_dir)
    assert main(["optimize", str(SCENARIOS / "smoke.toml"), "--out", str(tmp_path / "d"),
                 "--fmu-dir", str(fmu_dir)]) == 2
    err = capsys.readouterr().err
    assert "no [optimize] section" in err and "docs/optimize.md" in err and "optimize.py" not in err, err
    assert (ROOT / "docs" / "optimize.md").is_file()


def test_optimize_says_the_units_of_the_optimum_constraints_and_convergence_axis(fmu_dir, tmp_path, capsys):
    """Values are printed with their SI unit from the variable table (f_a: N; ff_phase: rad), and
    convergence.png's y axis names the objective's unit."""
    import matplotlib.pyplot as plt

    sc = _phase_problem(tmp_path, budget=20, extra='[[optimize.constraints]]\nmetric = "max.controller.f_a"\n'
                                                    'max = "100 N"\n')
    assert main(["optimize", str(sc), "--out", str(tmp_path / "o"), "--fmu-dir", str(fmu_dir), "--workers", "1"]) == 0
    text = capsys.readouterr().out
    s = json.loads((tmp_path / "o" / "optimum.json").read_text())
    assert s["units"] == {"controller.ff_phase": "rad", "final.controller.f_a": "N", "max.controller.f_a": "N"}
    opt = s["optimum"]
    assert f"  maximize final.controller.f_a: {opt['objective']:.6g} N\n" in text
    assert f"  max.controller.f_a = {opt['constraints'][0]['value']:.6g} N" in text
    assert f"  controller.ff_phase = {opt['parameters']['controller.ff_phase']:.6g} rad" in text
    sc_loaded = optimize.load_scenario(sc, None, fmu_dir)
    problem = optimize.parse_problem(sc_loaded)
    fig = optimize.convergence_figure(optimize.History(tmp_path / "o" / "history.csv", problem), problem, unit="N")
    try:
        assert fig.axes[0].get_ylabel() == "final.controller.f_a [N]"
    finally:
        plt.close(fig)
    assert optimize.unit_of(sc_loaded, "metrics.steady_speed_m_s") == "m/s"
    assert optimize.unit_of(sc_loaded, "actuators.central.rmse_window_psi") == "psi"


def test_cli_optimize_end_to_end(fmu_dir, tmp_path, capsys):
    sc = _phase_problem(tmp_path, budget=20)
    rc = main(["optimize", str(sc), "--out", str(tmp_path / "o"), "--fmu-dir", str(fmu_dir), "--workers", "1"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "20 runs computed" in text and "controller.ff_phase = " in text
    s = json.loads((tmp_path / "o" / "optimum.json").read_text())
    assert s["evaluations"]["recorded"] == 20
    rc = main(["optimize", str(sc), "--out", str(tmp_path / "o"), "--fmu-dir", str(fmu_dir), "--set",
               "controller.ff_bias=3"])
    assert rc == 2 and "--restart" in capsys.readouterr().err


# ---------------------------------------------------------------- faults: the sweep's worker pool
_real_evaluate_point = optimize.evaluate_point
_real_run_chunk = sweep._run_chunk


def _crash_in_two_regions(job):
    """In the worker: a run with phase below 0.6 rad crashes its process natively, one near 5 rad is
    SIGKILLed; the rest run normally."""
    phase = job[2]["controller.ff_phase"]
    if phase < 0.6:
        import faulthandler

        faulthandler.disable()  # pytest's faulthandler would print the crash; the test reads the table
        os.kill(os.getpid(), signal.SIGSEGV)
    if 4.7 < phase < 5.3:
        os.kill(os.getpid(), signal.SIGKILL)
    if 3.0 < phase < 3.4:  # what a run returns when a SIGTERM reaches its worker alone, mid-run
        return job[1], None, "stopped (SIGTERM)", 0.0
    return _real_evaluate_point(job)


def test_a_worker_that_dies_fails_only_its_run(fmu_dir, tmp_path, monkeypatch):
    monkeypatch.setattr(optimize, "evaluate_point", _crash_in_two_regions)  # the forked workers inherit it
    s = run_optimize(_phase_problem(tmp_path, budget=60), tmp_path / "o", workers=2, fmu_dir=fmu_dir, batch=False,
                     overrides={"simulation.execution": "in-process"})
    rows = _history(tmp_path / "o")
    phase = [float(r["controller.ff_phase"]) for r in rows]
    segv = [r for r, x in zip(rows, phase) if x < 0.6]
    kill = [r for r, x in zip(rows, phase) if 4.7 < x < 5.3]
    assert segv and all(r["status"] == "failed" and "died (SIGSEGV)" in r["error"] for r in segv)
    assert kill and all(r["status"] == "failed" and "died (SIGKILL)" in r["error"] for r in kill)
    term = [r for r, x in zip(rows, phase) if 3.0 < x < 3.4]  # a failed run, not the end of the search
    assert term and all(r["status"] == "failed" and "the worker was stopped (SIGTERM)" in r["error"] for r in term)
    assert all(r["status"] == "ok" for r, x in zip(rows, phase) if 0.6 <= x <= 3.0 or 3.4 <= x <= 4.7 or x >= 5.3)
    assert s["status"] == "completed" and s["evaluations"]["failed"] == len(segv) + len(kill) + len(term)
    assert s["evaluations"]["computed"] == len(rows) > 50  # the search went on to its budget
    assert abs(s["optimum"]["parameters"]["controller.ff_phase"] - PHASE_OPT) < 0.1
    monkeypatch.undo()  # a rerun replays the recorded failures, it does not retry them
    again = run_optimize(_phase_problem(tmp_path, budget=60), tmp_path / "o", workers=2, fmu_dir=fmu_dir, batch=False,
                         overrides={"simulation.execution": "in-process"})
    assert again["evaluations"]["computed"] == 0 and again["evaluations"]["reused"] == len(rows)
    assert again["optimum"] == s["optimum"]


def _kill_the_first_chunk(job):
    if job[1][0][0] == 0:  # the chunk that holds the generation's first new point
        os.kill(os.getpid(), signal.SIGKILL)
    return _real_run_chunk(job)


def test_a_dead_batch_worker_fails_only_its_chunk(fmu_dir, tmp_path, monkeypatch):
    monkeypatch.setattr(sweep, "_run_chunk", _kill_the_first_chunk)
    s = run_optimize(_phase_problem(tmp_path, budget=40), tmp_path / "o", workers=2, fmu_dir=fmu_dir)
    assert s["engine"] == "batch" and s["status"] == "completed"
    rows = _history(tmp_path / "o")
    failed = [r for r in rows if r["status"] == "failed"]
    assert failed and all("died (SIGKILL)" in r["error"] for r in failed)
    assert s["evaluations"]["failed"] == len(failed) < len(rows)  # the other chunk's runs are results
    assert s["optimum"] is not None


def _children(pid):
    kids = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            kids |= {int(x) for x in (task / "children").read_text().split()}
        except OSError:
            pass
    return kids


def _alive(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_for(cond, seconds=120):
    deadline = time.time() + seconds
    while time.time() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return False


def test_a_stop_signal_to_a_starting_worker_is_not_run_by_the_parents_handler(tmp_path, monkeypatch, capfd):
    """A forked worker inherits the parent's SIGTERM handler (the search's stop) until its own code
    resets it; WorkerPool blocks the stop signals over the fork, so a SIGTERM in that window waits,
    then kills the worker as SIGTERM should, instead of raising the parent's exception in it."""
    from orchestrator import workerpool
    from orchestrator.sweep import _stop_on_signals

    ready, go = tmp_path / "ready", tmp_path / "go"
    real = workerpool._worker

    def slow_start(conn, fn, parent_pid):  # in the child, before _worker resets the handlers
        ready.touch()
        while not go.exists():
            time.sleep(0.01)
        real(conn, fn, parent_pid)

    monkeypatch.setattr(workerpool, "_worker", slow_start)
    pool = workerpool.WorkerPool(abs, 1)
    try:
        with _stop_on_signals():
            proc = pool.procs[pool._spawn()][0]
            assert _wait_for(ready.exists, 60)
            os.kill(proc.pid, signal.SIGTERM)
            go.touch()
            proc.join(60)
    finally:
        pool.close()
    assert proc.exitcode == -signal.SIGTERM
    assert "Traceback" not in capfd.readouterr().err


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_stop_signal_ends_the_search_leaves_no_worker_and_a_rerun_continues(fmu_dir, tmp_path, sig, code):
    sc = _phase_problem(tmp_path, budget=20)
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "orchestrator.cli", "optimize", str(sc), "--out", str(out), "--workers", "2",
           "--no-batch", "--in-process", "--set", "simulation.stop_time=10", "--fmu-dir", str(fmu_dir)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert _wait_for(lambda: len(_children(proc.pid)) >= 2 and (out / "history.csv").exists())
    workers = _children(proc.pid)
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        for pid in workers | {proc.pid}:  # never leave this test's processes behind, whatever happened
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    assert proc.returncode == code, err
    assert f"stopped ({sig.name})" in err and "Traceback" not in err
    assert _wait_for(lambda: not any(_alive(p) for p in workers), 30), "workers outlived the search"
    s = json.loads((out / "optimum.json").read_text())
    assert s["status"] == f"stopped ({sig.name})"
    rows = _history(out)
    assert len(rows) < 20 and all(r["status"] == "ok" for r in rows)  # no run marked stopped or failed
    if sig == signal.SIGINT:
        return
    again = run_optimize(sc, out, workers=1, fmu_dir=fmu_dir, batch=False,
                         overrides={"simulation.execution": "in-process", "simulation.stop_time": 10})
    assert again["status"] == "completed" and again["evaluations"]["reused"] == len(rows)
    assert again["evaluations"]["computed"] == 20 - len(rows) and len(_history(out)) == 20


def test_shipped_optimisation_scenarios_load(fmu_dir):
    from orchestrator.optimize import batch_usable, parse_problem
    from orchestrator.scenario import load_scenario

    gait = load_scenario(SCENARIOS / "optimize_gait.toml", None, fmu_dir)
    p = parse_problem(gait)
    assert p.names == ["controller.protrusion_time", "controller.stance_time"]
    assert batch_usable(gait, p) == ""  # closed loop: the batch engine, recording the signals it analyses
    ff = load_scenario(SCENARIOS / "optimize_feedforward.toml", None, fmu_dir)
    assert batch_usable(ff, parse_problem(ff)) == ""


# ---------------------------------------------------------------- metrics, hand-computed
def test_speed_in_body_lengths_and_stride_per_cycle():
    assert metrics.speed_body_lengths_per_s(0.22, 10.0, 0.11) == pytest.approx(0.2)
    # strides 1, 2, 3, 4: the first (from rest) is left out -> (2 + 3 + 4) / 3
    assert metrics.stride_per_cycle(np.array([0.0, 1.0, 3.0, 6.0, 10.0]), [0, 1, 2, 3, 4]) == pytest.approx(3.0)
    assert metrics.stride_per_cycle(np.array([0.0, 1.0, 5.0]), [0, 2]) == pytest.approx(5.0)


def test_slip_counts_motion_while_commanded_anchored():
    x = np.array([0.0, 0.1, 0.1, 0.3, 0.2])
    anchored = np.array([False, True, False, True, True])
    # steps 0->1 (command of row 1: anchored) 0.1, 1->2 free, 2->3 anchored 0.2, 3->4 anchored |-0.1|
    assert metrics.slip(x, anchored) == pytest.approx(0.4)
    assert metrics.slip(x, np.zeros(5, bool)) == 0.0


def test_pneumatic_work_is_the_air_power_of_the_admitted_air():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    mdot = np.array([0.0, 1e-5, 1e-5, -1e-5])    # in over the first two steps, out over the third
    p = np.array([101325.0, 101325.0, 101325.0, 101325.0])  # 1 atm gauge: p_abs / p_atm = 2
    expected = 2 * 1e-5 * 287.05 * 293.15 * math.log(2.0)
    assert metrics.pneumatic_work(t, mdot, p) == pytest.approx(expected, rel=1e-12)
    below = np.full(4, -20000.0)  # below atmosphere: no compressed-air energy
    assert metrics.pneumatic_work(t, mdot, below) == 0.0


def test_carrier_mean_removes_a_periodic_ripple():
    t = np.arange(0.0, 0.1, 1e-3)
    ripple = 1.0 + 0.5 * np.sign(np.sin(2 * np.pi * 100.0 * t + 0.1))  # 100 Hz square wave around 1
    m = metrics.carrier_mean(t, ripple, 0.01)
    assert np.allclose(m[9:], 1.0)  # every full 10 ms window averages it out
    assert m[0] == ripple[0] and m[4] == pytest.approx(np.mean(ripple[:5]))  # fewer rows at the start
    assert metrics.carrier_mean(t, ripple, 0.0) is not None and np.array_equal(metrics.carrier_mean(t, ripple, 0.0),
                                                                                ripple)


def test_late_inflations_are_judged_at_the_end_of_their_phase_and_deflations_not_at_all():
    P = 8000.0  # Pa (1.16 psi; the band is 2 % of the step, at least 0.005 psi)
    t = np.arange(0.0, 5.0, 0.01)
    phase = np.select([t < 1.0, t < 1.5, t < 3.0, t < 4.0], [1, 2, 3, 4], 1)  # phase 2 from 1 s, 3 from 1.5 s
    ref = P * (((t >= 1.0) & (t < 3.0)) | (t >= 4.0))  # up at 1 s (phase 2) to 3 s, up again at 4 s (cut)
    meas = ref.copy()
    meas[(t >= 3.0) & (t < 4.0)] = 0.3 * P      # the deflation at 3 s never gets down (the central's case)
    assert metrics.late_inflations(t, ref, meas, phase) == 0
    assert metrics.unsettled_steps(t, ref, meas) == 1
    meas[(t >= 1.0) & (t < 1.5)] = np.where(t[(t >= 1.0) & (t < 1.5)] < 1.45, 0.9 * P, P)  # there by 1.45 s
    assert metrics.late_inflations(t, ref, meas, phase) == 0
    meas[(t >= 1.0) & (t < 2.5)] = np.where(t[(t >= 1.0) & (t < 2.5)] < 2.0, 0.9 * P, P)   # there at 2 s only:
    assert metrics.late_inflations(t, ref, meas, phase) == 1  # after phase 2 ended, though before the ref changed
    assert metrics.unsettled_steps(t, ref, meas) == 1          # (settled for the step's whole segment)
    meas[(t >= 1.0) & (t < 3.0)] = 0.99 * P     # within the band (2 % of the step): settled
    assert metrics.late_inflations(t, ref, meas, phase) == 0


def test_locomotion_metrics_of_a_run_and_the_experiment_hook():
    from orchestrator.analysis import experiment

    t = np.arange(0.0, 12.001, 1.0)
    stride_count = np.floor(t / 4.0)           # the default gait period 1.6 + 2.4 s
    x = np.where(t < 4, 0.01 * t / 4, 0.01 + 0.03 * (t - 4) / 4)  # first stride 1 cm, then 3 cm each
    p_ref = np.where((t % 4) < 3, 8000.0, 0.0)
    cols = ["time", "worm_dynamics.x1", "worm_dynamics.x2", "worm_dynamics.x_cm", "controller.stride_count",
            "controller.p_ref_rear", "controller.p_ref_front"]
    res = Result(cols, np.column_stack([t, x, x, x, stride_count, p_ref, p_ref]))
    m = experiment.summarize(res, None)["metrics"]
    assert m["stride_per_cycle_m"] == pytest.approx(0.03)
    assert m["steady_speed_m_s"] == pytest.approx(0.03 / 4.0)
    assert m["speed_body_lengths_per_s"] == pytest.approx(0.07 / 12.0 / 0.11)
    # anchored rows: t % 4 < 3; the step ending at row k counts when row k is anchored
    dx = np.abs(np.diff(x))
    assert m["slip_rear_m"] == pytest.approx(float(np.sum(dx * ((t[1:] % 4) < 3))))
    assert "pneumatic_work_J" not in m  # flows not recorded: left out, not made up


def test_readme_gait_claim_the_model_optimum_halves_the_protrusion_and_beats_the_paper_by_a_third(fmu_dir):
    """README: with Table I's limits as this plant can honour them, the paper's 1.6 s / 2.4 s is
    feasible (0.695 cm/s, calibrated through k); the optimum of optimize_gait.toml (0.78 s / 1.66 s)
    is feasible and > 1.3x as fast, and the continued search (0.75 s / 1.67 s) gains about 1 %.
    Why: protrusion beyond the central's fill time adds no stride; a shorter stance shortens phase 4,
    the rear's deflation, and the stride with it; a shorter protrusion is faster but leaves the central
    short of 3 psi when the front anchors (a late inflation)."""
    from orchestrator.optimize import evaluate_point, feasible, parse_problem
    from orchestrator.scenario import load_scenario

    src = SCENARIOS / "optimize_gait.toml"
    problem = parse_problem(load_scenario(src, None, fmu_dir))
    assert [(c.metric, c.hi) for c in problem.constraints][-1] == ("metrics.late_inflations", 0)
    extra = ["metrics.stride_per_cycle_m", "metrics.slip_rear_m", "metrics.slip_front_m", "metrics.work_per_metre_J_m"]
    points = {"paper": (1.6, 2.4), "optimum": (0.7801, 1.6614), "continued": (0.7485, 1.6693),
              "paper stance": (0.78, 2.4), "paper protrusion": (1.6, 1.66), "shorter": (0.6, 1.66)}
    out = {}
    for label, (pt, st) in points.items():
        _, vals, err, _ = evaluate_point((str(src), 0, {"controller.protrusion_time": pt, "controller.stance_time": st},
                                          problem.metrics + extra, fmu_dir, {}))
        assert err is None, err
        out[label] = vals
    speed, stride = "metrics.steady_speed_m_s", "metrics.stride_per_cycle_m"
    assert feasible(problem, out["paper"]) and feasible(problem, out["optimum"]) and feasible(problem, out["continued"])
    assert out["paper"][speed] == pytest.approx(0.00695, abs=0.0001)  # the paper: 0.7 cm/s
    assert out["paper"][stride] == pytest.approx(0.0278, abs=0.0002)
    assert out["optimum"][speed] == pytest.approx(0.00914, abs=0.0001)
    assert out["optimum"][speed] > 1.3 * out["paper"][speed]
    assert 1.0 < out["continued"][speed] / out["optimum"][speed] < 1.02
    assert out["optimum"][stride] == pytest.approx(0.0223, abs=0.0002)
    # Table I's pressures are kept: the extremal chambers overshoot 1.2 psi (to ~1.4), below the safe 2.5 psi
    for foot in ("rear", "front"):
        for label in ("paper", "optimum"):
            assert 1.35 * 6894.757 < out[label][f"max.pneumatics.p_{foot}"] < 1.45 * 6894.757
    # why: protrusion past the central's fill time adds no stride (2.4 s stance kept) ...
    assert out["paper stance"][stride] == pytest.approx(out["paper"][stride], rel=0.02)
    assert out["paper stance"][speed] > 1.2 * out["paper"][speed]
    # ... a 1.66 s stance costs a fifth of the stride (the rear's deflation in phase 4 is cut short) ...
    assert out["paper protrusion"][stride] < 0.82 * out["paper"][stride]
    assert out["paper protrusion"][speed] < out["paper"][speed]
    # ... and a shorter protrusion would be faster, but the central is not at 3 psi when phase 2 ends
    assert out["shorter"][speed] > out["optimum"][speed]
    assert out["shorter"]["metrics.late_inflations"] >= 1 and not feasible(problem, out["shorter"])
    # the optimum slips more and costs less air per metre
    for foot in ("rear", "front"):
        assert out["optimum"][f"metrics.slip_{foot}_m"] > 2 * out["paper"][f"metrics.slip_{foot}_m"]
    assert out["optimum"]["metrics.work_per_metre_J_m"] < 0.8 * out["paper"]["metrics.work_per_metre_J_m"]


def test_readme_gait_claim_a_short_stance_leaves_the_rear_inflated_when_phase_4_ends(fmu_dir):
    """README: the rear deflates in ~0.76 s; with the paper's 2.4 s stance phase 4 lasts 0.8 s and it
    gets there, with 1.66 s (phase 4: 0.55 s) it is still at ~0.35 psi when phase 4 ends."""
    from orchestrator import run_scenario
    from orchestrator.scenario import load_scenario

    left = {}
    for st in (2.4, 1.66):
        sc = load_scenario(SCENARIOS / "optimize_gait.toml", {"controller.stance_time": st}, fmu_dir)
        r = run_scenario(sc, None, keep=True, write_csv=False, plots=False, analysis=False)
        phase = np.asarray(r["controller.gait_phase"])
        ends = np.flatnonzero((phase[:-1] == 4) & (phase[1:] == 1))  # last rows of phase 4
        left[st] = np.asarray(r["pneumatics.p_rear"])[ends[1:]] / 6894.757293168361  # after the first stride
    assert len(left[2.4]) >= 2 and np.all(np.abs(left[2.4]) < 0.02)
    assert len(left[1.66]) >= 4 and np.all((left[1.66] > 0.3) & (left[1.66] < 0.4))


def test_gait_limits_are_the_rigs_safety_trip_and_table_i(fmu_dir):
    """optimize_gait.toml's extremal limits are the over-pressure trip of hil_gait.toml (one number, two
    files); the central's is Table I's 3 psi + 10 %."""
    import tomllib

    from orchestrator.optimize import parse_problem
    from orchestrator.scenario import load_scenario
    from orchestrator.units import to_si

    gait = load_scenario(SCENARIOS / "optimize_gait.toml", None, fmu_dir)
    limits = {c.metric: c.hi for c in parse_problem(gait).constraints}
    trip = tomllib.loads((SCENARIOS / "hil_gait.toml").read_text())["hil"]["safety"]["p_limit"]
    for foot in ("rear", "front"):
        assert limits[f"max.pneumatics.p_{foot}"] == pytest.approx(to_si(trip[foot])[0])
    p_ref_central = to_si(gait.components["controller"].parameters["p_ref_central_2"])[0]
    assert limits["max.pneumatics.p_central"] == pytest.approx(1.1 * p_ref_central, rel=1e-3)


def test_readme_feedforward_claim_the_optimum_is_a_beat_off_the_diagonal(fmu_dir):
    """README: optimize_feedforward.toml's optimum (1.935 / 1.951 Hz, phi = 0.68 pi) goes further in 20 s
    than the best phase at equal frequencies on the 2 Hz bound (phi ~ 0.35 pi), and only through the beat:
    the same phase at equal frequencies goes less than half as far."""
    from orchestrator.batch import run_batch

    src = SCENARIOS / "optimize_feedforward.toml"
    phis = np.linspace(0.0, 2 * np.pi, 41)
    pts = [{"controller.ff_frequency": 2.0, "controller.friction_frequency": 2.0, "controller.phi": float(p)}
           for p in phis]
    opt = {"controller.ff_frequency": 1.93465, "controller.friction_frequency": 1.95106, "controller.phi": 2.13512}
    pts += [opt, dict(opt, **{"controller.friction_frequency": 1.93465})]
    x = [v["worm_dynamics.x_cm"] for v in run_batch(src, pts, ["worm_dynamics.x_cm"], None, fmu_dir)]
    diagonal = max(x[:41])
    assert abs(phis[int(np.argmax(x[:41]))] / np.pi - 0.35) < 0.06
    assert 4.5 < diagonal < 5.2
    assert x[41] > 6.4 > diagonal
    assert x[42] < 0.5 * x[41]


def _gait_runs(fmu_dir, out, batch, workers=1):
    """optimize_gait, two generations of 8 s runs (complete strides), in-process FMUs or the batch."""
    ov = {"simulation.stop_time": 8.0}
    s = run_optimize(SCENARIOS / "optimize_gait.toml", out, workers=workers, fmu_dir=fmu_dir, budget=20,
                     batch=batch, overrides=ov)
    return s, [{k: v for k, v in r.items() if k != "seconds"} for r in _history(out)]


@pytest.mark.parametrize("fail", [False, True])
def test_recorded_batch_optimisation_equals_the_fmu_path_row_for_row(fmu_dir, tmp_path, monkeypatch, fail):
    """Non-final metrics (steady speed, late inflations from the analysis; max pressures) through the
    recorded batch: history.csv equal to the FMU path's, a failed analysis failing its point alone."""
    if fail:  # an analysis that fails at some points: those fail, the search goes on
        import orchestrator.analysis as analysis

        real = analysis.analyze

        def flaky(result, scenario, *a, **kw):
            if scenario.components["controller"].parameters["protrusion_time"] > 1.8:
                raise ValueError("flaky analysis")
            return real(result, scenario, *a, **kw)

        monkeypatch.setattr(analysis, "analyze", flaky)
    sb, batch = _gait_runs(fmu_dir, tmp_path / "batch", None)
    sf, fmu = _gait_runs(fmu_dir, tmp_path / "fmu", False)
    assert sb["engine"] == "batch" and sb["engine_note"] == ""
    assert sf["engine"].startswith("fmu") and sf["engine_note"] == ""
    assert len(batch) == len(fmu) == 20 and batch == fmu
    ok = [r for r in batch if r["status"] == "ok"]
    assert len({r["metrics.steady_speed_m_s"] for r in ok}) == len(ok) > 5
    assert all(math.isfinite(float(r["max.pneumatics.p_central"])) for r in ok)
    if fail:
        failed = [r for r in batch if r["status"] == "failed"]
        assert failed and all(r["error"] == "ValueError: flaky analysis" for r in failed)
    assert sb["optimum"] == sf["optimum"] and sb["status"] == "completed"


def test_a_recorded_batch_point_with_a_non_finite_signal_fails_alone_as_the_master_would_fail_it(fmu_dir, monkeypatch):
    import orchestrator.batch as batch

    real = batch.run_scenarios

    def with_a_nan(scenarios, finals, record=False):
        runs = real(scenarios, finals, record)
        res = runs[1][1]
        res.data[7, res.columns.index("pneumatics.p_central")] = float("nan")
        return runs

    monkeypatch.setattr(batch, "run_scenarios", with_a_nan)
    problem = optimize.parse_problem(optimize.load_scenario(SCENARIOS / "optimize_gait.toml", None, fmu_dir))
    items = [(0, {"controller.protrusion_time": 0.8, "controller.stance_time": 1.7}),
             (1, {"controller.protrusion_time": 0.9, "controller.stance_time": 1.8})]
    out = optimize.evaluate_recorded((str(SCENARIOS / "optimize_gait.toml"), items, problem.metrics, fmu_dir,
                                      {"simulation.stop_time": 0.5}))
    assert [o[0] for o in out] == [0, 1] and out[0][1] is not None and out[0][2] is None
    assert out[1][1] is None and out[1][2].startswith("SignalError: pneumatics.p_central = nan at t = 0.007 s")
