"""``worm-cosim fit``: least squares on recorded data, 95 % intervals from the Jacobian."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from orchestrator import ScenarioError, load_scenario, run_scenario
from orchestrator.cli import main
from orchestrator.errors import CosimError
from orchestrator import fit as fit_module
from orchestrator.fit import FitParam, column_units, intervals, parse_param, residual_figure, run_fit, solve
from tests.conftest import SCENARIOS

TRUE = {"worm_dynamics.k": 520.0, "pneumatics.contact_time_constant": 0.25}
# the plant's sensor noise and quantisation off: the closed loop is then smooth in the parameters.
# 4 s: the first stride through phase 4 (from 3.2 s), where the rear's contact lag shows in x_cm (in
# the first 1.5 s the rear is anchored before the central pushes, and the lag is not seen at all)
BASE = {"simulation.stop_time": 4.0, "simulation.execution": "in-process", "pneumatics.sensor_noise": 0.0,
        "pneumatics.sensor_adc_bits": 0}
COLS = ["worm_dynamics.x_cm", "pneumatics.p_central"]
NOISE = (2e-4, 30.0)  # m, Pa


def _write(path, t, columns, Y, extra=None):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time"] + columns + (["hil.seq"] if extra else []))
        for i in range(len(t)):
            w.writerow([repr(float(t[i]))] + [repr(float(v)) for v in Y[i]] + ([i] if extra else []))


@pytest.fixture(scope="module")
def model_data(fmu_dir, tmp_path_factory):
    """The paper experiment's closed loop with known k and contact lag, 100 Hz, plus Gaussian noise."""
    sc = load_scenario(SCENARIOS / "paper_experiment.toml", dict(BASE, **TRUE), fmu_dir)
    sc.record = [tuple(c.split(".", 1)) for c in COLS]
    r = run_scenario(sc, None, write_csv=False, plots=False, analysis=False)
    t = r.time[::10]
    rng = np.random.default_rng(0)
    Y = np.column_stack([r[c][::10] + rng.normal(0.0, s, len(t)) for c, s in zip(COLS, NOISE)])
    path = tmp_path_factory.mktemp("data") / "log.csv"
    _write(path, t, COLS, Y, extra=True)  # a hil.* bookkeeping column, as in a HIL log: ignored
    return path


def test_interval_formula_has_95_percent_coverage():
    """Straight lines through 6 noisy points, 500 times: the true parameters fall inside ~95 % of the time.

    With 4 degrees of freedom a normal quantile instead of Student's t would cover ~88 %, forgetting the
    residual variance (sigma = 0.3) ~100 %, dividing by m instead of m - n ~91 %.
    """
    rng = np.random.default_rng(7)
    x = np.linspace(0.0, 1.0, 6)
    a, b, sigma = 1.0, -2.0, 0.3
    inside = np.zeros(2)
    n = 500
    for _ in range(n):
        y = a + b * x + rng.normal(0.0, sigma, len(x))
        sol = solve(lambda p: p[0] + p[1] * x - y, [-10.0, -10.0], [10.0, 10.0])
        inside += np.abs(sol["x"] - (a, b)) <= sol["half"]
    coverage = inside / n
    assert np.all((coverage > 0.925) & (coverage < 0.975)), coverage


def test_intervals_match_the_textbook_linear_case():
    J = np.array([[1.0, 0.0], [1.0, 1.0], [1.0, 2.0], [1.0, 3.0]])
    r = np.array([0.1, -0.2, 0.2, -0.1])
    se, half, dof = intervals(J, r)
    s2 = np.sum(r ** 2) / 2  # m - n = 2
    expected = np.sqrt(np.diag(s2 * np.linalg.inv(J.T @ J)))
    assert dof == 2
    assert np.allclose(se, expected, rtol=1e-12)
    assert np.allclose(half, 4.302652729911275 * expected, rtol=1e-9)  # t_{0.975, 2}


def test_a_parameter_the_data_do_not_see_gets_no_interval():
    J = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    se, half, _ = intervals(J, np.array([0.1, -0.1, 0.05]))
    assert np.all(np.isinf(half))


