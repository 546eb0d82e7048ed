"""The closed-loop batch engine's C forms (``orchestrator/batch_kernels.py``): taken when available,
the same bits as the numpy path and the FMU binaries, and said when they are not available."""
from __future__ import annotations

import numpy as np
import pytest

from tests.test_batch_closed_loop import FINALS, SURFACE, _closed_loop_sweep


def _group(sc, fmu_dir, pwm):
    """The four points of ``_closed_loop_sweep`` through ``run_closed_loop_group`` (0.3 s)."""
    from fmus.common.vartable import PSI
    from orchestrator.batch import _params, run_closed_loop_group
    from orchestrator.scenario import load_scenario

    scenario = load_scenario(sc, {"simulation.stop_time": 0.3, "pneumatics.pwm_mode": pwm}, fmu_dir)
    base = {c: _params(scenario, c) for c in ("controller", "pneumatics", "worm_dynamics")}
    params = []
    for pt, st, pc in ((1.6, 2.4, 3.0), (0.35, 0.5, 2.6), (0.5, 0.45, 3.2), (0.25, 0.6, 3.0)):
        p = {c: dict(v) for c, v in base.items()}
        p["controller"].update(protrusion_time=pt, stance_time=st, p_ref_central_2=pc * PSI, p_ref_central_3=pc * PSI)
        params.append(p)
    out = run_closed_loop_group(params, list(FINALS), scenario.step_size, scenario.n_steps, scenario.start_time)
    return {f: np.asarray(v, dtype=float) for f, v in out.items()}


@pytest.mark.parametrize("pwm", ["averaged", "resolved"])
def test_the_batch_steps_the_plant_through_its_c_forms_with_the_numpy_paths_bits(fmu_dir, tmp_path, monkeypatch,
                                                                                 pwm):
    from orchestrator import batch_kernels

    hooks = batch_kernels.plant()
    assert set(hooks) == {"_rk4_arrays", "_three_arrays", "_end_arrays", "_duty_arrays", "_reading_arrays",
                          "_resolved_arrays"}, batch_kernels.reason()
    calls = dict.fromkeys(hooks, 0)

    def spy(name, kernel):
        def call(*args):
            calls[name] += 1
            return kernel(*args)
        return call

    monkeypatch.setattr(batch_kernels, "_plant", {n: spy(n, k) for n, k in hooks.items()})
    sc = _closed_loop_sweep(tmp_path, SURFACE, pwm=pwm)
    c_path = _group(sc, fmu_dir, pwm)
    # averaged PWM: all substeps in one _rk4 call; resolved: carrier and substeps in one _resolved_substeps call
    steps = {"_rk4_arrays": 300, "_duty_arrays": 300, "_resolved_arrays": 0} if pwm == "averaged" else \
        {"_rk4_arrays": 0, "_duty_arrays": 0, "_resolved_arrays": 300}
    assert calls["_end_arrays"] == 300 and calls["_three_arrays"] == 300 and calls["_reading_arrays"] > 0
    assert {n: calls[n] for n in steps} == steps
    monkeypatch.setenv(batch_kernels.ENV, "0")
    assert batch_kernels.plant() == {} and batch_kernels.path() == "numpy: WORM_BATCH_C=0"
    numpy_path = _group(sc, fmu_dir, pwm)
    for f in FINALS:
        assert c_path[f].tobytes() == numpy_path[f].tobytes(), f  # the same bits


