"""A sweep loads its scenario once per point: model descriptions, FMU listings and TOML are read once
per content.  The caches must be invisible: a changed file is read again, a caller's edits stay its own."""
from __future__ import annotations

import shutil
import zipfile

from orchestrator.modelinfo import read_model_info
from orchestrator.scenario import load_scenario
from tests.conftest import SCENARIOS


def _rewrite(fmu, old: bytes, new: bytes):
    """The FMU rewritten in place (same path and inode) with its model description edited."""
    with zipfile.ZipFile(fmu) as z:
        items = [(i, z.read(i.filename)) for i in z.infolist()]
    with open(fmu, "r+b") as fh:
        fh.truncate(0)
        with zipfile.ZipFile(fh, "w") as z:
            for info, data in items:
                if info.filename == "modelDescription.xml":
                    assert old in data
                    data = data.replace(old, new)
                z.writestr(info, data)


def test_a_rewritten_fmu_is_read_again(fmu_dir, tmp_path):
    fmu = tmp_path / "worm_dynamics.fmu"
    shutil.copy(fmu_dir / "worm_dynamics.fmu", fmu)
    first = read_model_info(fmu)
    assert first.variables["k"].description == "axial stiffness of the central actuator"
    first.variables.pop("k")  # the caller's copy
    assert "k" in read_model_info(fmu).variables
    _rewrite(fmu, b"axial stiffness of the central actuator", b"axial stiffness of the central actuatoR")
    assert read_model_info(fmu).variables["k"].description.endswith("actuatoR")


def test_a_rewritten_scenario_is_read_again(fmu_dir, tmp_path):
    sc = tmp_path / "s.toml"
    text = (SCENARIOS / "fig4a.toml").read_text()
    assert "stop_time = 60.0" in text
    for stop in (1.0, 2.0):
        sc.write_text(text.replace("stop_time = 60.0", f"stop_time = {stop}"))
        assert load_scenario(sc, fmu_dir=fmu_dir).stop_time == stop
    a = load_scenario(sc, fmu_dir=fmu_dir)
    a.raw["simulation"]["stop_time"] = 99.0  # the caller's copy
    a.components["worm_dynamics"].parameters["k"] = 1.0
    b = load_scenario(sc, fmu_dir=fmu_dir)
    assert b.raw["simulation"]["stop_time"] == 2.0 and b.components["worm_dynamics"].parameters["k"] == 200.0


def test_an_fmu_built_from_other_model_sources_is_said_once_and_recorded(fmu_dir, tmp_path, monkeypatch, capsys):
    """build/fmus left from before a ``git pull`` (here: this checkout's sources made to give another
    package name): loading names the FMU and the fix on stderr, once, and in the scenario's warnings
    (summary.json); ``worm-cosim run`` does not say it twice; an FMU built from these sources says nothing."""
    from orchestrator import scenario as sc_mod
    from orchestrator.cli import main

    exp = SCENARIOS / "paper_experiment.toml"
    assert load_scenario(exp, None, fmu_dir).warnings == []
    assert "was built from other model sources" not in capsys.readouterr().err
    monkeypatch.setattr(sc_mod, "_CURRENT", {"pneumatics": "_worm_pneumatics_0123456789"})
    monkeypatch.setattr(sc_mod, "STALE_PRINTED", set())
    for _ in range(2):
        warnings = load_scenario(exp, None, fmu_dir).warnings
        assert len(warnings) == 1 and f"{fmu_dir / 'pneumatics.fmu'} was built from other model sources" in warnings[0]
        assert "_worm_pneumatics_0123456789" in warnings[0] and "`worm-cosim build`" in warnings[0]
    err = capsys.readouterr().err
    assert err.count("was built from other model sources") == 1 and err.startswith("worm-cosim: warning: component 'pneumatics'")
    out = tmp_path / "run"
    assert main(["run", str(exp), "--out", str(out), "--fmu-dir", str(fmu_dir), "--set", "simulation.stop_time=0.01"]) == 0
    assert capsys.readouterr().err.count("was built from other model sources") == 0  # said already, at the first load
    import json

    assert any("was built from other model sources" in w for w in json.loads((out / "summary.json").read_text())["warnings"])
