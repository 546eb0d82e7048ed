"""The closed-loop batch engine records signals as the Master does: per point a Result equal bit for
bit, column for column, to ``run_scenario``'s through the FMU binaries."""
from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import SCENARIOS

POINTS = [{"controller.protrusion_time": 1.6, "controller.stance_time": 2.4},
          {"controller.protrusion_time": 0.25, "controller.stance_time": 0.5,
           "controller.p_ref_central_2": "2.6 psi", "controller.p_ref_central_3": "2.6 psi"},
          {"controller.protrusion_time": 0.35, "controller.stance_time": 0.45, "controller.kp_central": 7e-4}]
# recorded inputs, driven by connections (the value last set) and not (a parameter's value)
EXTRA = ["controller.p_central_meas", "worm_dynamics.f_a", "pneumatics.elongation", "worm_dynamics.stuck1"]


def _scenarios(fmu_dir, pwm, interval, stop_time=0.8):
    from orchestrator.sweep import point_scenario

    out = []
    for p in POINTS:
        sc = point_scenario(SCENARIOS / "paper_experiment.toml", p,
                            {"simulation.stop_time": stop_time, "pneumatics.pwm_mode": pwm}, fmu_dir)
        sc.record += [tuple(s.split(".", 1)) for s in EXTRA if tuple(s.split(".", 1)) not in sc.record]
        if interval is not None:
            sc.record_interval = interval
        out.append(sc)
    return out


@pytest.mark.parametrize("pwm,interval", [("averaged", None), ("resolved", None), ("resolved", 7e-3)])
def test_recorded_batch_equals_run_scenario_through_the_binaries_column_for_column(fmu_dir, pwm, interval):
    from orchestrator import run_scenario
    from orchestrator.batch import run_scenarios

    got = run_scenarios(_scenarios(fmu_dir, pwm, interval), ["worm_dynamics.x1"], record=True)
    assert len(got) == len(POINTS)
    for j, (sc, (finals, res)) in enumerate(zip(_scenarios(fmu_dir, pwm, interval), got)):
        assert sc.execution == "binary"
        want = run_scenario(sc, None, keep=True, write_csv=False, plots=False, analysis=False)
        assert res.columns == want.columns and res.columns[0] == "time"
        assert len(res.columns) == 1 + len(sc.record) > 25
        assert res.data.shape == want.data.shape and res.data.flags.c_contiguous
        for col in want.columns:  # the same bits (-0.0 and 0.0 differ), every row
            assert res[col].tobytes() == want[col].tobytes(), (j, col)
        if interval is None:  # the last row is the final state (with 7 ms it is at 798 ms of 800)
            assert finals["worm_dynamics.x1"] == want.final("worm_dynamics.x1")
        else:
            assert res.time[-1] == 0.798 and len(res.time) == 1 + 800 // 7
    rows = [r for _, r in got]
    # the points differ where the recording matters: phases, strides, recorded inputs
    assert len({tuple(r["controller.gait_phase"]) for r in rows}) == len(POINTS)
    assert len({r["controller.p_central_meas"].tobytes() for r in rows}) == len(POINTS)
    assert len(set(rows[1]["controller.gait_phase"].tolist())) == 4


def test_run_batch_records_and_a_generation_too_large_for_the_limit_is_split(fmu_dir, monkeypatch):
    import orchestrator.batch as batch

    src = SCENARIOS / "paper_experiment.toml"
    ov = {"simulation.stop_time": 0.3, "pneumatics.pwm_mode": "averaged"}
    pts = [{k: v for k, v in p.items()} for p in POINTS]
    whole = batch.run_batch(src, pts, ["controller.stride_count"], ov, fmu_dir, record=EXTRA)
    groups = []
    real = batch.run_closed_loop_group
    monkeypatch.setattr(batch, "run_closed_loop_group", lambda p, *a, **kw: groups.append(len(p)) or real(p, *a, **kw))
    rows = batch.record_rows(300, 1) * len(whole[0][1].columns) * 8
    monkeypatch.setattr(batch, "RECORD_LIMIT_BYTES", 2 * rows + 1)  # two points a batch
    split = batch.run_batch(src, pts, ["controller.stride_count"], ov, fmu_dir, record=EXTRA)
    assert groups == [2, 1]
    for (fa, ra), (fb, rb) in zip(whole, split):
        assert fa == fb and ra.columns == rb.columns and ra.data.tobytes() == rb.data.tobytes()
    cols = whole[0][1].columns  # the scenario's own, then the extra ones it lacks (stuck1 it has)
    assert cols[-3:] == EXTRA[:3] and cols.count("worm_dynamics.stuck1") == 1


def test_recording_is_refused_for_section_iii_with_the_reason(fmu_dir):
    from orchestrator.batch import run_scenarios
    from orchestrator.errors import ScenarioError
    from orchestrator.scenario import load_scenario

    sc = load_scenario(SCENARIOS / "fig4a.toml", {"simulation.stop_time": 0.1}, fmu_dir)
    with pytest.raises(ScenarioError, match="closed loop only"):
        run_scenarios([sc], [], record=True)


def test_a_recorded_input_is_the_value_last_set_even_if_its_source_changes_in_place():
    from orchestrator.batch import _recording

    class Model:
        pass

    src, dst = Model(), Model()
    src.y = np.array([1.0, 2.0])
    models, feeds = {"a": src, "b": dst}, {"a": [], "b": [("u", src, "y")]}

    def feed(comp):
        for dv, sm, sv in feeds[comp]:
            setattr(models[comp], dv, getattr(sm, sv))

    feed_and_keep, rec, data = _recording(models, feeds, feed, ["b.u", "a.y", "b.k"], 2, 1, 1)
    dst.k = 5  # an input nothing drives: its value, as a float
    feed_and_keep("a")
    feed_and_keep("b")
    rec(0, 0.0)
    src.y[:] = [3.0, 4.0]  # the source's array changed in place after the input was set
    rec(1, 1e-3)
    assert data.shape == (2, 2, 4)
    assert data[:, 1].tolist() == [[1e-3, 1.0, 3.0, 5.0], [1e-3, 2.0, 4.0, 5.0]]
