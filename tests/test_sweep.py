"""Sweeps: local processes and Dask give one table; killed sweeps resume; failures are recorded."""
from __future__ import annotations

import re
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from orchestrator.sweep import column_name, run_sweep
from tests.conftest import ROOT, SCENARIOS
from tests.helpers import sweep_rows as table

SMALL = f'''extends = "{SCENARIOS / 'fig4c.toml'}"
[simulation]
name = "small"
stop_time = {{stop}}
[sweep]
kind = "grid"
[sweep.parameters]
"worm_dynamics.m1,worm_dynamics.m2" = [0.1, 0.2]
"controller.phi" = {{{{ start = 0.0, stop = 6.283185307179586, num = {{num}} }}}}
'''


def small(tmp_path, stop=2.0, num=4, extra=""):
    p = tmp_path / "small.toml"
    p.write_text(SMALL.format(stop=stop, num=num) + extra)
    return p


def test_dask_local_cluster_gives_the_same_table_as_the_process_pool(fmu_dir, tmp_path):
    """``worm-cosim sweep --scheduler local:2`` (in its own process: a Dask client leaves threads behind
    in the process that ran it, and later tests in this one, e.g. the plot worker's, need it to have
    none) gives the process pool's table."""
    import dask.distributed  # noqa: F401  (in the test extra: a missing Dask is a failure)
    sc = small(tmp_path)
    a = table(run_sweep(sc, tmp_path / "pool", workers=2, fmu_dir=fmu_dir))
    cmd = [sys.executable, "-m", "orchestrator.cli", "sweep", str(sc), "--out", str(tmp_path / "dask"),
           "--scheduler", "local:2", "--fmu-dir", str(fmu_dir)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "dask" / "summary.json").read_text())["engine"] == "fmu"  # the FMUs, on Dask
    b = table(tmp_path / "dask" / "sweep.csv")
    assert len(a) == len(b) == 8
    for i in a:
        assert a[i]["worm_dynamics.x1"] == b[i]["worm_dynamics.x1"] and a[i]["status"] == "ok"


def test_a_killed_sweep_resumes_without_recomputing_finished_points(fmu_dir, tmp_path):
    sc = small(tmp_path, stop=3.0, num=8)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "orchestrator.cli", "sweep", str(sc), "--out", str(out), "--workers", "1", "--no-batch",
           "--fmu-dir", str(fmu_dir)]
    proc = subprocess.Popen(cmd, cwd=ROOT, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    rows = 0
    deadline = time.time() + 120
    while rows < 3 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)
        if (out / "sweep.csv").exists():
            rows = len(table(out / "sweep.csv"))
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = table(out / "sweep.csv")
    assert 3 <= len(done_before) < 16
    run_sweep(sc, out, workers=2, fmu_dir=fmu_dir)
    s = json.loads((out / "summary.json").read_text())
    assert s["reused"] == len(done_before) and s["computed"] == 16 - len(done_before)
    after = table(out / "sweep.csv")
    assert sorted(after) == list(range(16))
    for i, r in done_before.items():
        assert after[i]["worm_dynamics.x1"] == r["worm_dynamics.x1"]


def test_a_failing_point_is_recorded_and_the_sweep_goes_on(fmu_dir, tmp_path):
    sc = tmp_path / "fail.toml"
    sc.write_text(f'''extends = "{SCENARIOS / 'fig4a.toml'}"
[simulation]
stop_time = 0.5
[sweep]
kind = "list"
[sweep.parameters]
"worm_dynamics.k" = [200.0, 1e300, 300.0]
[sweep.outputs]
final = ["worm_dynamics.x1"]
''')
    # k = 1e300 N/m passes the loader's checks (k >= 0) but its first step overflows: that point fails
    rows = table(run_sweep(sc, tmp_path / "out", workers=2, fmu_dir=fmu_dir))
    assert [rows[i]["status"] for i in range(3)] == ["ok", "failed", "ok"]
    assert "worm_dynamics: fmi2DoStep returned error" in rows[1]["error"], rows[1]["error"]
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["failed"] == 1


