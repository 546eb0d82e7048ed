"""Every bench script answers --help with its usage (and runs nothing): `python bench/X.py --help`."""
from __future__ import annotations

import subprocess
import sys

import pytest

from tests.conftest import ROOT

SCRIPTS = sorted((ROOT / "bench").glob("*.py"))


def test_there_are_bench_scripts():
    assert len(SCRIPTS) >= 10, SCRIPTS


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_bench_script_answers_help_with_its_usage(script, tmp_path):
    # run from an empty folder: a script that took --help for a folder or a file would fail or write there
    r = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, cwd=tmp_path,
                       timeout=600)  # a hang guard only: --help prints and exits
    assert r.returncode == 0, f"{script.name} --help: exit {r.returncode}\n{r.stderr[-2000:]}"
    assert r.stdout.startswith(f"usage: {script.name}"), f"{script.name} --help printed:\n{r.stdout[:500]}"
    assert "Traceback" not in r.stderr and list(tmp_path.iterdir()) == [], (r.stderr[-2000:], list(tmp_path.iterdir()))
