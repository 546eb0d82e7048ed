"""The FMUs as FMUs: validation, model description content, importers' life cycle."""
from __future__ import annotations

import subprocess
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest

from fmus import MODELS
from fmus.build import table_of
from orchestrator.validate import validate


@pytest.mark.parametrize("name", MODELS)
def test_fmpy_validate_and_project_rules_are_clean(fmus, name):
    assert validate([fmus[name]]) == {str(fmus[name]): []}


@pytest.mark.parametrize("name", MODELS)
def test_model_description_follows_the_variable_table(fmus, name):
    table = table_of(name)
    with zipfile.ZipFile(fmus[name]) as z:
        root = ElementTree.fromstring(z.read("modelDescription.xml"))
        names = z.namelist()
    cs = root.find("CoSimulation")
    assert cs.get("needsExecutionTool") == "false"
    assert cs.get("canGetAndSetFMUstate") == "true"
    assert f"binaries/linux64/{name}.so" in names
    assert not any(n.startswith("binaries/win64") for n in names)
    assert not any("vector_libm" in n or "c_form" in n for n in names), names  # build/batch-only modules
    units = {u.get("name") for u in root.iter("Unit")}
    svs = root.find("ModelVariables").findall("ScalarVariable")
    assert [sv.get("name") for sv in svs] == [v.name for v in table]
    for sv, var in zip(svs, table):
        assert sv.get("causality") == var.causality
        assert sv.get("variability") == var.variability
        typ = sv.find(var.type)
        if var.type == "Real":
            assert typ.get("unit") == var.unit and var.unit in units
        if var.min is not None:
            assert float(typ.get("min")) == var.min
        if var.causality == "output":
            assert sv.get("initial") == "calculated"
    outputs = [i + 1 for i, v in enumerate(table) if v.causality == "output"]
    iu = [int(u.get("index")) for u in root.find("ModelStructure/InitialUnknowns")]
    assert iu == outputs
    # the FMU ships its own Python code, pythonfmu included, and no numpy
    from fmus.build import package_name, sources

    pkg = package_name(name, sources(name))  # unique per model and revision: FMUs never shadow each other
    assert "resources/pythonfmu/fmi2slave.py" in names
    assert f"resources/{pkg}/{name}/model.py" in names
    assert f"resources/{pkg}/common/vartable.py" in names
    assert zipfile.ZipFile(fmus[name]).read("resources/slavemodule.txt").decode().strip() == f"{pkg}_slave"
    import ast

    for n in names:
        if n.startswith(f"resources/{pkg}/") and n.endswith(".py"):
            text = zipfile.ZipFile(fmus[name]).read(n)
            assert b"from fmus" not in text, n
            # no module-level numpy import (elementwise.py imports it lazily, for arrays only)
            for node in ast.parse(text).body:
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                    assert not any(m.split(".")[0] in ("numpy", "scipy") for m in mods), (n, mods)