def test_latin_hypercube_puts_one_sample_in_each_stratum(fmu_dir, tmp_path):
    from orchestrator import load_scenario
    from orchestrator.sweep import points_of

    sc = tmp_path / "lhs.toml"
    text = f'extends = "{SCENARIOS / "fig4a.toml"}"\n' + '''[sweep]
kind = "lhs"
samples = 10
seed = 4
[sweep.parameters]
"controller.phi" = { min = 0.0, max = 1.0 }
"worm_dynamics.k" = { min = 100.0, max = 300.0 }
'''
    sc.write_text(text)
    keys, pts = points_of(load_scenario(sc, fmu_dir=fmu_dir))
    assert len(pts) == 10
    phis = sorted(int(p["controller.phi"] * 10) for p in pts)
    ks = sorted(int((p["worm_dynamics.k"] - 100.0) / 20.0) for p in pts)
    assert phis == list(range(10)) and ks == list(range(10))


def test_resume_refuses_points_of_a_different_sweep(fmu_dir, tmp_path):
    from orchestrator import ScenarioError

    sc = small(tmp_path, stop=1.0, num=2)
    out = tmp_path / "out"
    run_sweep(sc, out, workers=1, fmu_dir=fmu_dir)
    with pytest.raises(ScenarioError, match="different sweep"):
        run_sweep(sc, out, workers=1, fmu_dir=fmu_dir, overrides={"worm_dynamics.k": 100.0})
    run_sweep(sc, out, workers=1, fmu_dir=fmu_dir, overrides={"worm_dynamics.k": 100.0}, restart=True)
    s = json.loads((out / "summary.json").read_text())
    assert s["computed"] == 4 and s["reused"] == 0
    run_sweep(sc, out, workers=1, fmu_dir=fmu_dir, overrides={"worm_dynamics.k": 100.0})
    assert json.loads((out / "summary.json").read_text())["reused"] == 4


@pytest.mark.parametrize("extra,message", [
    ('"controller.ff_freq" = [1.0]', "has no variable 'ff_freq' (did you mean 'ff_frequency'"),
    ('"worm_dynamics.x1" = [1.0]', "worm_dynamics.x1 is an output; expected parameter or input"),
])
def test_sweep_names_are_checked_before_any_point_runs(fmu_dir, tmp_path, extra, message):
    from orchestrator import ScenarioError

    sc = tmp_path / "bad.toml"
    sc.write_text(f'extends = "{SCENARIOS / "fig4a.toml"}"\n[sweep]\nkind = "list"\n[sweep.parameters]\n{extra}\n')
    with pytest.raises(ScenarioError, match=re.escape(message)):
        run_sweep(sc, tmp_path / "out", workers=1, fmu_dir=fmu_dir)
    assert not (tmp_path / "out" / "sweep.csv").exists()


TYPED = f'''extends = "{SCENARIOS / 'fig4a.toml'}"
[sweep]
kind = "list"
[sweep.parameters]
"controller.phi" = ["0.4 pi rad", 1, "90 deg"]
"worm_dynamics.friction_model" = ["paper", "coulomb", "paper"]
"simulation.stop_time" = ["200 ms", 0.3, 0.25]
"worm_dynamics.m1,worm_dynamics.m2" = ["100 g", 0.2, 0.15]
[sweep.outputs]
final = ["worm_dynamics.x1"]
[sweep.plot]
kind = "curve"
x = "controller.phi"
z = "worm_dynamics.x1"
group = "worm_dynamics.friction_model"
'''