def test_fit_recovers_known_parameters_within_their_intervals(fmu_dir, model_data, tmp_path):
    rc = main(["fit", str(SCENARIOS / "paper_experiment.toml"), str(model_data), "--out", str(tmp_path / "f"),
               "--fmu-dir", str(fmu_dir), "--param", "worm_dynamics.k=300:700",
               "--param", "pneumatics.contact_time_constant=0.05:0.5"]
              + [a for k, v in BASE.items() if k != "simulation.execution" for a in ("--set", f"{k}={v}")]
              + ["--in-process"])
    assert rc == 0
    s = json.loads((tmp_path / "f" / "fit.json").read_text())
    assert s["columns"] == COLS and "hil.seq" in s["ignored_columns"]
    for name, true in TRUE.items():
        e = s["estimates"][name]
        assert e["ci95"][0] <= true <= e["ci95"][1], (name, e)
        assert e["ci95"][1] - e["ci95"][0] < 0.5 * true  # informative, not a blanket interval
        assert not e["at_bound"]
    # the reweighting found the noise levels that were added
    for c, sigma in zip(COLS, NOISE):
        assert s["per_column"][c]["rmse"] == pytest.approx(sigma, rel=0.15)
    assert (tmp_path / "f" / "residuals.png").stat().st_size > 1000


def _labels(fig):
    """(y label of each axis, x label of each axis), in the figure's axes order."""
    return [a.get_ylabel() for a in fig.axes], [a.get_xlabel() for a in fig.axes]


def test_residual_plot_axes_carry_the_variables_units(fmu_dir):
    """residuals.png: the data/model axis and the residual axis in the variable's unit (from its FMU's
    variable table: x_cm in m, p_central in Pa), time in s, the histogram's scaled residuals in 1."""
    sc = load_scenario(SCENARIOS / "paper_experiment.toml", BASE, fmu_dir)
    assert column_units(sc, COLS) == ["m", "Pa"]
    t = np.linspace(0.0, 1.0, 50)
    Y = np.column_stack([0.01 * t, 1e4 * t])
    import matplotlib.pyplot as plt

    model = Y + np.random.default_rng(1).normal(0.0, 1.0, Y.shape) * NOISE
    fig = residual_figure(t, Y, model, COLS, np.array(NOISE), column_units(sc, COLS))
    try:
        ys, xs = _labels(fig)
        # axes order: row 0 (data, histogram), row 1 (data, histogram), then the twin residual axes
        assert ys == ["x_cm [m]", "samples", "p_central [Pa]", "samples", "residual [m]", "residual [Pa]"]
        assert xs == ["", "residual / scale [1]", "time [s]", "residual / scale [1]", "", ""]
        assert fig.axes[1].get_title() == "scaled residuals (scale 0.0002 m)"
        fig.canvas.draw()  # the legend above the data axes, not over the data's start
        r = fig.canvas.get_renderer()
        for ax in (fig.axes[0], fig.axes[2]):
            leg = ax.get_legend()
            assert leg.get_window_extent(r).y0 >= ax.get_window_extent(r).y1 - 1
            assert [t.get_text() for t in leg.get_texts()] == ["data", "fitted model",
                                                                "residual (model - data), right axis"]
    finally:
        plt.close(fig)
    fig = residual_figure(t, Y, model, COLS, np.array(NOISE))  # a unit the FMU does not declare is said so
    try:
        assert _labels(fig)[0][0] == "x_cm [no unit declared]"
    finally:
        plt.close(fig)


