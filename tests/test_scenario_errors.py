"""Scenario files with mistakes get errors that name the file, the line and the fix."""
from __future__ import annotations

import pytest

from orchestrator import ScenarioError, load_scenario
from tests.conftest import SCENARIOS

BASE = (SCENARIOS / "fig4a.toml").read_text()


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def err(tmp_path, fmu_dir, text):
    with pytest.raises(ScenarioError) as e:
        load_scenario(write(tmp_path, text), fmu_dir=fmu_dir)
    return str(e.value)


def line_of(text, needle):
    return next(i for i, l in enumerate(text.splitlines(), 1) if needle in l)


def test_the_shipped_scenario_loads(fmu_dir):
    sc = load_scenario(SCENARIOS / "fig4a.toml", fmu_dir=fmu_dir)
    assert sc.order == ["controller", "worm_dynamics"] and sc.n_steps == 60000
    assert sc.components["controller"].parameters["phi"] == pytest.approx(0.4 * 3.141592653589793)
    assert sc.components["worm_dynamics"].parameters["friction_model"] == 1


def test_misspelt_connection_variable_names_file_line_component_and_closest_match(tmp_path, fmu_dir):
    text = BASE.replace('to = "worm_dynamics.mu1"', 'to = "worm_dynamics.muu1"')
    msg = err(tmp_path, fmu_dir, text)
    line = line_of(text, 'from = "controller.mu1"')
    assert f"s.toml:{line}:" in msg
    assert "'worm_dynamics'" in msg and "'muu1'" in msg and "did you mean 'mu1'" in msg


def test_unknown_component_in_connection(tmp_path, fmu_dir):
    msg = err(tmp_path, fmu_dir, BASE.replace('from = "controller.f_a"', 'from = "controler.f_a"'))
    assert "no component 'controler'" in msg and "did you mean 'controller'" in msg


def test_unknown_parameter_and_its_line(tmp_path, fmu_dir):
    text = BASE.replace("ff_amplitude = 19.0", "ff_amplitud = 19.0")
    msg = err(tmp_path, fmu_dir, text)
    assert f":{line_of(text, 'ff_amplitud =')}:" in msg and "did you mean 'ff_amplitude'" in msg


def test_negative_mass_is_refused_with_its_bound(tmp_path, fmu_dir):
    text = BASE.replace("m1 = 0.2", "m1 = -0.2")
    msg = err(tmp_path, fmu_dir, text)
    assert "worm_dynamics.m1 = -0.2 is outside its bounds [1e-06, inf] kg" in msg
    assert f":{line_of(text, 'm1 = -0.2')}:" in msg


def test_units_at_the_edge_are_converted_once_and_checked(tmp_path, fmu_dir):
    sc = load_scenario(write(tmp_path, BASE.replace("m1 = 0.2", 'm1 = "200 g"')), fmu_dir=fmu_dir)
    assert sc.components["worm_dynamics"].parameters["m1"] == pytest.approx(0.2)
    msg = err(tmp_path, fmu_dir, BASE.replace("m1 = 0.2", 'm1 = "3 psi"'))
    assert "m1 = '3 psi' is in Pa, but the variable is in kg" in msg
    msg = err(tmp_path, fmu_dir, BASE.replace("m1 = 0.2", 'm1 = "3 stone"'))
    assert "unknown unit 'stone'" in msg and "did you mean" not in msg
    msg = err(tmp_path, fmu_dir, BASE.replace("m1 = 0.2", 'm1 = "200 gg"'))  # a typo: the nearest units named
    assert "unknown unit 'gg' in '200 gg' (did you mean 'g'" in msg


def test_unknown_mode_name(tmp_path, fmu_dir):
    msg = err(tmp_path, fmu_dir, BASE.replace('friction_model = "paper"', 'friction_model = "papr"'))
    assert "not one of coulomb, paper" in msg and "did you mean 'paper'" in msg


