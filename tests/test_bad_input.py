"""Bad input on every command: one line naming what, where and how to fix; exit 2; nothing claims success.

The property-based test generates malformed scenario files and ``--set`` values (hypothesis) and runs
the real CLI on them; the explicit cases below are the items of issue 11, one each.
"""
from __future__ import annotations

import io
import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from orchestrator.cli import main

from .conftest import SCENARIOS

BASE = """[simulation]
name = "tiny"
step_size = 1e-3
stop_time = 0.02
order = ["controller", "worm_dynamics"]

[components.controller]
fmu = "controller"
[components.controller.parameters]
mode = "feedforward"
ff_amplitude = 10.0
phi = "0.4 pi rad"

[components.worm_dynamics]
fmu = "worm_dynamics"
[components.worm_dynamics.parameters]
friction_model = "paper"
k = 200.0

[[connections]]
from = "controller.f_a"
to = "worm_dynamics.f_a"
[[connections]]
from = "controller.mu1"
to = "worm_dynamics.mu1"
[[connections]]
from = "controller.mu2"
to = "worm_dynamics.mu2"

[record]
signals = ["worm_dynamics.x1", "controller.f_a"]
interval = 1e-3

[analysis]
kind = "timeseries"
"""

# (TOML line to replace, or None to append in its table) -> key = value lines a user might write
KEYS = {
    "step_size = 1e-3": "step_size", "stop_time = 0.02": "stop_time", "interval = 1e-3": "interval",
    'order = ["controller", "worm_dynamics"]': "order", 'mode = "feedforward"': "mode",
    "ff_amplitude = 10.0": "ff_amplitude", 'phi = "0.4 pi rad"': "phi", "k = 200.0": "k",
    'friction_model = "paper"': "friction_model", 'kind = "timeseries"': "kind",
    'signals = ["worm_dynamics.x1", "controller.f_a"]': "signals", 'from = "controller.f_a"': "from",
    'fmu = "controller"': "fmu",
    '[components.worm_dynamics.parameters]': "[components.worm_dynamics.parameters]\nparameters",
    '[simulation]': "simulation = 3\n[simulation]\nname",
}
BAD_VALUES = ["nan", "inf", "-inf", "1e308", "-1e308", "true", "false", "-3", "0", "2.0000001", "99999999999",
              '"abc"', '"1 psi"', '"10 ms"', '"0.4 pi rad"', "[]", '["x"]', "{}", '"nothere"', '"controller.x9"',
              '"nan s"', '"1e400"', "1.5", '"ścieżka"', "[1, 2]", '"worm_dynamics.*"']
SET_KEYS = ["controller.mode", "controller.phi", "controller.ff_frequency", "worm_dynamics.m1",
            "worm_dynamics.k", "worm_dynamics.friction_model", "simulation.step_size", "simulation.stop_time",
            "simulation.algorithm", "simulation.order", "nocomp.x", "controller.nothere", "controller.f_a",
            "worm_dynamics.c"]
SET_VALUES = ["nan", "inf", "1e308", "-1", "true", "abc", "1 psi", "99999999999", "0.5", "coulomb", "", "1e-3",
              "3 cm", "=", "jacobi"]


