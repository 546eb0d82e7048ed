"""The batch engine's own shortcuts stay bit-identical to single FMU runs: the feedforward evaluated in
time blocks, the ZOH map on stacked rows, the outputs that feed nothing computed at the end only
(``x_cm``, ``elongation``), the one-surface shortcut with the friction limits of a time block at once,
and two surfaces (where neither applies)."""
from __future__ import annotations

import pytest

from orchestrator import load_scenario, run_scenario
from orchestrator.batch import _CHUNK, _Body, run_batch
from tests.conftest import SCENARIOS

FINALS = ["worm_dynamics.x_cm", "worm_dynamics.elongation", "worm_dynamics.f1", "worm_dynamics.v1",
          "controller.mu1"]


@pytest.mark.parametrize("surface", [{}, {"worm_dynamics.surface_boundary": 0.05,
                                          "worm_dynamics.surface_scale_1": 0.5}])
def test_batch_shortcuts_equal_single_fmu_runs(fmu_dir, surface, monkeypatch):
    base = dict(surface, **{"simulation.stop_time": 1.5})  # 1500 steps: more than one time block
    assert 1500 > _CHUNK
    points = [{"controller.ff_frequency": f, "controller.phi": phi} for f, phi in ((0.8, 0.3), (1.3, 2.0), (1.0, 4.5))]
    blocks = []
    real = _Body.block_limits
    monkeypatch.setattr(_Body, "block_limits", lambda self, *mu: blocks.append(real(self, *mu)) or blocks[-1])
    values = run_batch(SCENARIOS / "fig4a.toml", points, FINALS, base, fmu_dir)
    assert len(blocks) == 2 and all((b is None) == bool(surface) for b in blocks)  # the shortcut taken or not
    for p, got in zip(points, values):
        sc = load_scenario(SCENARIOS / "fig4a.toml", dict(base, **p), fmu_dir)
        sc.record = [tuple(c.split(".", 1)) for c in FINALS]
        res = run_scenario(sc, None, write_csv=False, plots=False, analysis=False)
        for col in FINALS:
            assert got[col] == res[col][-1], (p, col)
