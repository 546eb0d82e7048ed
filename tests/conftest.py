"""Shared fixtures: the three FMUs are built once per test session, with the native wrapper."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """The batch engine's compiled C loops (``fmus/common/vector_libm.py``) go to a folder of the
    session, not the user's cache (``$WORM_COSIM_CACHE``; subprocesses inherit it)."""
    old = os.environ.get("WORM_COSIM_CACHE")
    os.environ["WORM_COSIM_CACHE"] = str(tmp_path_factory.mktemp("worm_cosim_cache"))
    yield
    if old is None:
        os.environ.pop("WORM_COSIM_CACHE", None)
    else:
        os.environ["WORM_COSIM_CACHE"] = old


@pytest.fixture(scope="session", autouse=True)
def _batch_c_forms_on():
    """The batch engine's C forms on whatever the user's ``WORM_BATCH_C`` (the tests of the numpy path
    set it themselves), so that the C-form tests test them rather than skip."""
    old = os.environ.pop("WORM_BATCH_C", None)
    yield
    if old is not None:
        os.environ["WORM_BATCH_C"] = old


def c_form_or_skip(kernel, reason: str):
    """``kernel`` (a C form from ``orchestrator/batch_kernels.py``); a skip only where there is no C
    compiler (a platform requirement), else a failure when the C form could not be made."""
    from fmus.common import native

    if kernel is None:
        if native.find_compiler() is None:
            pytest.skip("no C compiler")
        pytest.fail(f"no C form: {reason}")
    return kernel


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    """A folder holding worm_dynamics.fmu, pneumatics.fmu and controller.fmu, freshly built.

    Set WORM_TEST_FMU_DIR to reuse FMUs built beforehand (e.g. by `worm-cosim build`).
    """
    given = os.environ.get("WORM_TEST_FMU_DIR")
    if given:
        return Path(given)
    from fmus.build import build

    out = tmp_path_factory.mktemp("fmus")
    build(out, log=lambda *a: None)
    return out


@pytest.fixture(scope="session")
def fmus(fmu_dir):
    return {p.stem: p for p in fmu_dir.glob("*.fmu")}