def test_a_fit_stopped_by_its_run_budget_says_so_and_still_plots(fmu_dir, model_data, tmp_path, capsys,
                                                                  monkeypatch):
    """--max-runs too small for least squares to converge: not "completed", exit 1 with the reason, and
    the estimates so far and the residual plots (with the columns' units) are still written."""
    seen = []

    def spy(*a, **k):
        fig = residual_figure(*a, **k)
        seen.append(_labels(fig)[0])
        return fig

    monkeypatch.setattr(fit_module, "residual_figure", spy)
    rc = main(["fit", str(SCENARIOS / "paper_experiment.toml"), str(model_data), "--out", str(tmp_path / "f"),
               "--fmu-dir", str(fmu_dir), "--param", "worm_dynamics.k=300:700",
               "--param", "pneumatics.contact_time_constant=0.05:0.5", "--max-runs", "6"]
              + [a for k, v in BASE.items() if k != "simulation.execution" for a in ("--set", f"{k}={v}")]
              + ["--in-process"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "fit: not converged: least squares stopped at its evaluation limit: the budget of 6 runs" in err
    s = json.loads((tmp_path / "f" / "fit.json").read_text())
    assert s["status"] == "not converged" and s["least_squares"]["status"] == 0 and s["runs"] <= 6
    assert set(s["estimates"]) == set(TRUE)
    assert (tmp_path / "f" / "residuals.png").stat().st_size > 1000
    assert seen == [["x_cm [m]", "samples", "p_central [Pa]", "samples", "residual [m]", "residual [Pa]"]]


def test_fit_section_and_scale(fmu_dir, model_data, tmp_path):
    """Parameters from [fit]; a fixed scale is kept; one parameter recovered from one column."""
    sc = tmp_path / "fit.toml"
    sc.write_text(f'''extends = "{SCENARIOS / 'paper_experiment.toml'}"
[components.pneumatics.parameters]
contact_time_constant = {TRUE["pneumatics.contact_time_constant"]}
[fit]
columns = ["pneumatics.p_central"]
[fit.parameters]
"worm_dynamics.k" = {{ min = 300, max = 700, start = 400 }}
[fit.scale]
"pneumatics.p_central" = "30 Pa"
''')
    ov = {k: v for k, v in BASE.items() if k != "simulation.stop_time"}
    s = run_fit(sc, model_data, tmp_path / "f", overrides=ov, fmu_dir=fmu_dir)
    e = s["estimates"]["worm_dynamics.k"]
    assert e["ci95"][0] <= TRUE["worm_dynamics.k"] <= e["ci95"][1]
    assert s["per_column"]["pneumatics.p_central"]["scale"] == 30.0
    assert len(s["passes"]) == 1


def test_no_overlap_is_a_clear_error(fmu_dir, tmp_path, capsys):
    data = tmp_path / "other.csv"
    _write(data, np.arange(5) * 0.1, ["rig.temperature"], np.ones((5, 1)))
    rc = main(["fit", str(SCENARIOS / "paper_experiment.toml"), str(data), "--out", str(tmp_path / "f"),
               "--fmu-dir", str(fmu_dir), "--param", "worm_dynamics.k=300:700"])
    err = capsys.readouterr().err
    assert rc == 2 and "do not overlap" in err and "rig.temperature" in err
    late = tmp_path / "late.csv"
    _write(late, np.array([-2.0, -1.0, -0.5]), ["worm_dynamics.x_cm"], np.zeros((3, 1)))
    with pytest.raises(ScenarioError, match="do not overlap in time"):
        run_fit(SCENARIOS / "paper_experiment.toml", late, tmp_path / "g", [FitParam("worm_dynamics.k", 300, 700)],
                fmu_dir=fmu_dir)
    assert not (tmp_path / "f").exists()


def test_param_syntax_errors():
    assert parse_param("pneumatics.p_contact=0.5 psi:1 psi").hi == pytest.approx(6894.757293168361)
    for bad in ("worm_dynamics.k", "worm_dynamics.k=700:300", "worm_dynamics.k=a:b"):
        with pytest.raises(CosimError, match="--param"):
            parse_param(bad)


def test_bad_data_and_ranges_are_one_line_errors(fmu_dir, tmp_path, capsys):
    """Non-UTF-8 data, a NaN in a fitted column, a range outside the variable's bounds and a
    non-positive --max-runs: one line, exit 2, nothing written."""
    sc = str(SCENARIOS / "paper_experiment.toml")
    good = tmp_path / "good.csv"
    _write(good, np.arange(5) * 0.1, ["worm_dynamics.x_cm"], np.zeros((5, 1)))
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"time,worm_dynamics.x_cm\n0,\xff\xfe\n")
    nan = tmp_path / "nan.csv"
    _write(nan, np.arange(5) * 0.1, ["worm_dynamics.x_cm"], np.array([[0.0], [0.0], [np.nan], [0.0], [0.0]]))
    cases = [(binary, ["--param", "worm_dynamics.k=300:700"], "not a UTF-8"),
             (nan, ["--param", "worm_dynamics.k=300:700"], "non-finite value"),
             (good, ["--param", "worm_dynamics.k=-1000:700"], "declared bounds")]
    for data, extra, word in cases:
        rc = main(["fit", sc, str(data), "--out", str(tmp_path / "f"), "--fmu-dir", str(fmu_dir)] + extra)
        err = capsys.readouterr().err
        assert rc == 2 and word in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, (word, err)
    assert not (tmp_path / "f").exists()
    with pytest.raises(SystemExit) as exc:  # argparse: usage and the one-line reason
        main(["fit", sc, str(good), "--out", str(tmp_path / "f"), "--param", "worm_dynamics.k=300:700",
              "--max-runs", "0"])
    assert exc.value.code == 2 and "--max-runs: 0 must be at least 1" in capsys.readouterr().err
    assert not (tmp_path / "f").exists()