def _run_cli(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def _assert_clean_failure_or_success(rc, err, out_dir: Path):
    assert "Traceback" not in err, err
    summary = out_dir / "summary.json"
    if rc == 2:
        lines = [ln for ln in err.splitlines() if ln.strip() and "FMU log:" not in ln]
        assert len(lines) == 1 and "error:" in lines[0], err
        # nothing written that claims success
        if summary.exists():
            assert json.loads(summary.read_text())["status"] != "completed"
    else:
        assert rc == 0, (rc, err)
        s = json.loads(summary.read_text())
        assert s["status"] == "completed"
        data = np.loadtxt(out_dir / "results.csv", delimiter=",", skiprows=1, ndmin=2)
        assert np.all(np.isfinite(data))


@pytest.fixture
def env_fmus(fmu_dir, monkeypatch):
    monkeypatch.setenv("WORM_FMU_DIR", str(fmu_dir))
    return fmu_dir


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(edits=st.lists(st.tuples(st.sampled_from(sorted(KEYS)), st.sampled_from(BAD_VALUES)), min_size=0, max_size=3),
       sets=st.lists(st.tuples(st.sampled_from(SET_KEYS), st.sampled_from(SET_VALUES)), max_size=2),
       garble=st.sampled_from([None, "truncate", "binary", "dup"]),
       command=st.sampled_from(["run", "run", "export-ssp"]))
def test_malformed_scenarios_and_sets(edits, sets, garble, command, env_fmus, tmp_path_factory, capsys):
    text = BASE
    for line, value in edits:
        text = text.replace(line, f"{KEYS[line]} = {value}", 1)  # (some also add a key or a table)
    if garble == "truncate":
        text = text[: len(text) * 2 // 3]
    elif garble == "dup":
        text += "\n[simulation]\nname = \"again\"\n"
    tmp = tmp_path_factory.mktemp("bad")
    scen = tmp / "s.toml"
    if garble == "binary":
        scen.write_bytes(text.encode("utf-8")[:40] + b"\xff\xfe\x00" + text.encode("utf-8")[40:])
    else:
        scen.write_text(text, encoding="utf-8")
    out = tmp / "out"
    if command == "run":
        argv = ["run", str(scen), "--out", str(out)]
        for k, v in sets:
            argv += ["--set", f"{k}={v}"]
        rc, _, err = _run_cli(argv, capsys)
        event(f"run exit {rc}")  # --hypothesis-show-statistics: how many ran, how many were refused
        _assert_clean_failure_or_success(rc, err, out)
    else:
        rc, _, err = _run_cli(["export-ssp", str(scen), str(tmp / "x.ssp")], capsys)
        assert "Traceback" not in err and rc in (0, 2), (rc, err)
        if rc == 2:
            assert len(err.strip().splitlines()) == 1 and "error:" in err, err
            assert not (tmp / "x.ssp").exists()
        else:
            assert (tmp / "x.ssp").is_file()


# ------------------------------------------------------------------ the listed items, one each
def _scenario(tmp_path, text=BASE) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


CASES = {
    "stop_time inf": (["--set", "simulation.stop_time=inf"], "simulation.stop_time"),
    "stop_time 1e308": (["--set", "simulation.stop_time=1e308"], "steps is more than"),
    "step_size inf": (["--set", "simulation.step_size=inf"], "simulation.step_size"),
    "step_size 1e308": (["--set", "simulation.step_size=1e308"], "not a whole number of step_size"),
    "step_size true": (["--set", "simulation.step_size=true"], "not a time"),
    "step not dividing": (["--set", "simulation.step_size=0.0200000001"], "not a whole number of step_size"),
    "mode nan": (["--set", "controller.mode=nan"], "controller.mode = nan is not a finite number"),
    "k inf": (["--set", "worm_dynamics.k=inf"], "worm_dynamics.k = inf is not a finite number"),
    "m1 inf": (["--set", "worm_dynamics.m1=inf"], "worm_dynamics.m1"),
    "phi inf": (["--set", "controller.phi=inf"], "controller.phi"),
    "int wraps": (["--set", "controller.mode=99999999999"], "32 bits"),
    "sim set blames --set": (["--set", "simulation.algorithm=jacobu"], "--set simulation.algorithm=jacobu:"),
    "unknown component lists the components": (
        ["--set", "nosuch.k=1"],
        "--set nosuch.k=1: no component 'nosuch'; the scenario's components: controller, worm_dynamics"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_listed_items_are_one_line_errors(case, env_fmus, tmp_path, capsys):
    extra, expected = CASES[case]
    out = tmp_path / "out"
    rc, _, err = _run_cli(["run", str(_scenario(tmp_path)), "--out", str(out)] + extra, capsys)
    assert rc == 2 and expected in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not (out / "summary.json").exists()


@pytest.mark.parametrize("edit, expected", [
    ('interval = 1e-3', 'record.interval: nan'),
    ('interval = "soon"', "record.interval"),
    ('interval = inf', "record.interval"),
    ('kind = "timeseris"', "did you mean 'timeseries'"),
    ('kind = "timeseries"\nwindow = 3', "unknown key analysis.window"),
    ('signals = []', "record.signals = [] must be a non-empty list"),
    ('order = "controller"', "simulation.order = 'controller' must be a list"),
])
def test_scenario_table_errors_before_the_run(edit, expected, env_fmus, tmp_path, capsys):
    key = edit.split(" = ")[0]
    line = next(ln for ln in BASE.splitlines() if ln.startswith(key + " ="))
    if edit == 'interval = 1e-3':
        edit = "interval = nan"
    text = BASE.replace(line, edit, 1)
    out = tmp_path / "out"
    rc, _, err = _run_cli(["run", str(_scenario(tmp_path, text)), "--out", str(out)], capsys)
    assert rc == 2 and expected in err and "s.toml:" in err, err
    assert not out.exists()


def test_step_not_dividing_never_runs_past_stop(env_fmus, tmp_path, capsys):
    text = BASE.replace("stop_time = 0.02", "stop_time = 2.0").replace("step_size = 1e-3", "step_size = 2.0000001")
    rc, _, err = _run_cli(["run", str(_scenario(tmp_path, text)), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "not a whole number" in err and "s.toml:" in err


def test_non_utf8_and_fmu_as_scenario(env_fmus, fmu_dir, tmp_path, capsys):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(BASE.replace('"tiny"', '"t\xe9"').encode("latin-1"))
    rc, _, err = _run_cli(["run", str(bad), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "latin1.toml:2: not UTF-8" in err, err
    rc, _, err = _run_cli(["run", str(fmu_dir / "controller.fmu"), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "is an FMU, not a scenario file" in err, err


def test_cli_argument_errors(env_fmus, tmp_path, capsys):
    rc, _, err = _run_cli(["sweep", str(SCENARIOS / "fig4c.toml"), "--out", str(tmp_path), "--workers", "-1"], capsys)
    assert rc == 2 and "-1 must be at least 1" in err
    rc, _, err = _run_cli(["build", "worms", "--out", str(tmp_path)], capsys)
    assert rc == 2 and "no FMU named 'worms' (did you mean 'worm_dynamics'?)" in err
    rc, _, err = _run_cli(["hil", str(SCENARIOS / "hil_gait.toml"), "--duration", "inf", "--out", str(tmp_path)],
                          capsys)
    assert rc == 2 and "--duration" in err and "finite" in err


def test_sweep_negative_num(env_fmus, tmp_path, capsys):
    text = BASE + '\n[sweep]\nkind = "grid"\n[sweep.parameters]\n"controller.ff_amplitude" = { start = 1, stop = 2, num = -3 }\n'
    rc, _, err = _run_cli(["sweep", str(_scenario(tmp_path, text)), "--out", str(tmp_path / "o"), "--workers", "1"],
                          capsys)
    assert rc == 2 and "num = -3" in err and "Traceback" not in err, err


SWEEP = """
[sweep]
kind = "grid"
[sweep.parameters]
"controller.ff_amplitude" = [1.0, 2.0]
"worm_dynamics.k,worm_dynamics.c" = [100.0, 200.0]
[sweep.outputs]
final = ["worm_dynamics.x1"]
[sweep.plot]
kind = "curve"
x = "controller.ff_amplitude"
z = "worm_dynamics.x1"
"""


@pytest.mark.parametrize("old, new, expected", [
    ('"controller.ff_amplitude" = [1.0, 2.0]', '"controller.phii" = [1.0, 2.0]',
     "[sweep.parameters] 'controller.phii': component 'controller' has no variable 'phii' (did you mean 'phi'"),
    ('kind = "grid"', 'kind = "gird"', "[sweep] kind = 'gird' is not grid, list, random or lhs (did you mean 'grid'?)"),
    ('"worm_dynamics.k,worm_dynamics.c" = [100.0, 200.0]', '"worm_dynamics.k,worm_dynamics.cc" = [100.0, 200.0]',
     "[sweep.parameters] 'worm_dynamics.k,worm_dynamics.cc': component 'worm_dynamics' has no variable 'cc' "
     "(did you mean 'c'"),
    ('"controller.ff_amplitude" = [1.0, 2.0]', '"controller.ff_amplitude" = { start = 1, stop = 2, num = -3 }',
     "[sweep.parameters] 'controller.ff_amplitude': num = -3"),
    ('final = ["worm_dynamics.x1"]', 'final = ["worm_dynamics.x11"]', "[sweep.outputs] final: component"),
    ('x = "controller.ff_amplitude"', 'x = "controller.ff_amp"', "[sweep.plot] x = 'controller.ff_amp' is not a swept"),
    ('kind = "curve"', 'kind = "curv"', "[sweep.plot] kind = 'curv' is not one of heatmap, curve (did you mean"),
    ('[sweep.plot]', '[sweep.plot]\ncolour = "red"', "unknown key sweep.plot.colour"),
])
def test_sweep_section_errors_name_the_file_line_and_the_close_match(env_fmus, tmp_path, capsys, old, new, expected):
    text = BASE + SWEEP.replace(old, new, 1)
    line = text.splitlines().index(new.splitlines()[-1]) + 1
    rc, _, err = _run_cli(["sweep", str(_scenario(tmp_path, text)), "--out", str(tmp_path / "o"), "--workers", "1"],
                          capsys)
    assert rc == 2 and f"s.toml:{line}: {expected}" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def _copy_fmu(src: Path, dst: Path, drop=None, rename=None):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if drop and item.filename.startswith(drop):
                continue
            data = zin.read(item.filename)
            if rename and item.filename == "modelDescription.xml":
                data = data.replace(*rename)
            zout.writestr(item, data)


def test_fmu_without_binary_or_changed_identifier(env_fmus, fmu_dir, tmp_path, capsys):
    _copy_fmu(fmu_dir / "controller.fmu", tmp_path / "nobin.fmu", drop="binaries/")
    _copy_fmu(fmu_dir / "controller.fmu", tmp_path / "renamed.fmu",
              rename=(b'modelIdentifier="controller"', b'modelIdentifier="ctrl2"'))
    for fmu, expected in (("nobin.fmu", "has no binaries/linux64/ folder"),
                          ("renamed.fmu", "does not match modelIdentifier 'ctrl2'")):
        text = BASE.replace('fmu = "controller"', f'fmu = "{fmu}"')
        rc, _, err = _run_cli(["run", str(_scenario(tmp_path, text)), "--out", str(tmp_path / "o")], capsys)
        assert rc == 2 and expected in err and "s.toml:" in err, err


def test_broken_pipe_is_quiet(env_fmus, tmp_path, capsys, monkeypatch):
    class Closed(io.StringIO):
        def write(self, s):
            raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr("sys.stdout", Closed())
    rc = main(["run", str(_scenario(tmp_path)), "--out", str(tmp_path / "o")])
    assert rc == 141
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["status"] == "completed"


def test_internal_errors_are_one_line_unless_debug(env_fmus, tmp_path, capsys, monkeypatch):
    import orchestrator

    def boom(*a, **k):
        raise RuntimeError("a bug\nsecond line")

    monkeypatch.setattr(orchestrator, "run_scenario", boom)
    rc, _, err = _run_cli(["run", str(_scenario(tmp_path)), "--out", str(tmp_path / "o")], capsys)
    assert rc == 1 and err.count("\n") == 1 and "internal error: RuntimeError: a bug" in err and "--debug" in err
    with pytest.raises(RuntimeError):
        main(["run", str(_scenario(tmp_path)), "--out", str(tmp_path / "o"), "--debug"])


def test_bound_text_has_no_unit_one(env_fmus, tmp_path, capsys):
    rc, _, err = _run_cli(["run", str(_scenario(tmp_path)), "--out", str(tmp_path / "o"),
                           "--set", "controller.friction_duty=2"], capsys)
    assert rc == 2 and "outside its bounds [0, 1]" in err and "[0, 1] 1" not in err, err


# ------------------------------------------------------------------ full disk, read-only folder
class _FullDisk:
    """A file that takes ``room`` bytes, writes part of the next chunk (a torn row), then says ENOSPC."""

    def __init__(self, fh, room):
        self._fh, self.room = fh, room

    def write(self, data):
        import errno

        if self.room <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = min(len(data), self.room)
        self.room -= n
        return self._fh.write(bytes(data[:n]))

    def __getattr__(self, name):
        return getattr(self._fh, name)


def _fill_disk_after(monkeypatch, room, also_summary=False):
    import builtins
    import errno

    import orchestrator.recorder as recorder

    real_open = builtins.open

    def fake_open(path, mode="r", *a, **k):
        fh = real_open(path, mode, *a, **k)
        name = str(path)
        if "w" in mode and name.endswith("results.partial.csv"):
            return _FullDisk(fh, room)
        if also_summary and "w" in mode and name.endswith(".json.tmp"):
            fh.close()
            raise OSError(errno.ENOSPC, "No space left on device", name)
        return fh

    monkeypatch.setattr(recorder, "open", fake_open, raising=False)
    monkeypatch.setattr(builtins, "open", fake_open)


def test_full_disk_keeps_complete_rows_and_says_why(env_fmus, tmp_path, capsys, monkeypatch):
    from orchestrator.recorder import Result

    monkeypatch.setattr("orchestrator.recorder.BLOCK_ROWS", 5)  # several blocks in a short run
    text = BASE.replace("stop_time = 0.02", "stop_time = 0.2")
    _fill_disk_after(monkeypatch, room=1500)
    out = tmp_path / "o"
    rc, _, err = _run_cli(["run", str(_scenario(tmp_path, text)), "--out", str(out)], capsys)
    monkeypatch.undo()
    assert rc == 2 and "No space left on device" in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "No space left" in s["error"]
    res = Result.from_csv(out / "results.csv")  # no torn row: every row complete
    assert 0 < len(res.time) == s["rows_in_csv"] < 201
    assert (out / "results.csv").read_bytes().endswith(b"\n")
    assert np.allclose(np.diff(res.time), 1e-3)
    assert not (out / "results.partial.csv").exists()


def test_full_disk_for_the_summary_too(env_fmus, tmp_path, capsys, monkeypatch):
    from orchestrator.recorder import Result

    monkeypatch.setattr("orchestrator.recorder.BLOCK_ROWS", 5)
    _fill_disk_after(monkeypatch, room=900, also_summary=True)
    out = tmp_path / "o"
    rc, _, err = _run_cli(["run", str(_scenario(tmp_path)), "--out", str(out)], capsys)
    monkeypatch.undo()
    assert rc == 2 and "cannot write" in err and "summary.json" in err and "complete rows" in err, err
    assert not (out / "summary.json").exists()
    assert len(Result.from_csv(out / "results.csv").time) > 0


def test_read_only_folder_run_and_export_ssp(env_fmus, tmp_path, capsys, monkeypatch):
    import errno
    from pathlib import Path as P

    def ro(self, *a, **k):
        raise OSError(errno.EROFS, "Read-only file system", str(self))

    monkeypatch.setattr(P, "mkdir", ro)
    rc, _, err = _run_cli(["run", str(_scenario(tmp_path)), "--out", str(tmp_path / "ro" / "o")], capsys)
    assert rc == 2 and "Read-only file system" in err and "choose another --out" in err and "Traceback" not in err
    rc, _, err = _run_cli(["export-ssp", str(_scenario(tmp_path)), str(tmp_path / "ro" / "x.ssp")], capsys)
    assert rc == 2 and "Read-only file system" in err and "Traceback" not in err, err


def test_from_csv_drops_a_torn_last_row(tmp_path):
    from orchestrator.recorder import Result

    p = tmp_path / "results.csv"
    p.write_text("time,a.x\n0,1\n0.001,2\n0.002,3.1")
    assert list(Result.from_csv(p).time) == [0.0, 0.001]
    p.write_text("time,a.x\n0,1\n0.001,2\n0.002\n")
    assert list(Result.from_csv(p).time) == [0.0, 0.001]


def test_error_texts_never_print_a_nan_time():
    from orchestrator.errors import FMICallError, SignalError

    assert "t = nan" not in str(FMICallError("c", "fmi2DoStep", 3, float("nan")))
    assert "t = nan" not in str(SignalError("c", "y", float("inf"), float("nan")))
    assert "at t = 0.5 s" in str(SignalError("c", "y", float("inf"), 0.5))


def test_the_fmus_themselves_refuse_non_finite_and_32_bit_overflow(fmus):
    """The same checks inside the FMU (another FMI tool bypasses the master): fmi2Error with the name."""
    from fmpy import simulate_fmu

    from fmus.pneumatics.fmu import FMU_CLASS as Pneumatics
    from fmus.worm_dynamics.fmu import FMU_CLASS as Worm

    w = Worm(instance_name="w", resources="", visible=False)
    vr = {v.name: i for i, v in enumerate(w.table)}
    for value in (float("inf"), float("-inf"), float("nan")):
        with pytest.raises(ValueError, match="k = .* is not a finite number|outside its bounds"):
            w.set_real([vr["k"]], [value])
    with pytest.raises(ValueError, match="no variable has valueReference 999"):
        w.get_real([999])
    p = Pneumatics(instance_name="p", resources="", visible=False)
    pvr = {v.name: i for i, v in enumerate(p.table)}
    with pytest.raises(ValueError, match="does not fit a 32-bit fmi2Integer"):
        p.set_integer([pvr["sensor_seed"]], [99999999999])
    log = []
    with pytest.raises(Exception, match="fmi2SetReal failed with status 3"):  # through the binary (fmpy)
        simulate_fmu(str(fmus["worm_dynamics"]), stop_time=0.01, start_values={"m1": float("inf")},
                     debug_logging=True, logger=lambda c, i, s, cat, msg: log.append(msg.decode()))
    assert any("m1 = inf is not a finite number" in m for m in log), log


@pytest.mark.parametrize("command", [["run", str(SCENARIOS / "smoke.toml"), "--out", "OUT"],
                                     ["sweep", str(SCENARIOS / "fig4c.toml"), "--out", "OUT"],
                                     ["fit", str(SCENARIOS / "hil_gait.toml"), "DATA", "--out", "OUT",
                                      "--param", "pneumatics.valve_C_supply=0.5e-9:2e-9"]])
def test_a_missing_fmu_dir_is_an_error_not_passed_over(command, tmp_path, capsys):
    """A mistyped --fmu-dir is refused (exit 2, naming it), not silently replaced by build/fmus."""
    missing = tmp_path / "no_such_fmus"
    argv = [str(tmp_path / "out") if a == "OUT" else str(tmp_path / "d.csv") if a == "DATA" else a for a in command]
    with pytest.raises(SystemExit) as exc:
        main(argv + ["--fmu-dir", str(missing)])
    assert exc.value.code == 2
    assert f"argument --fmu-dir: {missing}: no such folder" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.fixture
def cwd_with_build_fmus(fmu_dir, tmp_path, monkeypatch):
    """A current folder whose build/fmus holds working FMUs: the folder a wrong lookup falls back to."""
    (tmp_path / "build").mkdir()
    shutil.copytree(fmu_dir, tmp_path / "build" / "fmus")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("WORM_FMU_DIR", raising=False)
    return tmp_path


@pytest.mark.parametrize("how", ["--fmu-dir", "WORM_FMU_DIR"])
def test_a_given_fmu_folder_without_the_fmus_is_an_error_not_build_fmus(how, cwd_with_build_fmus, monkeypatch,
                                                                      capsys):
    """--fmu-dir / $WORM_FMU_DIR naming a folder without the FMUs: exit 2 naming it, not build/fmus's FMUs."""
    empty = cwd_with_build_fmus / "my_fmus"
    empty.mkdir()
    argv = ["run", str(SCENARIOS / "smoke.toml"), "--out", str(cwd_with_build_fmus / "out")]
    if how == "--fmu-dir":
        argv += ["--fmu-dir", str(empty)]
    else:
        monkeypatch.setenv("WORM_FMU_DIR", str(empty))
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "internal error" not in err, err
    assert "not found in the folder given by" in err and str(empty) in err and how in err, err
    assert "build/fmus" in err  # says it was not looked up there
    assert not (cwd_with_build_fmus / "out" / "results.csv").exists()


def test_a_missing_worm_fmu_dir_is_an_error_naming_the_variable(cwd_with_build_fmus, monkeypatch, capsys):
    missing = cwd_with_build_fmus / "no_such_fmus"
    monkeypatch.setenv("WORM_FMU_DIR", str(missing))
    for argv in (["run", str(SCENARIOS / "smoke.toml"), "--out", str(cwd_with_build_fmus / "out")],
                 ["validate"]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and f"WORM_FMU_DIR={missing}: no such folder" in err, err
    assert not (cwd_with_build_fmus / "out" / "results.csv").exists()


def test_the_default_build_fmus_is_still_found(cwd_with_build_fmus, capsys):
    """Without --fmu-dir and $WORM_FMU_DIR, names are looked up in build/fmus of the current folder."""
    from orchestrator.scenario import load_scenario

    sc = load_scenario(SCENARIOS / "smoke.toml")
    assert {c.fmu.parent for c in sc.components.values()} == {(cwd_with_build_fmus / "build" / "fmus").resolve()}


def test_sweep_outputs_other_than_final_are_refused_at_their_table(env_fmus, tmp_path, capsys):
    text = BASE + SWEEP.replace('final = ["worm_dynamics.x1"]', 'final = ["worm_dynamics.x1"]\nmean = ["x"]', 1)
    line = text.splitlines().index("[sweep.outputs]") + 1
    rc, _, err = _run_cli(["sweep", str(_scenario(tmp_path, text)), "--out", str(tmp_path / "o"), "--workers", "1"],
                          capsys)
    assert rc == 2 and f's.toml:{line}: [sweep.outputs] takes final = ["component.variable", ...] only' in err, err
    assert not (tmp_path / "o").exists()