def test_sweep_csv_holds_the_si_numbers_the_fmus_got_with_units_in_the_header(fmu_dir, tmp_path):
    """Values typed with units ("0.4 pi rad", "200 ms", "100 g") are written as the SI numbers the
    scenario loader gives the FMU (repr: exact), an Integer typed 1 for a Real as 1.0; the unit each
    FMU declares is in the column's header, none for an enumeration's name (kept as a name); the plot
    and the analysis compute with the columns. An OLD table (bare headers, values as typed) resumes:
    its rows are reused, not recomputed, and rewritten with SI numbers and the units."""
    import csv
    import math

    from orchestrator.scenario import load_scenario
    from orchestrator.sweep import _overrides, points_of

    sc = tmp_path / "typed.toml"
    sc.write_text(TYPED)
    out = tmp_path / "out"
    run_sweep(sc, out, workers=1, fmu_dir=fmu_dir)
    with open(out / "sweep.csv", newline="") as fh:
        lines = list(csv.reader(fh))
    assert lines[0] == ["point", "controller.phi [rad]", "worm_dynamics.friction_model", "simulation.stop_time [s]",
                        "worm_dynamics.m1,worm_dynamics.m2 [kg]", "worm_dynamics.x1 [m]", "status", "error", "seconds"]
    cells = [r[1:5] for r in lines[1:]]
    assert cells == [[repr(0.4 * math.pi), "paper", "0.2", "0.1"], ["1.0", "coulomb", "0.3", "0.2"],
                     [repr(90 * math.pi / 180), "paper", "0.25", "0.15"]], cells
    # each is what the loader (one source of the conversion) gives the FMU at that point
    scenario = load_scenario(sc, fmu_dir=fmu_dir)
    _, points = points_of(scenario)
    for row, p in zip(lines[1:], points):
        got = load_scenario(sc, _overrides(p), fmu_dir)
        assert float(row[1]) == got.components["controller"].parameters["phi"]
        assert float(row[3]) == got.stop_time
        assert float(row[4]) == got.components["worm_dynamics"].parameters["m1"] == \
            got.components["worm_dynamics"].parameters["m2"]
    s = json.loads((out / "summary.json").read_text())
    assert "plot_error" not in s and "analysis_error" not in s and s["plots"], s   # computed with the columns
    assert set(s["groups"]) == {"paper", "coulomb"}
    done = table(out / "sweep.csv")
    # the same sweep's table as the version before wrote it: bare names, the values as typed
    typed = [["0.4 pi rad", "paper", "200 ms", "100 g"], ["1", "coulomb", "0.3", "0.2"]]
    old = [[column_name(h) for h in lines[0]]] + [[r[0]] + t + r[5:] for r, t in zip(lines[1:3], typed)]
    with open(out / "sweep.csv", "w", newline="") as fh:
        csv.writer(fh).writerows(old)   # point 2 not finished
    run_sweep(sc, out, workers=1, fmu_dir=fmu_dir)
    s = json.loads((out / "summary.json").read_text())
    assert (s["computed"], s["reused"], s["failed"]) == (1, 2, 0) and "plot_error" not in s, s
    with open(out / "sweep.csv", newline="") as fh:
        again = list(csv.reader(fh))
    assert again[0] == lines[0]
    assert sorted(r[:6] for r in again[1:]) == [r[:6] for r in lines[1:]]   # the same numbers, SI
    assert {i: r["worm_dynamics.x1"] for i, r in table(out / "sweep.csv").items()} == \
        {i: r["worm_dynamics.x1"] for i, r in done.items()}