def test_a_sweep_without_the_c_forms_says_the_plant_steps_in_numpy(fmu_dir, tmp_path, monkeypatch, capsys):
    from orchestrator import batch_kernels
    from orchestrator.cli import main

    sc = _closed_loop_sweep(tmp_path, stop_time=0.02)
    assert main(["sweep", str(sc), "--out", str(tmp_path / "a"), "--workers", "1", "--fmu-dir", str(fmu_dir)]) == 0
    err = capsys.readouterr().err
    assert "numpy, not its C forms" not in err
    assert ("sweep: batch engine (points stepped together: numpy arrays and the C forms of the plant's, the body's "
            "and the controller's functions, bit-identical to the FMUs") in err, err
    monkeypatch.setenv(batch_kernels.ENV, "0")
    assert main(["sweep", str(sc), "--out", str(tmp_path / "b"), "--workers", "1", "--fmu-dir", str(fmu_dir)]) == 0
    err = capsys.readouterr().err
    # the engine's line says what runs: no C forms, and why (not a line that contradicts the next)
    assert ("sweep: batch engine (points stepped together: numpy arrays, not the C forms (WORM_BATCH_C=0), "
            "bit-identical to the FMUs") in err, err
    assert "C forms of" not in err, err
    assert "sweep: the closed loop's plant steps in numpy, not its C forms (WORM_BATCH_C=0)" in err, err


@pytest.mark.parametrize("value", ["0", "off", "OFF", "False", "no", " No "])
def test_the_c_forms_are_turned_off_by_0_off_false_or_no_in_any_case(monkeypatch, capsys, value):
    from orchestrator import batch_kernels

    monkeypatch.setenv(batch_kernels.ENV, value)
    assert batch_kernels.plant() == {} and batch_kernels.body() is None and batch_kernels.controller() is None
    assert batch_kernels.path() == f"numpy: WORM_BATCH_C={value.strip()}"
    assert batch_kernels.body_path() == batch_kernels.controller_path() == f"numpy: WORM_BATCH_C={value.strip()}"
    assert batch_kernels.what_runs() == f"numpy arrays, not the C forms (WORM_BATCH_C={value.strip()})"
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("value", ["", "1", "on", "TRUE", "yes"])
def test_the_c_forms_stay_on_for_1_on_true_yes_or_unset(monkeypatch, capsys, value):
    from orchestrator import batch_kernels

    monkeypatch.setenv(batch_kernels.ENV, value)
    assert batch_kernels.plant() and batch_kernels.path() == "C forms", batch_kernels.reason()
    assert batch_kernels.what_runs(coulomb=False) == ("numpy arrays and the C forms of the plant's and the "
                                                      "controller's functions")
    assert capsys.readouterr().err == ""


def test_an_unrecognised_worm_batch_c_warns_once_naming_the_value(monkeypatch, capsys):
    from orchestrator import batch_kernels

    monkeypatch.setattr(batch_kernels, "_warned", set())
    monkeypatch.setenv(batch_kernels.ENV, "nope")
    assert batch_kernels.plant() and batch_kernels.body() is not None  # still on
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "warning: WORM_BATCH_C='nope' is not one of 0/off/false/no" in err, err
    batch_kernels.controller()
    assert capsys.readouterr().err == ""  # once


def test_without_a_compiler_the_batch_falls_back_to_numpy_and_says_why(monkeypatch):
    from fmus.common import c_form
    from orchestrator import batch_kernels

    monkeypatch.setattr(batch_kernels, "_plant", None)
    monkeypatch.setattr(c_form, "compile", lambda fn, ints=(), probes=None: None)
    monkeypatch.setattr(c_form, "reason", lambda: "no C compiler found (cc/gcc)")
    assert batch_kernels.plant() == {}
    assert batch_kernels.path() == "numpy: no C compiler found (cc/gcc)"


def test_a_model_function_outside_the_translatable_subset_falls_back_to_numpy_and_says_which(monkeypatch):
    from fmus.common import c_form
    from orchestrator import batch_kernels

    def refuse(fn, ints=(), probes=None):
        raise c_form.TranslationError(f"{fn.__name__} (model.py:12): a while loop")

    monkeypatch.setattr(batch_kernels, "_plant", None)
    monkeypatch.setattr(batch_kernels, "_body", None)
    monkeypatch.setattr(c_form, "compile", refuse)
    assert batch_kernels.plant() == {}
    assert batch_kernels.path() == "numpy: no C form of _rk4: _rk4 (model.py:12): a while loop"
    assert batch_kernels.body() is None
    assert batch_kernels.body_reason() == "no C form of _coulomb_pair: _coulomb_pair (model.py:12): a while loop"