def test_connection_type_and_direction_checks(tmp_path, fmu_dir):
    text = BASE.replace('to = "worm_dynamics.f_a"', 'to = "worm_dynamics.x1"')
    assert "is an output, not an input" in err(tmp_path, fmu_dir, text)
    text = BASE.replace('from = "controller.f_a"', 'from = "controller.ff_bias"')
    assert "is a parameter, not an output" in err(tmp_path, fmu_dir, text)
    text = BASE.replace('from = "controller.mu1"', 'from = "controller.f_a"')
    assert "unit mismatch, N -> 1" in err(tmp_path, fmu_dir, text)


def test_missing_fmu_says_how_to_build(tmp_path, fmu_dir):
    msg = err(tmp_path, fmu_dir, BASE.replace('fmu = "controller"', 'fmu = "controllr"'))
    assert "not found" in msg and "worm-cosim build" in msg


def test_toml_syntax_error_has_a_line(tmp_path, fmu_dir):
    text = BASE.replace("k = 200.0", "k = = 200.0")
    msg = err(tmp_path, fmu_dir, text)
    assert f":{line_of(text, 'k = = 200.0')}:" in msg and "not valid TOML" in msg


def test_unknown_section_and_simulation_keys(tmp_path, fmu_dir):
    assert "unknown section [recrod]" in err(tmp_path, fmu_dir, BASE.replace("[record]", "[recrod]"))
    msg = err(tmp_path, fmu_dir, BASE.replace("step_size = 1e-3", "stepsize = 1e-3"))
    assert "unknown key simulation.stepsize" in msg and "did you mean 'step_size'" in msg
    msg = err(tmp_path, fmu_dir, BASE.replace('algorithm = "gauss-seidel"', 'algorithm = "newton"'))
    assert "not one of gauss-seidel, jacobi" in msg


def test_record_signal_typo(tmp_path, fmu_dir):
    msg = err(tmp_path, fmu_dir, BASE.replace('"worm_dynamics.x_cm"', '"worm_dynamics.xcm"'))
    assert "record signal 'worm_dynamics.xcm'" in msg and "did you mean 'x_cm'" in msg


def test_overrides_are_checked_like_the_file(fmu_dir):
    with pytest.raises(ScenarioError, match="no component 'body'"):
        load_scenario(SCENARIOS / "fig4a.toml", {"body.m1": 1.0}, fmu_dir=fmu_dir)
    sc = load_scenario(SCENARIOS / "fig4a.toml", {"controller.phi": "90 deg", "simulation.stop_time": 2.0},
                       fmu_dir=fmu_dir)
    assert sc.components["controller"].parameters["phi"] == pytest.approx(3.141592653589793 / 2)
    assert sc.n_steps == 2000


def test_extends_merges_and_derives_order(tmp_path, fmu_dir):
    p = write(tmp_path, f'extends = "{SCENARIOS / "fig4a.toml"}"\n[simulation]\nname = "child"\nstop_time = 1.0\n'
                        f'order = ["controller", "worm_dynamics"]\n')
    sc = load_scenario(p, fmu_dir=fmu_dir)
    assert sc.name == "child" and sc.n_steps == 1000 and len(sc.connections) == 3
    text = BASE.replace('order = ["controller", "worm_dynamics"]\n', "")
    assert load_scenario(write(tmp_path, text, "o.toml"), fmu_dir=fmu_dir).order == ["controller", "worm_dynamics"]


def test_booleans_are_not_numbers(tmp_path, fmu_dir):
    assert "worm_dynamics.m1 is Real in kg; got true" in err(tmp_path, fmu_dir, BASE.replace("m1 = 0.2", "m1 = true"))


def test_a_bad_set_blames_the_command_line_not_the_file(fmu_dir):
    with pytest.raises(ScenarioError) as e:
        load_scenario(SCENARIOS / "fig4a.toml", {"controller.phii": 1}, fmu_dir=fmu_dir)
    assert str(e.value).startswith("--set controller.phii=1: ") and "did you mean 'phi'" in str(e.value)
    with pytest.raises(ScenarioError) as e:
        load_scenario(SCENARIOS / "fig4a.toml", {"worm_dynamics.m1": -1.0}, fmu_dir=fmu_dir)
    assert str(e.value).startswith("--set worm_dynamics.m1=-1.0: ")
