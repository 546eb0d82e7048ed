"""The generic plots say what they show: units on the axes, legends beside the data, titles that fit
and say the runs' length, tick labels that do not overlap (read from the figure objects)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from orchestrator import run_scenario
from orchestrator.analysis import sweeps, timeseries
from orchestrator.recorder import Result
from orchestrator.scenario import load_scenario
from orchestrator.sweep import run_sweep
from tests.conftest import SCENARIOS


def _extent(artist, fig):
    return artist.get_window_extent(fig.canvas.get_renderer())


def test_signals_png_has_one_axes_per_unit_labelled_and_the_legend_beside_it(fmu_dir, tmp_path):
    import matplotlib.pyplot as plt

    run_scenario(SCENARIOS / "smoke.toml", tmp_path, fmu_dir=fmu_dir, overrides={"simulation.stop_time": 0.2},
                 plots=False)
    result = Result.from_csv(tmp_path / "results.csv")
    sc = load_scenario(SCENARIOS / "smoke.toml", None, fmu_dir)
    fig = timeseries.signals_figure(result, sc)
    try:
        fig.canvas.draw()
        labels = [a.get_ylabel() for a in fig.axes]
        assert labels == ["[m]", "[m/s]", "[Pa]", "[N]", "[1 (dimensionless)]", "[no unit declared]"]
        for ax in fig.axes:  # every signal in the axes of its own unit
            unit = ax.get_ylabel()[1:-1]
            for line in ax.get_lines():
                assert timeseries.unit_label(timeseries.unit_of(sc, line.get_label())) == unit, line.get_label()
            assert _extent(ax.get_legend(), fig).x0 >= _extent(ax, fig).x1  # beside the axes, not over it
        duties = {l.get_label() for l in fig.axes[4].get_lines()}
        assert {"controller.duty_rear", "controller.duty_central", "controller.duty_front"} <= duties
        assert {l.get_label() for l in fig.axes[2].get_lines()} >= {"pneumatics.p_central", "controller.p_ref_central"}
        assert fig.axes[-1].get_xlabel() == "time [s]"
        plotted = sum(len(a.get_lines()) for a in fig.axes)
        assert plotted == len(result.columns) - 1  # none dropped
    finally:
        plt.close(fig)



def test_a_runs_set_changes_are_in_its_plot_title_shortened_when_many(fmu_dir, tmp_path, monkeypatch, capsys):
    """`worm-cosim run smoke.toml --set ...`: signals.png's title names the scenario and the changes
    (as given, --in-process left out: same bits), so two plots of one scenario are told apart; many
    changes are shortened to the first three and a count; no change, no second line."""
    import matplotlib.pyplot as plt

    from orchestrator import analysis
    from orchestrator.cli import main

    titles = []
    figure = timeseries.signals_figure

    def kept(result, scenario):
        fig = figure(result, scenario)
        fig.canvas.draw()
        sup = fig._suptitle
        box, inside = _extent(sup, fig), fig.bbox
        assert inside.x0 <= box.x0 and box.x1 <= inside.x1 and box.y1 <= inside.y1, (box, inside)
        assert all(_extent(ax, fig).y1 <= box.y0 for ax in fig.axes), "the title overlaps an axes"
        titles.append(sup.get_text())
        return fig
    monkeypatch.setattr(timeseries, "signals_figure", kept)
    monkeypatch.setenv("WORM_PLOT_WORKER", "0")   # drawn here, where the figure is looked at
    base = ["run", str(SCENARIOS / "smoke.toml"), "--fmu-dir", str(fmu_dir), "--in-process",
            "--set", "simulation.stop_time=0.05"]
    assert main(base + ["--out", str(tmp_path / "a"), "--set", "pneumatics.supply_stall_pressure=2.5 psi"]) == 0
    assert main(base + ["--out", str(tmp_path / "b"), "--set", "pneumatics.supply_stall_pressure=3 psi"]) == 0
    capsys.readouterr()
    assert titles == ["smoke\n--set simulation.stop_time=0.05, pneumatics.supply_stall_pressure=2.5 psi",
                      "smoke\n--set simulation.stop_time=0.05, pneumatics.supply_stall_pressure=3 psi"]
    assert (tmp_path / "a" / "signals.png").is_file() and (tmp_path / "b" / "signals.png").is_file()
    many = {"simulation.execution": "in-process", "simulation.stop_time": 0.05, "controller.ff_bias": 1.5,
            "controller.ff_amplitude": "2 N", "worm_dynamics.friction_model": "coulomb_stribeck_long_name",
            "worm_dynamics.m1": 0.1}
    sc = SimpleNamespace(name="smoke", overrides=many)
    assert analysis.with_changes("t", sc) == "t\n--set simulation.stop_time=0.05, controller.ff_bias=1.5 (+3 more)"
    assert analysis.changes_text(SimpleNamespace(overrides={k: 1 for k in "abcdefgh"})) == \
        "--set a=1, b=1, c=1 (+5 more)"
    long = {f"worm_dynamics.x{i}_start": 0.01 for i in range(3)}   # the third would not fit in 80 characters
    assert analysis.changes_text(SimpleNamespace(overrides=long)) == \
        "--set worm_dynamics.x0_start=0.01, worm_dynamics.x1_start=0.01 (+1 more)"
    assert all(len(analysis.changes_text(SimpleNamespace(overrides=o))) <= analysis.TITLE_CHARS
               for o in (many, long, {k: 1 for k in "abcdefgh"}))
    sc.overrides = {"worm_dynamics.friction_model": "x" * 40, "controller.on": True}
    assert analysis.changes_text(sc) == f"--set worm_dynamics.friction_model={'x' * 21}..., controller.on=true"
    assert analysis.with_changes("t", SimpleNamespace(overrides={"simulation.execution": "in-process"})) == "t"
    assert load_scenario(SCENARIOS / "smoke.toml", None, fmu_dir).overrides == {}
    plt.close("all")


def _sweep_scenario(kind="heatmap", title=None):
    plot = {"kind": kind, "x": "controller.protrusion_time", "y": "controller.stance_time", "z": "worm_dynamics.x_cm"}
    if title:
        plot["title"] = title
    return SimpleNamespace(sweep={"plot": plot}, stop_time=3.0, start_time=0.0, name="paper_experiment",
                           description="Paper experiment (Sections V-VI, Table I, Fig. 8, Fig. 9): PID gait on "
                                       "the pneumatic plant, 75 s")


def _rows(xs, ys):
    rng = np.random.default_rng(0)
    return [{"controller.protrusion_time": repr(float(x)), "controller.stance_time": repr(float(y)),
             "worm_dynamics.x_cm": repr(float(rng.uniform(0.015, 0.017))), "status": "ok"} for x, y in zip(xs, ys)]


def _no_overlap(fig, labels):
    boxes = [_extent(t, fig) for t in labels if t.get_visible() and t.get_text()]
    boxes.sort(key=lambda b: b.x0)
    return all(a.x1 <= b.x0 for a, b in zip(boxes, boxes[1:]))


def test_lhs_heatmap_title_fits_says_the_runs_length_and_ticks_do_not_overlap():
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(1)  # a Latin hypercube's 8 scattered points (1.63105, 1.73248, ...)
    xs = (rng.permutation(8) + rng.uniform(size=8)) / 8 * 0.8 + 1.2
    ys = (rng.permutation(8) + rng.uniform(size=8)) / 8 + 2.0
    fig = sweeps.sweep_figure(_rows(xs, ys), _sweep_scenario())
    try:
        fig.canvas.draw()
        ax = fig.axes[0]
        title = ax.get_title()
        assert "runs of 3 s" in title and "75 s" not in title
        t, f = _extent(ax.title, fig), fig.bbox
        assert t.x0 >= f.x0 and t.x1 <= f.x1 and t.y1 <= f.y1  # not clipped
        # each point drawn where it is (a grid image would put the i-th value's cell at i * spacing)
        assert np.array_equal(np.asarray(ax.collections[0].get_offsets()), np.column_stack([xs, ys]))
        assert _no_overlap(fig, ax.get_xticklabels())
        assert all(len(l.get_text().replace("−", "-").lstrip("-").replace(".", "")) <= 4
                   for l in ax.get_xticklabels() if l.get_text())
    finally:
        plt.close(fig)


def test_grid_heatmap_ticks_have_three_significant_digits_and_a_title_with_stop_time_is_kept():
    import matplotlib.pyplot as plt

    gx, gy = np.meshgrid(np.linspace(1.2, 2.0, 4) + 1e-5 / 3, np.linspace(2.0, 3.0, 3))
    sc = _sweep_scenario(title="displacement after {stop_time:g} s")
    fig = sweeps.sweep_figure(_rows(gx.ravel(), gy.ravel()), sc)
    try:
        fig.canvas.draw()
        ax = fig.axes[0]
        assert [l.get_text() for l in ax.get_xticklabels()] == ["1.2", "1.47", "1.73", "2"]
        assert ax.get_title() == "displacement after 3 s"
        assert _no_overlap(fig, ax.get_xticklabels())
    finally:
        plt.close(fig)


@pytest.mark.parametrize("swept, text", [((2.0, 2.0), "runs of 2 s"), ((2.0, 5.0), "runs of 2 to 5 s")])
def test_the_runs_length_follows_a_swept_stop_time(swept, text):
    rows = [{"simulation.stop_time": repr(v)} for v in swept]
    assert sweeps.run_length_text(rows, _sweep_scenario()) == text


SWEPT = f'''extends = "{SCENARIOS / 'paper_experiment.toml'}"
[simulation]
stop_time = 2
[sweep]
kind = "grid"
[sweep.parameters]
"controller.protrusion_time" = [1.0, 1.6]
"controller.p_ref_central_2" = ["2.5 psi", "3 psi"]
[sweep.outputs]
final = ["worm_dynamics.x1"]
'''


@pytest.mark.parametrize("kind", ["curve", "heatmap"])
def test_a_sweeps_plot_names_the_sweep_and_its_set_changes_with_units_on_axes_and_legend(
        fmu_dir, tmp_path, kind):
    """A [sweep.plot] without a title: the title names the sweep (scenario name, "sweep of Z over X,
    GROUP"), not the base scenario's description, with the runs' length and the --set changes on a
    line of their own; axes say the FMU's unit, pressures in psi (as the experiment's plots); the
    groups' legend says each value in ~4 significant digits and its unit, not the SI float."""
    import matplotlib.pyplot as plt

    from orchestrator.sweep import read_table

    axis = "group" if kind == "curve" else "y"
    src = tmp_path / "swept.toml"
    src.write_text(SWEPT + f'[sweep.plot]\nkind = "{kind}"\nz = "worm_dynamics.x1"\n'
                   + (f'x = "controller.protrusion_time"\n{axis} = "controller.p_ref_central_2"\n' if kind == "curve"
                      else f'x = "controller.p_ref_central_2"\n{axis} = "controller.protrusion_time"\n'))
    changes = {"controller.p_ref_rear_2": "1.3 psi", "simulation.execution": "in-process"}
    table = run_sweep(src, tmp_path / "out", workers=1, fmu_dir=fmu_dir, overrides=changes)
    sc = load_scenario(src, changes, fmu_dir)
    rows = read_table(table)
    assert {float(r["controller.p_ref_central_2"]) for r in rows} == {2.5 * 6894.757293168361, 3 * 6894.757293168361}
    fig = sweeps.sweep_figure(rows, sc)
    try:
        fig.canvas.draw()
        ax = fig.axes[0]
        title = ax.get_title()
        head, _, tail = title.partition("\n--set ")
        over = ("controller.protrusion_time, controller.p_ref_central_2" if kind == "curve"
                else "controller.p_ref_central_2, controller.protrusion_time")
        assert head.replace("\n", " ") == f"paper_experiment: sweep of worm_dynamics.x1 over {over} (runs of 2 s)"
        assert tail == "controller.p_ref_rear_2=1.3 psi", title   # --in-process: same bits, not named
        assert "Paper experiment" not in title and "75 s" not in title
        t, f = _extent(ax.title, fig), fig.bbox
        assert t.x0 >= f.x0 and t.x1 <= f.x1 and t.y1 <= f.y1  # not clipped
        if kind == "curve":
            assert ax.get_xlabel() == "controller.protrusion_time [s]"
            assert ax.get_ylabel() == "worm_dynamics.x1 [m]"
            assert [t.get_text() for t in ax.get_legend().get_texts()] == [
                "controller.p_ref_central_2 = 2.5 psi", "controller.p_ref_central_2 = 3 psi"]
        else:
            assert ax.get_xlabel() == "controller.p_ref_central_2 [psi]"
            assert ax.get_ylabel() == "controller.protrusion_time [s]"
            assert [l.get_text() for l in ax.get_xticklabels()] == ["2.5", "3"]
            assert fig.axes[1].get_ylabel() == "worm_dynamics.x1 [m]"   # the colour bar
    finally:
        plt.close(fig)
    # a title of the scenario's own is kept, and followed by the changes too
    sc.sweep["plot"]["title"] = "x1 after {stop_time:g} s"
    fig = sweeps.sweep_figure(rows, sc)
    try:
        assert fig.axes[0].get_title() == "x1 after 2 s\n--set controller.p_ref_rear_2=1.3 psi"
    finally:
        plt.close(fig)


def test_a_sweeps_legend_values_have_four_significant_digits_and_names_stay_names():
    sc = SimpleNamespace(components={})
    assert sweeps.value_text(sc, "controller.ff_bias", "20684.271879505082") == "2.068e+04"
    assert sweeps.value_text(sc, "simulation.stop_time", "0.30000000000000004") == "0.3 s"
    assert sweeps.value_text(sc, "worm_dynamics.friction_model", "coulomb") == "coulomb"
