"""The plot worker (orchestrator/analysis/plotworker.py): the same PNG files byte for byte as plotting
in-process, in-process plotting whenever the worker cannot give them, and no process left behind."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator import run_scenario
from orchestrator.analysis import plotworker
from orchestrator.components import FMUComponent
from orchestrator.recorder import Result
from orchestrator.sweep import run_sweep
from tests.conftest import ROOT, SCENARIOS
from tests.helpers import FailAt

RUNS = {  # scenario, overrides, the figures its analysis draws
    "experiment": ("paper_experiment.toml", {"simulation.stop_time": 12.0}, ["fig8_pressures.png", "displacement.png"]),
    "fig4a": ("fig4a.toml", {"simulation.stop_time": 4.0}, ["fig4a.png", "fig4a_zoom.png"]),
    "timeseries": ("smoke.toml", {}, ["signals.png"]),
}


def _children() -> set:
    """Processes whose parent is this one (zombies included)."""
    me, out = os.getpid(), set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == me:
                out.add(int(d.name))
    return out


@pytest.fixture
def used(monkeypatch):
    """Records, per worker asked, whether it answered (True) or its share was drawn here (False).
    Workers forced on (WORM_PLOT_WORKER=1): by default only a process's first plots get one."""
    monkeypatch.setenv("WORM_PLOT_WORKER", "1")
    if plotworker.platform_unavailable():  # no fork, one CPU: the platform cannot have a worker
        pytest.skip(f"no plot worker on this platform: {plotworker.platform_unavailable()}")
    calls = []
    real = plotworker.PlotWorker.receive

    def spy(self):
        got = real(self)
        calls.append(got is not None)
        return got

    monkeypatch.setattr(plotworker.PlotWorker, "receive", spy)
    return calls


def _run(fmu_dir, out, kind, worker: bool, monkeypatch):
    monkeypatch.setenv("WORM_PLOT_WORKER", "1" if worker else "0")
    name, overrides, files = RUNS[kind]
    res = run_scenario(SCENARIOS / name, out, fmu_dir=fmu_dir, overrides=overrides)
    assert res.summary["plots"] == [str(out / f) for f in files]
    return {f: (out / f).read_bytes() for f in files}


@pytest.mark.parametrize("kind", list(RUNS))
def test_the_worker_writes_the_same_files_byte_for_byte(fmu_dir, tmp_path, monkeypatch, used, kind):
    before = _children()
    here = _run(fmu_dir, tmp_path / "here", kind, False, monkeypatch)
    assert used == []
    there = _run(fmu_dir, tmp_path / "worker", kind, True, monkeypatch)
    assert used == [True]  # drawn by the worker, not by the fallback
    assert here == there
    assert _children() <= before  # reaped


def test_the_sweep_plot_is_the_same_byte_for_byte(fmu_dir, tmp_path, monkeypatch, used):
    files = {}
    for worker in (False, True):
        monkeypatch.setenv("WORM_PLOT_WORKER", "1" if worker else "0")
        out = tmp_path / str(worker)
        run_sweep(SCENARIOS / "fig4b.toml", out, workers=1, fmu_dir=fmu_dir, batch=True,
                  overrides={"simulation.stop_time": 1.0})
        s = json.loads((out / "summary.json").read_text())
        assert s["plots"] == [str(out / "fig4b.png")] and "plot_error" not in s
        files[worker] = (out / "fig4b.png").read_bytes()
    assert used == [True]
    assert files[True] == files[False]


def _boom(*a, **k):
    raise OSError(11, "Resource temporarily unavailable")


def test_no_fork_plots_in_process(fmu_dir, tmp_path, monkeypatch, used):
    here = _run(fmu_dir, tmp_path / "here", "fig4a", False, monkeypatch)
    monkeypatch.setattr(os, "fork", _boom)
    assert plotworker.start() is None
    assert _run(fmu_dir, tmp_path / "nofork", "fig4a", True, monkeypatch) == here
    assert used == []


def test_a_worker_that_dies_is_replaced_by_plotting_in_process(fmu_dir, tmp_path, monkeypatch, used):
    here = _run(fmu_dir, tmp_path / "here", "experiment", False, monkeypatch)
    before = _children()
    monkeypatch.setattr(plotworker, "_warm", lambda modules: os._exit(3))  # runs in the forked worker only
    assert _run(fmu_dir, tmp_path / "died", "experiment", True, monkeypatch) == here
    assert True not in used  # drawn here (the dead worker could not even be asked, or did not answer)
    assert _children() <= before