def test_an_inherited_sweep_error_names_the_file_that_holds_it_and_its_line(fmu_dir, tmp_path, capsys):
    """A [sweep] inherited through `extends` (one or two levels): the error names the base file and
    the line of the key there, as a [sweep] in the file itself does; a key the child sets (the value
    merged in) is blamed on the child's line; `worm-cosim sweep` prints the same one line."""
    from orchestrator import ScenarioError
    from orchestrator.cli import main

    base = (tmp_path / "base.toml").resolve()
    base.write_text(f'extends = "{SCENARIOS / "fig4a.toml"}"\n[sweep]\nkind = "list"\n[sweep.parameters]\n'
                    f'"controller.phi" = [0.1, 0.2]\n"controller.ff_freq" = [1.0, 2.0]\n')
    child = tmp_path / "child.toml"
    child.write_text('extends = "base.toml"\n[simulation]\nname = "child"\n')
    grandchild = tmp_path / "sub" / "grandchild.toml"
    grandchild.parent.mkdir()
    grandchild.write_text('extends = "../child.toml"\n[simulation]\nstop_time = 1.0\n')

    def blamed(sc):
        with pytest.raises(ScenarioError) as e:
            run_sweep(sc, tmp_path / "out", workers=1, fmu_dir=fmu_dir)
        msg = str(e.value)
        assert "has no variable 'ff_freq' (did you mean 'ff_frequency'" in msg, msg
        m = re.match(r"(.+\.toml):(\d+): ", msg)
        assert m, f"no file:line in {msg!r}"
        return m.group(1), int(m.group(2))
    assert blamed(base) == (str(base), 6)   # the file itself, as before
    assert blamed(child) == (str(base), 6)
    assert blamed(grandchild) == (str(base), 6)
    assert '"controller.ff_freq"' in base.read_text().splitlines()[5]
    assert not (tmp_path / "out" / "sweep.csv").exists()
    # a key the child sets: the child's line; one it does not: the base's
    base.write_text("\n".join(base.read_text().splitlines()[:5]) + "\n")   # without ff_freq
    child.write_text('extends = "base.toml"\n\n[sweep]\nkind = "lhs"\nsamples = 0\n')
    with pytest.raises(ScenarioError, match=re.escape(f"{child}:5: [sweep] kind = 'lhs' needs samples")):
        run_sweep(child, tmp_path / "out", workers=1, fmu_dir=fmu_dir)
    child.write_text('extends = "base.toml"\n[sweep]\nkind = "lhs"\nsamples = 2\n')
    with pytest.raises(ScenarioError, match=re.escape(f"{base}:5: [sweep.parameters] 'controller.phi': kind = "
                                                      f"'lhs' needs {{ min, max }}")):
        run_sweep(child, tmp_path / "out", workers=1, fmu_dir=fmu_dir)
    assert main(["sweep", str(grandchild), "--out", str(tmp_path / "cli"), "--fmu-dir", str(fmu_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{base}:5: [sweep.parameters] 'controller.phi'" in err[0], err


def test_sweep_outputs_plot_keys_and_overrides_are_checked(fmu_dir, tmp_path):
    from orchestrator import ScenarioError

    sc = small(tmp_path)
    with pytest.raises(ScenarioError, match="swept by"):
        run_sweep(sc, tmp_path / "a", fmu_dir=fmu_dir, overrides={"controller.phi": 1.0})
    bad = small(tmp_path, extra='[sweep.outputs]\nfinal = ["worm_dynamics.x3"]\n')
    with pytest.raises(ScenarioError, match="has no variable 'x3'"):
        run_sweep(bad, tmp_path / "b", fmu_dir=fmu_dir)
    bad = small(tmp_path, extra='[sweep.plot]\nx = "controller.phy"\n')
    with pytest.raises(ScenarioError, match="x = 'controller.phy' is not a swept parameter"):
        run_sweep(bad, tmp_path / "c", fmu_dir=fmu_dir)


@pytest.mark.parametrize("batch", [None, False], ids=["batch engine", "FMUs"])
def test_rerunning_a_finished_sweep_reuses_every_point(fmu_dir, tmp_path, batch):
    """A full rerun into the same --out computes nothing (no pool of zero workers): 0 computed, N reused."""
    sc = small(tmp_path, stop=0.5, num=2)
    out = tmp_path / "out"
    first = table(run_sweep(sc, out, workers=2, fmu_dir=fmu_dir, batch=batch))
    assert json.loads((out / "summary.json").read_text())["engine"] == ("batch" if batch is None else "fmu")
    again = table(run_sweep(sc, out, workers=2, fmu_dir=fmu_dir, batch=batch))
    s = json.loads((out / "summary.json").read_text())
    assert (s["computed"], s["reused"], s["failed"]) == (0, 4, 0)
    assert again == first


def test_rerunning_a_finished_closed_loop_batch_sweep_on_the_command_line(fmu_dir, tmp_path):
    from tests.test_batch_closed_loop import _closed_loop_sweep

    sc = _closed_loop_sweep(tmp_path, stop_time=0.2)
    cmd = [sys.executable, "-m", "orchestrator.cli", "sweep", str(sc), "--out", str(tmp_path / "out"),
           "--workers", "2", "--in-process", "--fmu-dir", str(fmu_dir)]
    for computed, reused in ((4, 0), (0, 4)):
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        assert f"{computed} points computed, {reused} reused, 0 failed" in r.stdout and "batch engine" in r.stdout


def _fmus_with_other_code(fmu_dir, tmp_path, name):
    """A copy of the FMUs where ``name`` claims other model code (its resources/slavemodule.txt)."""
    import shutil
    import zipfile

    out = tmp_path / "other_fmus"
    shutil.copytree(fmu_dir, out)
    src, dst = fmu_dir / f"{name}.fmu", out / f"{name}.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "resources/slavemodule.txt":
                data = data + b"-edited"
            zout.writestr(item, data)
    return out


def test_the_execution_mode_is_not_part_of_a_sweeps_identity_and_a_refusal_says_what_differs(fmu_dir, tmp_path):
    from orchestrator import ScenarioError

    sc = small(tmp_path, stop=0.5, num=2)
    out = tmp_path / "out"
    for batch in (None, False):  # the batch engine and the FMU path, with and without the in-process classes
        for ov in ({"simulation.execution": "in-process"}, {}):
            run_sweep(sc, out, workers=1, fmu_dir=fmu_dir, overrides=ov, batch=batch)
            s = json.loads((out / "summary.json").read_text())
            assert s["reused"] + s["computed"] == 4 and s["failed"] == 0
    assert s["reused"] == 4
    with pytest.raises(ScenarioError, match=r"different sweep \(the overrides differ: worm_dynamics\.k \(not set\) "
                                            r"then, 100\.0 now\)"):
        run_sweep(sc, out, workers=1, fmu_dir=fmu_dir, overrides={"worm_dynamics.k": 100.0})
    sc.write_text(sc.read_text().replace("stop_time = 0.5", "stop_time = 0.25"))
    with pytest.raises(ScenarioError, match=r"the scenario differs: simulation\.stop_time 0\.5 then, 0\.25 now\)"):
        run_sweep(sc, out, workers=1, fmu_dir=fmu_dir)
    sc.write_text(sc.read_text().replace("stop_time = 0.25", "stop_time = 0.5").replace("num = 2", "num = 3"))
    with pytest.raises(ScenarioError, match=r"the points differ \(4 then, 6 now\)"):
        run_sweep(sc, out, workers=1, fmu_dir=fmu_dir)
    sc.write_text(sc.read_text().replace("num = 3", "num = 2"))
    with pytest.raises(ScenarioError, match=r"the FMUs differ: controller \(other model code\)\)"):
        run_sweep(sc, out, workers=1, fmu_dir=_fmus_with_other_code(fmu_dir, tmp_path, "controller"))
    run_sweep(sc, out, workers=1, fmu_dir=fmu_dir)
    assert json.loads((out / "summary.json").read_text())["reused"] == 4


@pytest.mark.parametrize("flags,line", [
    ([], "sweep: batch engine (points stepped together: numpy arrays, bit-identical to the FMUs; --no-batch runs "
         "the FMUs)"),
    (["--batch"], "sweep: batch engine, as --batch asks (points stepped together: numpy arrays, bit-identical"),
    (["--no-batch"], "sweep: FMUs (--no-batch)"),
    (["--no-batch", "--in-process"], "sweep: FMUs (--no-batch; --in-process: their Python classes)"),
    (["--in-process"], "sweep: batch engine (points stepped together: numpy arrays, bit-identical to the FMUs; "
                       "--no-batch runs the FMUs; --in-process does not apply to the batch engine)"),
])
def test_stderr_says_which_engine_runs_whatever_the_flags(fmu_dir, tmp_path, capsys, flags, line):
    from orchestrator.cli import main

    sc = small(tmp_path, stop=0.1, num=1)
    assert main(["sweep", str(sc), "--out", str(tmp_path / "out"), "--workers", "1", "--fmu-dir", str(fmu_dir)]
                + flags) == 0
    err = capsys.readouterr().err
    assert line in err, err
    assert err.count("sweep: batch engine") + err.count("sweep: FMUs") == 1, err


@pytest.mark.parametrize("line, shown, why", [
    ('"controller.p_ref_central_2" = ["2.5 psi", "2.5 psii"]', "'2.5 psii'", "unknown unit 'psii'"),
    ('"controller.p_ref_central_2" = ["2.5 psi", "2 kg"]', "'2 kg'", "is in kg, but the variable is in Pa"),
    ('"worm_dynamics.m1" = [0.1, -0.1]', "-0.1", "is outside its bounds"),
    ('"worm_dynamics.m1,worm_dynamics.m2" = [0.1, -0.1]', "-0.1", "is outside its bounds"),
    ('"worm_dynamics.friction_model" = ["coulomb", "coulmb"]', "'coulmb'", "is not one of"),
    ('"simulation.stop_time" = [1.0, "1 kg"]', "'1 kg'", "is not a time"),
    ('"simulation.stop_time" = [1.0, 1.0005]', "1.0005", "is not a whole number of step_size"),
])
def test_a_bad_value_in_a_sweep_list_is_one_line_naming_its_file_and_line_before_any_point_runs(
        fmu_dir, tmp_path, capsys, line, shown, why):
    """Each point's values get the loader's checks (units, dimension, bounds, choices, the run's
    steps) when the sweep starts, also for a [sweep] inherited through `extends`: one line naming the
    file, the line of the key and the value, exit 2, no --out written; not a failure per point that
    blames a --set the user never gave."""
    from orchestrator import ScenarioError
    from orchestrator.cli import main

    base = (tmp_path / "base.toml").resolve()
    base.write_text(f'extends = "{SCENARIOS / "paper_experiment.toml"}"\n[simulation]\nstop_time = 2\n'
                    f'[sweep]\nkind = "grid"\n[sweep.parameters]\n"controller.protrusion_time" = [1.0, 1.6]\n'
                    f'{line}\n[sweep.outputs]\nfinal = ["worm_dynamics.x1"]\n')
    child = tmp_path / "child.toml"
    child.write_text('extends = "base.toml"\n[simulation]\nname = "child"\n')
    key = line.split(" = ")[0]
    head = f"{base}:8: [sweep.parameters] {key}: {shown}: "
    for out in ("a", "b"):
        with pytest.raises(ScenarioError) as e:
            run_sweep(child, tmp_path / out, workers=1, fmu_dir=fmu_dir, batch=out == "a")
        assert str(e.value).startswith(head) and why in str(e.value) and "--set" not in str(e.value), str(e.value)
    assert main(["sweep", str(child), "--out", str(tmp_path / "cli"), "--fmu-dir", str(fmu_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and head in err[0] and why in err[0] and "--set" not in err[0], err
    assert not any((tmp_path / out).exists() for out in ("a", "b", "cli"))


def test_a_refused_batch_sweep_writes_nothing_and_a_table_without_a_finished_row_is_overwritten(
        fmu_dir, tmp_path, capsys):
    """`sweep S --out J --batch --set simulation.algorithm=jacobi` is refused (exit 2) before J is made,
    so the next correct `sweep S --out J` runs; and a folder whose sweep.csv holds no finished row (a
    header only, as an older refusal left it, or failed rows) is not "a different sweep" to refuse: it
    is overwritten, saying so on stderr."""
    from orchestrator.cli import main

    sc = small(tmp_path, stop=0.1, num=1)
    out = tmp_path / "j"
    args = ["sweep", str(sc), "--out", str(out), "--workers", "1", "--fmu-dir", str(fmu_dir)]
    assert main(args + ["--batch", "--set", "simulation.algorithm=jacobi"]) == 2
    err = capsys.readouterr().err
    assert "--batch: " in err and not out.exists(), err
    assert main(args) == 0
    assert "overwritten" not in capsys.readouterr().err
    assert len(table(out / "sweep.csv")) == 2
    for rows in ("", "0,0.1,0.0,,failed,RuntimeError: x,0.0\n"):   # no finished row, of another sweep
        header = (out / "sweep.csv").read_text().splitlines()[0]
        (out / "sweep.csv").write_text(header + "\n" + rows)
        (out / "sweep.json").write_text(json.dumps({"fingerprint": "another sweep's"}))
        assert main(args) == 0
        err = capsys.readouterr().err
        assert f"{out / 'sweep.csv'} holds no finished point of another sweep; overwritten" in err, err
        assert [r["status"] for r in table(out / "sweep.csv").values()] == ["ok", "ok"]
    # a finished row of another sweep is still refused
    (out / "sweep.json").write_text(json.dumps({"fingerprint": "another sweep's"}))
    assert main(args) == 2
    assert "different sweep" in capsys.readouterr().err


def test_one_point_is_counted_in_the_singular_and_sweep_help_explains_its_options(fmu_dir, tmp_path, capsys):
    from orchestrator.cli import main, make_parser

    sc = tmp_path / "one.toml"
    sc.write_text(f'extends = "{SCENARIOS / "fig4a.toml"}"\n[simulation]\nstop_time = 0.1\n[sweep]\n'
                  f'[sweep.parameters]\n"controller.phi" = [1.0]\n')
    assert main(["sweep", str(sc), "--out", str(tmp_path / "out"), "--workers", "1", "--fmu-dir", str(fmu_dir)]) == 0
    out = capsys.readouterr().out
    assert ": 1 point computed, 0 reused, 0 failed" in out, out
    sweep = next(a for a in make_parser()._subparsers._group_actions[0].choices.items() if a[0] == "sweep")[1]
    helps = {o: a.help for a in sweep._actions for o in a.option_strings}
    for option in ("--out", "--set", "--progress", "--in-process", "--workers", "--batch"):
        assert helps[option], option