def _slave(path, name="inst"):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(path))
    d = extract(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return fmu, vr


def test_two_instances_in_one_process_are_independent(fmus):
    a, vr = _slave(fmus["worm_dynamics"], "a")
    b, _ = _slave(fmus["worm_dynamics"], "b")
    for fmu, force in ((a, 1.0), (b, -2.0)):
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setReal([vr["mu1"], vr["mu2"]], [0.0, 0.0])
        fmu.exitInitializationMode()
        fmu.setReal([vr["f_a"]], [force])
    for i in range(100):
        a.doStep(i * 1e-3, 1e-3)
        b.doStep(i * 1e-3, 1e-3)
    xa, xb = a.getReal([vr["x2"]])[0], b.getReal([vr["x2"]])[0]
    assert xa > 0 > xb
    assert xb == pytest.approx(-2.0 * xa, rel=1e-12)  # linear system, no friction
    for fmu in (a, b):
        fmu.terminate()
        fmu.freeInstance()


def test_instantiate_and_free_100_times(fmus):
    fmu, vr = _slave(fmus["controller"])
    for i in range(100):
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.doStep(0.0, 1e-3)
        assert fmu.getReal([vr["f_a"]])[0] == pytest.approx(19.0)
        fmu.terminate()
        fmu.fmi2FreeInstance(fmu.component)


def test_fmu_state_round_trip_is_exact(fmus):
    fmu, vr = _slave(fmus["worm_dynamics"])
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    out = [vr[n] for n in ("x1", "v1", "x2", "v2")]

    def run(n0, n):
        for i in range(n0, n0 + n):
            t = i * 1e-3
            fmu.setReal([vr["f_a"], vr["mu1"], vr["mu2"]],
                        [20.0 * np.sin(2 * np.pi * t), 1.0 if t % 1 < 0.5 else 0.1, 0.1])
            fmu.doStep(t, 1e-3)
        return fmu.getReal(out)

    run(0, 300)
    state = fmu.getFMUState()
    first = run(300, 400)
    fmu.setFMUState(state)
    again = run(300, 400)
    assert first == again
    blob = fmu.serializeFMUState(state)
    fmu.freeFMUState(state)
    restored = fmu.deserializeFMUState(blob)
    fmu.setFMUState(restored)
    assert run(300, 400) == first
    fmu.terminate()
    fmu.freeInstance()


@pytest.mark.parametrize("model,var,value,bound", [
    ("worm_dynamics", "m1", -0.2, "[1e-06, inf] kg"),
    ("pneumatics", "duty_central", 1.5, "[0, 1]"),
])
def test_bad_values_are_refused_with_fmi2error_naming_variable_and_bound(fmus, model, var, value, bound):
    from orchestrator import FMICallError, load_scenario
    from orchestrator.components import FMUComponent
    from orchestrator.modelinfo import read_model_info

    info = read_model_info(fmus[model])
    comp = FMUComponent("dut", fmus[model], info)
    comp.bind([], [], [], [])
    with pytest.raises(FMICallError) as err:
        comp.setup({var: value}, 0.0, 1.0)
    comp.safe_stop()
    text = str(err.value)
    assert "fmi2SetReal" in text and "error" in text
    assert var in text and bound in text


def _c_host(tmp_path):
    from fmus.common import native

    host = tmp_path / "host"
    src = native.SOURCE.parent.parent.parent.parent / "tests" / "c_host" / "host.c"
    r = subprocess.run([native.find_compiler(), "-O2", "-I", str(native.SOURCE.parent), "-o", str(host), str(src),
                        "-ldl", "-lpthread"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return host


def test_the_real_fmus_run_in_a_plain_c_host_with_rtld_local(fmus, tmp_path):
    """worm_dynamics and controller in a C process (no Python host, no LD_PRELOAD), against the pure model."""
    import os
    from fmpy import extract, read_model_description

    from fmus.worm_dynamics.model import WormDynamics

    host = _c_host(tmp_path)
    md = read_model_description(str(fmus["worm_dynamics"]))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    d = extract(str(fmus["worm_dynamics"]), str(tmp_path / "wd"))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "LD_PRELOAD", "WORM_FMU"))}
    r = subprocess.run([str(host), d, "worm_dynamics", md.guid, "500", "0.001",
                        "set", f"{vr['m1']}=0.3", f"i:{vr['friction_model']}=0",
                        "input", f"{vr['f_a']}=2.5", f"{vr['mu1']}=1.0", f"{vr['mu2']}=0.1",
                        "print", str(vr["x1"]), str(vr["x2"]), f"i:{vr['stuck1']}"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    last = r.stdout.strip().splitlines()[-1].split(",")
    w = WormDynamics()
    w.m1, w.mu1, w.mu2, w.f_a = 0.3, 1.0, 0.1, 2.5
    w.initialize()
    for n in range(500):
        w.step(n * 1e-3, 1e-3)
    assert float(last[1]) == pytest.approx(w.x1, abs=1e-15) and float(last[2]) == pytest.approx(w.x2, rel=1e-12)
    assert int(last[3]) == w.stuck1
    # a bad value through the C host: fmi2Error and a message naming the variable and bound
    r = subprocess.run([str(host), d, "worm_dynamics", md.guid, "1", "0.001", "set", f"{vr['m2']}=-1"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 1 and "m2 = -1.0 is outside its bounds [1e-06, inf] kg" in r.stderr


POISON = "numpy imported inside an FMU"


@pytest.fixture(scope="module")
def python_without_numpy(tmp_path_factory):
    """A venv of this environment's base interpreter with no site packages of anyone else and a
    poisoned ``numpy`` in its own: importing numpy there fails, loudly, whatever the machine has."""
    import os
    import sys
    import venv

    d = tmp_path_factory.mktemp("nonumpy") / "venv"
    venv.EnvBuilder(system_site_packages=False, with_pip=False, symlinks=True).create(d)
    py = d / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import site; print(site.getsitepackages()[0])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    (Path(site) / "numpy").mkdir()
    (Path(site) / "numpy" / "__init__.py").write_text(f"raise ImportError({POISON!r})\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    for flags in ([], ["-I"], ["-I", "-S"]):
        r = subprocess.run([str(py), *flags, "-c", "import numpy"], capture_output=True, text=True, env=env)
        assert r.returncode != 0 and "Error" in r.stderr, (flags, r.stderr)
    r = subprocess.run([str(py), "-c", "import sys; print(sys.prefix != sys.base_prefix)"],
                       capture_output=True, text=True, env=env)
    assert r.stdout.strip() == "True", "not a venv"
    assert sys.base_prefix in subprocess.run([str(py), "-c", "import sys; print(sys.base_prefix)"],
                                             capture_output=True, text=True).stdout
    return py


def _constant_inputs(table):
    """One value per Real input, inside its bounds (a third of the way up; SI)."""
    span = {"Pa": (0.0, 2e4), "m": (0.0, 0.01), "N": (0.0, 9.0), "1": (0.0, 1.0)}
    out = {}
    for v in table:
        if v.causality == "input" and v.type == "Real":
            lo, hi = span.get(v.unit, (0.0, 1.0))
            lo = v.min if v.min is not None and v.min > -1e300 else lo
            hi = v.max if v.max is not None and v.max < 1e300 else hi
            out[v.name] = lo + (hi - lo) / 3.0
    return out


@pytest.mark.parametrize("name", MODELS)
def test_the_fmus_run_in_a_python_that_cannot_import_numpy(fmus, tmp_path, python_without_numpy, name):
    """Each FMU in the plain C host, embedding a Python whose numpy import fails (``python_without_numpy``),
    gives every Real output, every step, equal to the pure model's (the CSV prints 17 digits)."""
    import importlib
    import os
    from fmpy import extract, read_model_description

    from orchestrator.monolithic import make_model

    host = _c_host(tmp_path)
    table = importlib.import_module(f"fmus.{name}.variables").TABLE
    md = read_model_description(str(fmus[name]))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    d = extract(str(fmus[name]), str(tmp_path / name))
    inputs = _constant_inputs(table)
    outs = [v.name for v in table if v.causality == "output" and v.type == "Real"]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "LD_PRELOAD", "WORM_FMU", "VIRTUAL_ENV"))}
    env["WORM_FMU_PYTHON"] = str(python_without_numpy)
    steps = 300
    r = subprocess.run([str(host), "--log", d, name, md.guid, str(steps), "0.001",
                        "input", *[f"{vr[k]}={v!r}" for k, v in inputs.items()],
                        "print", *[str(vr[o]) for o in outs]],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert POISON not in r.stderr
    assert "via WORM_FMU_PYTHON" in r.stderr  # the poisoned venv's interpreter was embedded
    rows = [[float(x) for x in ln.split(",")] for ln in r.stdout.strip().splitlines()[1:]]
    assert len(rows) == steps + 1
    pure = make_model(name)
    pure.initialize(0.0)  # the host sets the inputs before each step, not before initialisation
    for k, v in inputs.items():
        setattr(pure, k, v)
    want = [[0.0] + [float(getattr(pure, o)) for o in outs]]
    for n in range(steps):
        pure.step(n * 1e-3, 1e-3)
        want.append([(n + 1) * 1e-3] + [float(getattr(pure, o)) for o in outs])
    moved = 0
    for j, o in enumerate(outs, start=1):
        assert [row[j] for row in rows] == [w[j] for w in want], f"{name}.{o}"
        moved += want[-1][j] != want[0][j]
    assert moved >= 1, f"no output of {name} moved: the comparison says nothing"


def test_fmpy_simulate_fmu_runs_the_controller(fmus):
    from fmpy import simulate_fmu

    res = simulate_fmu(str(fmus["controller"]), stop_time=2.0, step_size=1e-3, output_interval=1e-3,
                       start_values={"mode": 0, "ff_frequency": 1.0}, output=["f_a", "mu1", "mu2"])
    t = res["time"]
    # the output after fmi2DoStep(t, h) is the value sampled at t and held over [t, t + h]
    assert res["f_a"][0] == pytest.approx(19.0)
    assert np.allclose(res["f_a"][1:], 19.0 * (1 + np.sin(2 * np.pi * t[:-1])), rtol=0, atol=1e-9)
    assert set(np.unique(res["mu1"])) == {0.1, 1.0}