def test_a_plot_that_fails_in_the_worker_runs_in_process(fmu_dir, tmp_path, monkeypatch, used):
    from orchestrator.analysis import experiment

    here = _run(fmu_dir, tmp_path / "here", "experiment", False, monkeypatch)
    parent, real = os.getpid(), experiment.plot_pressures

    def plot(*a, **k):
        if os.getpid() != parent:
            raise RuntimeError("only in the worker")
        return real(*a, **k)

    monkeypatch.setattr(experiment, "plot_pressures", plot)
    assert _run(fmu_dir, tmp_path / "failed", "experiment", True, monkeypatch) == here
    assert used == [False]


def test_a_plot_error_is_reported_as_in_process(fmu_dir, tmp_path, monkeypatch, used):
    from orchestrator.analysis import experiment

    def plot(*a, **k):
        raise ValueError("no room for the legend")

    monkeypatch.setattr(experiment, "plot_displacement", plot)
    monkeypatch.setenv("WORM_PLOT_WORKER", "1")
    name, overrides, _ = RUNS["experiment"]
    with pytest.raises(ValueError, match="no room for the legend"):
        run_scenario(SCENARIOS / name, tmp_path, fmu_dir=fmu_dir, overrides=overrides)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "completed" and s["analysis_error"] == "ValueError: no room for the legend"
    assert used == [False]


def test_a_failed_run_keeps_its_rows_and_leaves_no_process(fmu_dir, tmp_path, monkeypatch, used):
    monkeypatch.setenv("WORM_PLOT_WORKER", "1")
    before = _children()

    def factory(name, spec):
        if name == "worm_dynamics":
            return FailAt(FMUComponent(name, spec.fmu, spec.info), t_fail=2.5, exc=KeyboardInterrupt)

    with pytest.raises(KeyboardInterrupt):
        run_scenario(SCENARIOS / "fig4a.toml", tmp_path, fmu_dir=fmu_dir, factory=factory)
    assert len(Result.from_csv(tmp_path / "results.csv").time) == 2501
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "failed" and "KeyboardInterrupt" in s["error"]
    assert not list(tmp_path.glob("*.png")) and used == []
    assert _children() <= before


def test_the_worker_exits_when_its_parent_dies(tmp_path, monkeypatch):
    monkeypatch.setenv("WORM_PLOT_WORKER", "1")
    if plotworker.platform_unavailable():
        pytest.skip(plotworker.platform_unavailable())
    code = ("import os, sys\n"
            "from orchestrator.analysis import plotworker\n"
            "w = plotworker.start()[0]\n"
            "print(w.pid, flush=True)\n"
            "os.kill(os.getpid(), 9)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == -signal.SIGKILL, r.stderr
    pid = int(r.stdout.split()[0])
    deadline = time.time() + 60
    while time.time() < deadline and Path(f"/proc/{pid}").exists():
        time.sleep(0.05)
    assert not Path(f"/proc/{pid}").exists(), "the worker outlived its parent"


def test_two_workers_draw_one_figure_each(fmu_dir, tmp_path, monkeypatch, used):
    """With more than two CPUs, the experiment's two figures are drawn by two workers at once."""
    here = _run(fmu_dir, tmp_path / "here", "experiment", False, monkeypatch)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2})
    before = _children()
    assert _run(fmu_dir, tmp_path / "two", "experiment", True, monkeypatch) == here
    assert used == [True, True]
    assert _children() <= before


def test_only_a_process_first_plotting_run_forks_a_worker(fmu_dir, tmp_path):
    """The default (WORM_PLOT_WORKER unset): a worker for a process's first plots only; its later
    runs plot in-process, warm, and write the same files."""
    if plotworker.platform_unavailable():
        pytest.skip(plotworker.platform_unavailable())
    code = f"""
import json
from orchestrator import run_scenario
from orchestrator.analysis import plotworker
started, real = [], plotworker.PlotWorker.__init__
def spy(self, modules):
    started.append(1)  # in this process: the forked worker never returns from __init__
    real(self, modules)
plotworker.PlotWorker.__init__ = spy
counts = []
for i in range(3):
    run_scenario({str(SCENARIOS / "smoke.toml")!r}, {str(tmp_path)!r} + f"/r{{i}}", fmu_dir={str(fmu_dir)!r})
    counts.append(len(started))
print(json.dumps(counts))
"""
    env = {k: v for k, v in os.environ.items() if k != "WORM_PLOT_WORKER"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1]) == [1, 1, 1]
    first = (tmp_path / "r0" / "signals.png").read_bytes()
    assert (tmp_path / "r1" / "signals.png").read_bytes() == first == (tmp_path / "r2" / "signals.png").read_bytes()
