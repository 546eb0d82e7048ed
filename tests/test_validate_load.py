"""`worm-cosim validate` loads the FMU through its binary; the binary checks the GUID it is given."""
from __future__ import annotations

import re
import shutil
import zipfile
from pathlib import Path

import pytest

from orchestrator.validate import validate
from tests.conftest import ROOT


def _variant(src: Path, dst: Path, edit_md=None, edit_binary=None) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if edit_md and item.filename == "modelDescription.xml":
                data = edit_md(data)
            if edit_binary and item.filename.startswith("binaries/linux64/"):
                data = edit_binary(data)
            zout.writestr(item, data)
    return dst


def _new_guid(md: bytes) -> bytes:
    return re.sub(rb'guid="\{[^}]*\}"', b'guid="{00000000-0000-0000-0000-000000000000}"', md, count=1)


def _bogus_vr(md: bytes) -> bytes:
    # the first output's valueReference points past the FMU's variables
    return re.sub(rb'(causality="output"[^>]*?valueReference=")\d+"|(valueReference=")\d+("[^>]*causality="output")',
                  lambda m: (m.group(1) + b'999"') if m.group(1) else (m.group(2) + b"999" + m.group(3)), md,
                  count=1)


def test_a_good_fmu_passes(fmus):
    assert validate([fmus["controller"]]) == {str(fmus["controller"]): []}


@pytest.mark.parametrize("variant, expected", [
    ("truncated", "cannot load"),  # dlopen's error, or the signal a truncated mapping raises (SIGBUS)
    ("guid", "is not this FMU's GUID"),
    ("vr", "valueReference 999"),
])
def test_validate_loads_the_binary(fmus, tmp_path, variant, expected):
    src = fmus["controller"]
    dst = tmp_path / f"{variant}.fmu"
    if variant == "truncated":
        _variant(src, dst, edit_binary=lambda b: b[: len(b) // 3])
    elif variant == "guid":
        _variant(src, dst, edit_md=_new_guid)
    else:
        _variant(src, dst, edit_md=_bogus_vr)
        assert b'999"' in zipfile.ZipFile(dst).read("modelDescription.xml")
    problems = validate([dst])[str(dst)]
    assert any(expected in p for p in problems), problems


def test_a_run_with_a_foreign_guid_is_refused_on_both_paths(fmus, fmu_dir, tmp_path):
    from orchestrator import FMICallError, run_scenario

    dst = _variant(fmus["worm_dynamics"], tmp_path / "worm_dynamics.fmu", edit_md=_new_guid)
    for execution in ("binary", "in-process"):
        with pytest.raises(FMICallError) as e:
            run_scenario({"simulation": {"stop_time": 0.01, "execution": execution},
                          "components": {"w": {"fmu": str(dst)}}}, None, plots=False, analysis=False)
        assert e.value.call == "fmi2Instantiate" and "is not this FMU's GUID" in str(e.value), str(e.value)


def test_a_model_description_missing_a_variable_is_said_plainly(fmus, tmp_path):
    dst = _variant(fmus["controller"], tmp_path / "missing.fmu", edit_md=lambda md: re.sub(
        rb'<ScalarVariable[^>]*name="f_a".*?</ScalarVariable>', b"", md, count=1, flags=re.S))
    problems = validate([dst])[str(dst)]
    assert problems and all("list index out of range" not in p for p in problems)
    assert any("a ScalarVariable is missing" in p for p in problems), problems


# --------------------------------------------------------------------------- the command line
def _cli(argv, capsys):
    from orchestrator.cli import main

    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err.strip()


def test_validate_refuses_an_fmi3_fmu_and_points_to_docs_fmi3(fmus, tmp_path, capsys):
    """An FMI 3.0 FMU is named as such (exit 2), not blamed for a missing binaries/linux64/ binary."""
    from fmus.build import build

    build(tmp_path, names=["controller"], log=lambda *a: None, fmi=3)
    fmu3 = tmp_path / "fmi3" / "controller.fmu"
    for argv in (["validate", str(fmu3)], ["validate", str(fmus["pneumatics"]), str(fmu3)],
                 ["validate", "controller", "--fmu-dir", str(fmu3.parent)]):
        rc, out, err = _cli(argv, capsys)
        assert rc == 2 and out == "" and len(err.splitlines()) == 1, (argv, rc, out, err)
        assert f"{fmu3} is an FMI 3.0 FMU (fmiVersion 3.0): validate checks FMI 2.0 FMUs; see docs/fmi3.md" in err, err
        assert "binaries/linux64" not in err and str(fmus["pneumatics"]) not in err, err
    doc = " ".join((ROOT / "docs" / "fmi3.md").read_text().split())
    assert "given an FMI 3.0 FMU, `worm-cosim validate` names it as one, points here and exits 2" in doc


def test_validate_looks_names_up_in_the_fmu_folder_and_says_where(fmu_dir, tmp_path, monkeypatch, capsys):
    """`validate controller` finds controller.fmu in --fmu-dir, $WORM_FMU_DIR or build/fmus (as --help says);
    a name found nowhere is an error naming the places it looked."""
    shutil.copytree(fmu_dir, tmp_path / "build" / "fmus")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("WORM_FMU_DIR", raising=False)
    rc, out, err = _cli(["validate", "controller"], capsys)
    assert rc == 0 and out == f"{Path('build') / 'fmus' / 'controller.fmu'}: no problems\n", (out, err)
    rc, out, err = _cli(["validate", "controller.fmu", "pneumatics", "--fmu-dir", str(fmu_dir)], capsys)
    assert rc == 0 and out.splitlines() == [f"{fmu_dir / 'controller.fmu'}: no problems",
                                            f"{fmu_dir / 'pneumatics.fmu'}: no problems"], (out, err)
    monkeypatch.setenv("WORM_FMU_DIR", str(fmu_dir))
    rc, out, err = _cli(["validate", "worm_dynamics"], capsys)
    assert rc == 0 and out == f"{fmu_dir / 'worm_dynamics.fmu'}: no problems\n", (out, err)
    rc, out, err = _cli(["validate", "contoller"], capsys)
    assert rc == 2 and out == "" and len(err.splitlines()) == 1, err
    assert f"FMU 'contoller' not found (looked for contoller, {fmu_dir / 'contoller.fmu'}" in err, err
    assert f"WORM_FMU_DIR={fmu_dir}" in err, err
    monkeypatch.delenv("WORM_FMU_DIR")
    rc, out, err = _cli(["validate", "contoller"], capsys)
    assert rc == 2 and "build/fmus/contoller.fmu" in err and "--fmu-dir or WORM_FMU_DIR" in err, err
    rc, out, err = _cli(["validate", "build/fmus"], capsys)
    assert rc == 2 and "is a folder" in err and "--fmu-dir build/fmus" in err, err
    from orchestrator.cli import make_parser

    sub = next(a for a in make_parser()._actions if a.dest == "command").choices
    text = sub["validate"].format_help()
    assert "scenario" not in text and "names" in text and "FMI 3.0" in text, text
