"""HIL building blocks without a rig: [hil] parsing errors, software PWM, safety rules, pacing,
the log ring and its reader."""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from orchestrator.errors import ScenarioError
from orchestrator.hil.daq import SoftPwm, Tick, parse_hil
from orchestrator.hil.logwriter import RingLog, read_log
from orchestrator.hil.pacing import LatencyStats, Pacer, timing_headline
from orchestrator.hil.safety import Safety
from orchestrator.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "hil_gait.toml"
PSI = 6894.757293168361


@pytest.fixture(scope="module")
def scenario(fmu_dir):
    return load_scenario(SCENARIO, fmu_dir=fmu_dir)


@pytest.fixture(scope="module")
def cfg(scenario, tmp_path_factory):
    # the shipped latch file lives under results/: a test's over-pressure trip must not set it
    # (a later `worm-cosim hil` would refuse to start); test_latch_persisted_by_default checks it
    return parse_hil(scenario, {"safety.latch_file": str(tmp_path_factory.mktemp("latch") / "latch.json")})


# ------------------------------------------------------------------ config
def test_hil_gait_config(cfg):
    assert cfg.rate == pytest.approx(1000.0)
    assert [s.name for s in cfg.sensors] == ["rear", "central", "front"]
    assert [(v.name, v.kind) for v in cfg.valves] == [("rear", "counter"), ("central", "digital"),
                                                      ("front", "counter")]
    s = cfg.sensor("rear")
    # ASDX +-5 psi differential (port 2 open to air), 10 %..90 % of 5 V: 0.5 V = -5 psi, 2.5 V = 0 psi,
    # 4.5 V = 5 psi; below atmosphere reads negative (no clipping at 0): docs/hil.md's table
    for i in range(3):
        s = cfg.sensors[i]
        assert s.to_pressure(0.5) == pytest.approx(-5 * PSI)
        assert s.to_pressure(2.5) == pytest.approx(0.0, abs=1e-9)
        assert s.to_pressure(4.5) == pytest.approx(5 * PSI)
        assert s.to_volts(1.2 * PSI) == pytest.approx(2.98) and s.to_volts(3 * PSI) == pytest.approx(3.7)
        assert s.to_pressure(2.3) == pytest.approx(-0.5 * PSI)
        assert s.band == pytest.approx((0.25, 4.75))
    s = cfg.sensor("rear")
    assert cfg.safety.p_limit["central"] == pytest.approx(4 * PSI)
    assert cfg.valves[0].command == ("controller", "duty_rear")


@pytest.mark.parametrize("override, key, words", [
    ({"sensors.rear.channel": "Dev1/ao0"}, "[hil.sensors.rear] channel", "analog input"),
    ({"sensors.rear.reads": "pneumatics.duty_rear"}, "[hil.sensors.rear] reads", "expected a Real output"),
    ({"sensors.rear.band": ["0.6 V", "4.75 V"]}, "[hil.sensors.rear] band", "output span"),
    ({"sensors.rear.chanel": "Dev1/ai0"}, "[hil.sensors.rear] chanel", "did you mean 'channel'"),
    ({"sensors.front.channel": "Dev1/ai0"}, "[hil.sensors.front] channel", "also used by"),
    ({"valves.central.kind": "counter", "valves.central.channel": "Dev1/ctr2"}, "[hil.valves]", "the PCI-6229 has 2"),
    ({"valves.central.frequency": "300 Hz"}, "[hil.valves.central] frequency", "whole number of ticks"),
    ({"valves.rear.channel": "Dev1/port0/line1"}, "[hil.valves.rear] channel", "not a counter"),
    ({"safety.p_limit.rear": "6 psi"}, "[hil.safety] p_limit", "could never trip"),
    ({"safety.p_limit.middle": "1 psi"}, "[hil.safety] p_limit", "not a sensor"),
    ({"safety.max_gap": "1 ms"}, "[hil.safety] max_gap", "at least two periods"),
    ({"safety.watchdog_line": "Dev1/port0/line0"}, "[hil.safety] watchdog_line", "also a valve line"),
    ({"daq.timing": "hwtsp"}, "[hil.daq] timing", "not one of"),
    ({"timing.spin": "2 ms"}, "[hil.timing] spin", "shorter than the period"),
    ({"plant": "pneumatic"}, "[hil] plant", "did you mean 'pneumatics'"),
    ({"sensors.rear.channel2": "Dev1/ai1"}, "[hil.sensors.rear] channel2", "'Dev1/ai1' is also used by "
                                                                           "hil.sensors.central"),
    ({"sensors.rear.channel2": "Dev1/ai0"}, "[hil.sensors.rear] channel2", "also used by hil.sensors.rear"),
    ({"sensors.rear.channel2": "Dev1/ai3", "sensors.front.channel2": "Dev1/ai3"}, "[hil.sensors.front] channel2",
     "also used by hil.sensors.rear"),
    ({"sensors.rear.channel2": "Dev1/port0/line3"}, "[hil.sensors.rear] channel2", "not an analog input"),
    ({"sensors.rear.valve": "rearr"}, "[hil.sensors.rear] valve", "did you mean 'rear'"),
    ({"safety.fill_duty": 1.5}, "[hil.safety] fill_duty", "a duty in (0, 1]"),
    ({"safety.vent_time": "1 ms"}, "[hil.safety] vent_time", "at least two periods"),
    ({"safety.disagree_tolerance": "0 psi"}, "[hil.safety] disagree_tolerance", "must be > 0"),
    ({"safety.fill_rise": "0.03 V"}, "[hil.safety] fill_rise", "expected Pa"),
])
def test_config_errors_name_the_flag_and_key(scenario, override, key, words):
    """Each value given as an override (``--set hil.KEY=VALUE``): the error blames that flag, not the file."""
    with pytest.raises(ScenarioError) as e:
        parse_hil(scenario, override)
    msg = str(e.value)
    assert any(msg.startswith(f"--set hil.{k}={v}: ") for k, v in override.items()), msg
    assert key in msg and words in msg and str(SCENARIO) not in msg, msg


def _edited_copy(tmp_path, old, new, fmu_dir):
    """hil_gait.toml with one line edited, as a file of its own (its extends made absolute)."""
    text = SCENARIO.read_text().replace('extends = "paper_experiment.toml"',
                                        f'extends = "{SCENARIO.parent / "paper_experiment.toml"}"')
    assert old in text
    path = tmp_path / "hil_edit.toml"
    path.write_text(text.replace(old, new, 1))
    return path, load_scenario(path, fmu_dir=fmu_dir)


def test_config_error_names_the_file_and_line(tmp_path, fmu_dir):
    path, sc = _edited_copy(tmp_path, 'channel = "Dev1/ctr0"', 'channel = "Dev1/ctrX"', fmu_dir)
    with pytest.raises(ScenarioError) as e:
        parse_hil(sc)
    msg = str(e.value)
    assert msg.startswith(f"{path}:") and "[hil.valves.rear] channel" in msg, msg
    line = int(msg[len(str(path)) + 1:].split(":")[0])
    assert 'channel = "Dev1/ctrX"' in path.read_text().splitlines()[line - 1]


def test_a_key_typo_given_by_set_blames_the_flag_and_suggests_the_key(scenario, tmp_path, fmu_dir, capsys):
    """`--set hil.timing.clok=1`: the flag and the key named, the close match offered; no file line."""
    from orchestrator.cli import main

    with pytest.raises(ScenarioError) as e:
        parse_hil(scenario, {"timing.clok": 1})
    assert str(e.value).startswith("--set hil.timing.clok=1: [hil.timing] clok: unknown key (did you mean 'clock'?)")
    rc = main(["hil", str(SCENARIO), "--out", str(tmp_path / "o"), "--fmu-dir", str(fmu_dir),
               "--set", "hil.timing.clok=1"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert "--set hil.timing.clok=1: [hil.timing] clok: unknown key (did you mean 'clock'?)" in err
    assert str(SCENARIO) not in err
    # the same typo in the file blames the file's line
    path, sc = _edited_copy(tmp_path, 'spin = ', 'spn = ', fmu_dir)
    with pytest.raises(ScenarioError, match=r"hil_edit.toml:\d+: \[hil.timing\] spn: unknown key \(did you mean 'spin'"):
        parse_hil(sc)


def test_no_hil_section(fmu_dir):
    sc = load_scenario(ROOT / "scenarios" / "paper_experiment.toml", fmu_dir=fmu_dir)
    with pytest.raises(ScenarioError, match=r"no \[hil\] section"):
        parse_hil(sc)


# ------------------------------------------------------------------ software PWM
@pytest.mark.parametrize("duty", [0.0, 0.03, 0.25, 0.5, 0.777, 1.0])
def test_soft_pwm_mean_duty_is_exact(duty):
    pwm = SoftPwm(50.0, 1e-3)            # 20 ticks per period
    levels = [pwm.level(duty) for _ in range(20 * 200)]
    assert np.mean(levels) == pytest.approx(duty, abs=1.0 / (20 * 200) + 1e-12)
    # one period is one pulse: on for a block, then off
    first = levels[:20]
    assert first == sorted(first, reverse=True)


def test_soft_pwm_handles_nan_and_skips():
    pwm = SoftPwm(100.0, 1e-3)            # 10 ticks per period
    assert [pwm.level(float("nan")) for _ in range(10)] == [False] * 10   # NaN: closed for the period
    pwm = SoftPwm(100.0, 1e-3)
    assert [pwm.level(0.5) for _ in range(3)] == [True, True, True]       # phases 0..2 of 5 on
    assert pwm.level(0.5, advance=7) is False                            # 6 ticks skipped: phase 9, off
    assert pwm.level(0.9) is True and pwm.on == 9                         # phase 0: the new duty latches
    pwm = SoftPwm(100.0, 1e-3)
    pwm.level(0.3)                                                        # phase 0 of a 3-on period
    assert pwm.level(0.8, advance=13) is True and pwm.on == 8             # crossed a boundary: phase 3 of 8
    assert pwm.phase == 4


# ------------------------------------------------------------------ safety
def _tick(i, wake_ns, skipped=0):
    t = Tick()
    t.index, t.wake_ns, t.skipped, t.late_ns = i, wake_ns, skipped, 0
    return t


def test_safety_band_and_stale(cfg):
    s = Safety(cfg)
    ok = [0.5, 0.6, 0.7]
    for k in range(3):
        assert s.check_sensors([v + 1e-4 * k for v in ok], [0.0] * 3, k, k * 1e-3)
    assert not s.tripped
    assert s.check_sensors([0.02, 0.6, 0.7], [0.0] * 3, 3, 0.003)   # one out-of-band sample: debounced
    assert not s.check_sensors([0.02, 0.6 + 1e-3, 0.7 + 1e-3], [0.0] * 3, 4, 0.004)
    assert s.trip_info.kind == "sensor_band" and "rear" in s.trip_info.message
    s = Safety(cfg)
    frozen = [1.0, 1.1, 1.2]
    results = [s.check_sensors([frozen[0], 1.1 + 1e-4 * k, 1.2 + 1e-4 * k], [0.0] * 3, k, 0.0) for k in range(60)]
    assert results.index(False) == cfg.safety.stale_ticks - 1
    assert s.trip_info.kind == "sensor_stale" and "rear" in s.trip_info.message
    s = Safety(cfg)
    assert not s.check_sensors([float("nan"), 1.0, 1.0], [0.0] * 3, 0, 0.0) or \
        not s.check_sensors([float("nan"), 1.1, 1.1], [0.0] * 3, 1, 0.0)


def test_safety_overpressure_latches(cfg):
    s = Safety(cfg)
    lim = cfg.safety.p_limit["rear"]
    assert not s.check_sensors([1.0, 1.1, 1.2], [lim + 10, 0.0, 0.0], 0, 0.0)
    assert s.trip_info.kind == "overpressure" and s.overpressure_latched
    assert not s.reset([lim + 1, 0.0, 0.0])      # still above: stays latched
    assert s.tripped
    assert s.reset([0.0, 0.0, 0.0])              # condition gone and reset on purpose
    assert not s.tripped


def test_safety_overrun_and_gap(cfg):
    s = Safety(cfg)
    P = 1_000_000
    w = 0
    k0 = s.warmup_ticks
    for i in range(cfg.safety.max_consecutive_misses - 1):
        w += P
        assert s.check_timing(_tick(k0 + i, w, skipped=1), False, 0.0)
    w += P
    assert not s.check_timing(_tick(k0 + 10, w), True, 0.0)
    assert s.trip_info.kind == "overrun"
    s = Safety(cfg)
    assert s.check_timing(_tick(0, 10 * P), False, 0.0)
    assert s.check_timing(_tick(1, 11 * P), False, 0.0)
    assert not s.check_timing(_tick(30, 11 * P + int(cfg.safety.max_gap * 1e9) + 1), False, 0.0)
    assert s.trip_info.kind == "gap"
    # the first trip is the reason; later ones are kept for the record
    s.trip("exception", "later")
    assert s.trip_info.kind == "gap" and s.later[-1]["kind"] == "exception"


def test_safety_misses_ignored_during_warmup(cfg):
    s = Safety(cfg)
    for i in range(s.warmup_ticks):
        assert s.check_timing(_tick(i, (i + 1) * 1_000_000, skipped=1), True, 0.0)


# ------------------------------------------------------------------ pacing
def test_pacer_absolute_deadlines_and_skips():
    p = Pacer(1e-3, 0.0)
    t = Tick()
    p.start()
    p.wait(t)
    assert t.index == t.skipped and t.wake_ns >= t.deadline_ns   # deadline 0, or later ones on a busy host
    k0 = t.index
    time.sleep(0.0105)                   # a stall of at least 10.5 periods (a sleep never ends early)
    p.wait(t)
    assert t.skipped >= 9 and t.index == k0 + 1 + t.skipped
    assert t.late_ns >= 9_500_000 and t.wake_ns >= t.deadline_ns
    assert t.deadline_ns == p.t0_ns + t.index * p.period_ns   # the grid is not shifted by the stall


def test_simulated_pacer_is_lock_step():
    p = Pacer(1e-3, 200e-6, simulated=True)
    t = Tick()
    p.start()
    t_wall = time.monotonic()
    seen = []
    for i in range(5):
        p.wait(t)
        seen.append((t.index, t.skipped, t.late_ns, t.wake_ns))
    assert seen == [(i, 0, 0, (i + 1) * 1_000_000) for i in range(5)]
    p.extra_delay_ns = 2_500_000         # an injected stall of 2.5 periods: 3 deadlines pass unserved
    p.wait(t)
    assert (t.index, t.skipped, t.wake_ns) == (8, 3, 9_000_000)
    assert time.monotonic() - t_wall < 0.5   # no sleeping


def test_latency_stats_summary():
    st = LatencyStats(1000)
    st.late[:1000] = np.arange(1000) * 1000    # 0 .. 999 us
    st.n = 1000
    s = st.summary(1e-3)
    assert s["lateness_us"]["p50"] == pytest.approx(499.5)
    assert s["lateness_us"]["max"] == pytest.approx(999.0)
    assert sum(s["histogram"]["counts"]) + s["histogram"]["overflow"] == 1000
    # start-up ticks are reported apart, not in the statistics
    s = st.summary(1e-3, warmup_ticks=100)
    assert s["warmup_ticks_excluded"] == 100 and s["warmup_lateness_us"]["max"] == pytest.approx(99.0)
    assert s["lateness_us"]["min"] == pytest.approx(100.0) and s["lateness_us"]["p50"] == pytest.approx(549.5)
    assert sum(s["histogram"]["counts"]) + s["histogram"]["overflow"] == 900



def test_the_warm_up_is_the_first_ticks_of_the_grid_as_the_safety_rules_count_it():
    """81 ticks skipped at the start (a slow first wake-up): the warm-up (0.1 s = ticks 0-99) holds the
    records of ticks 81-99 only, and a late tick at t = 0.108 s, one the overrun rule may trip on, is in
    the statistics the headline prints (it was left out when the warm-up counted the first 100 records)."""
    st = LatencyStats(1000)
    st.n = 900
    st.index[:900] = np.arange(81, 981)          # ticks 0-80 skipped, then every tick
    st.late[:900] = 100_000                      # 100 us
    st.late[108 - 81] = 1_859_000                # tick 108 (t = 0.108 s): 1859 us late
    st.late[90 - 81] = 5_000_000                 # tick 90, in the warm-up: 5000 us late
    s = st.summary(1e-3, warmup_ticks=100)
    assert s["warmup_ticks_excluded"] == 19 and s["warmup_s"] == pytest.approx(0.1)
    assert s["warmup_lateness_us"]["max"] == pytest.approx(5000.0)
    assert s["lateness_us"]["max"] == pytest.approx(1859.0)
    assert "warm-up (first 0.1 s, 19 ticks, not in the above) lateness max 5000 us" in timing_headline(s)
    assert "max 1859 us" in timing_headline(s)


def test_wall_clock_headline_says_the_warmup_max_and_the_max_gap(tmp_path, capsys, monkeypatch):
    """`worm-cosim hil --daq emulated` on the wall clock: the printed headline carries every timing
    figure of summary.json's hil.timing, the warm-up's max lateness (its ticks are not in the
    percentiles) and max_gap_us included, with units; no run (the summary is made from known ticks)."""
    import types

    import orchestrator.hil
    from orchestrator.cli import main

    st = LatencyStats(1000)
    st.late[:1000] = np.arange(1000) * 1000    # 0 .. 999 us
    st.late[7] = 4_321_000                     # a warm-up tick 4321 us late
    st.n, st.skipped, st.overruns, st.max_gap_ns = 1000, 2, 3, 6_789_000
    tm = st.summary(1e-3, warmup_ticks=100)
    summary = {"scenario": "hil_gait", "daq": "emulated", "status": "completed", "steps_done": 1000,
               "step_size_s": 1e-3, "hil": {"timing": tm, "realtime": {}, "safety": {"trip": None}}}
    monkeypatch.setattr(orchestrator.hil, "run_hil", lambda *a, **k: types.SimpleNamespace(summary=summary))
    out = tmp_path / "o"
    assert main(["hil", str(SCENARIO), "--daq", "emulated", "--duration", "1", "--out", str(out)]) == 0
    head = capsys.readouterr().out.splitlines()[0]
    assert head == ("hil_gait on emulated: completed; 1000 ticks of 1 ms, lateness p50 550 us, p99 990 us, "
                    "p99.9 998 us, max 999 us, warm-up (first 0.1 s, 100 ticks, not in the above) lateness max 4321 us, "
                    f"max gap between ticks 6789 us, 2 skipped, 3 overruns; results in {out}"), head
    # without a warm-up (none configured) there is nothing to say about it; the gap still is said
    tm = st.summary(1e-3)
    summary["hil"]["timing"] = tm
    assert main(["hil", str(SCENARIO), "--duration", "1", "--out", str(out)]) == 0
    head = capsys.readouterr().out.splitlines()[0]
    assert "warm-up" not in head and "max 4321 us, max gap between ticks 6789 us, 2 skipped" in head, head


# ------------------------------------------------------------------ log
def test_ring_log_finalises_atomically(tmp_path):
    cols = ["time", "a.x", "hil.seq"]
    log = RingLog(tmp_path, cols, capacity=64)
    for i in range(1000):                # 15 times the ring: the writer keeps up
        row = log.row()
        row[:] = (i * 1e-3, math.sin(i), i)
        log.commit()
        if log.room < 8:
            log.wait_room()
        assert not log.overflow
    path, rows = log.finish()
    assert path.name == "results.csv" and rows == 1000
    assert not (tmp_path / "results.partial.csv").exists()
    header, data = read_log(path)
    assert header == cols and np.array_equal(data[:, 2], np.arange(1000))


def test_read_log_drops_a_torn_last_line(tmp_path):
    p = tmp_path / "results.partial.csv"
    p.write_text("time,a.x\n0,1\n0.001,2\n0.002,3")
    header, data = read_log(p)
    assert data.shape == (2, 2)
    p.write_text("time,a.x\n0,1\n0.001\n0.002,3\n")
    with pytest.raises(ValueError, match="malformed"):
        read_log(p)


# ------------------------------------------------------------------ independent protection
def test_model_check_trips_on_disagreement_after_model_ticks(cfg):
    s = Safety(cfg)
    n, tol = cfg.safety.model_ticks, cfg.safety.model_tolerance
    k0 = s.model_warmup_ticks
    good = [1.0 * PSI, 2.0 * PSI, 0.5 * PSI]
    for k in range(k0, k0 + 3 * n):   # within the tolerance (just), for ever: no trip
        assert s.check_model([good[0] + 0.99 * tol, good[1] - 0.99 * tol, good[2]], good, k, k * 1e-3)
    assert not s.tripped
    lying = [good[0] - 1.01 * tol, good[1], good[2]]
    results = [s.check_model(lying, good, k, 0.0) for k in range(k0 + 3 * n, k0 + 5 * n)]
    assert results.index(False) == n - 1          # exactly model_ticks in a row
    assert s.trip_info.kind == "sensor_implausible" and "rear" in s.trip_info.message
    assert not s.overpressure_latched


def test_model_check_is_debounced_and_waits_for_warmup(cfg):
    s = Safety(cfg)
    n, tol = cfg.safety.model_ticks, cfg.safety.model_tolerance
    good = [1.0 * PSI] * 3
    far = [1.0 * PSI + 2 * tol] + [1.0 * PSI] * 2
    for k in range(s.model_warmup_ticks):        # start-up: not checked
        assert s.check_model(far, good, k, 0.0)
    k = s.model_warmup_ticks
    for _ in range(5):                          # n - 1 bad ticks, one good one: the count starts again
        for _ in range(n - 1):
            assert s.check_model(far, good, k, 0.0)
            k += 1
        assert s.check_model(good, good, k, 0.0)
        k += 1
    assert not s.tripped


def test_model_check_sees_only_the_sensor_span(cfg):
    """The +-5 psi part reads at most its span: a prediction beyond it is compared with the span's end;
    below atmosphere inside the span is compared as it is (the part reads negative)."""
    s = Safety(cfg)
    lo = -5.0 * PSI
    assert [x.p_min for x in cfg.sensors] == [lo] * 3
    beyond = [-7.0 * PSI, 0.0, -5.5 * PSI]   # (above p_max is above p_limit: model_overpressure)
    for k in range(s.model_warmup_ticks, s.model_warmup_ticks + 200):
        assert s.check_model([lo, 0.0, lo], beyond, k, 0.0)
    assert not s.tripped
    s = Safety(cfg)
    k = s.model_warmup_ticks
    # a chamber on the vacuum pump, predicted -2 psi: a sensor that reads 0 psi there disagrees
    results = [s.check_model([-2.0 * PSI, 0.0, -1.0 * PSI], [-2.0 * PSI, 0.0, -1.0 * PSI - 1.1 * cfg.safety.model_tolerance],
                             k + i, 0.0) for i in range(cfg.safety.model_ticks)]
    assert results[-1] is False and s.trip_info.kind == "sensor_implausible" and "front" in s.trip_info.message


def test_model_overpressure_trips_whatever_the_sensor_says(cfg, tmp_path):
    s = Safety(cfg)
    s.latch_file = tmp_path / "latch.json"
    lim = cfg.safety.p_limit["front"]
    k = s.model_warmup_ticks
    assert s.check_model([0.0, 0.0, 0.0], [0.0, 0.0, 0.99 * lim], k, 0.0)
    assert not s.check_model([0.0, 0.0, lim - 0.5 * cfg.safety.model_tolerance], [0.0, 0.0, 1.01 * lim], k + 1, 0.0)
    assert s.trip_info.kind == "model_overpressure" and "front" in s.trip_info.message
    assert s.overpressure_latched and s.latch_file.exists()
    assert not s.reset([0.0, 0.0, 1.01 * lim]) and s.reset([0.0, 0.0, 0.0])


def test_rate_rule(cfg):
    s = Safety(cfg)
    step = cfg.safety.max_rate * cfg.period
    v = [1.0, 1.1, 1.2]
    k = s.model_warmup_ticks
    p = [0.5 * PSI] * 3

    def tick(dp, ticks=1):
        nonlocal k
        k += ticks
        p[1] += dp
        return s.check_sensors([x + 1e-4 * k for x in v], list(p), k, k * 1e-3)

    assert tick(0.0)
    assert all(tick(0.99 * step) for _ in range(20))       # just below the limit: a fast, real inflation
    assert tick(3 * step)                                  # one glitch: debounced (rate_ticks = 2)
    assert tick(-0.5 * step)
    assert tick(2.5 * step, ticks=3)                       # over 3 ticks (2 skipped): allowed 3 steps
    assert tick(3 * step) and not tick(-3 * step)          # two in a row: tripped
    assert s.trip_info.kind == "sensor_rate" and "central" in s.trip_info.message


def test_trip_from_the_loop_carries_the_tick(cfg):
    s = Safety(cfg)
    s.tick, s.t = 1234, 1.234
    s.trip("exception", "boom")
    assert (s.trip_info.tick, s.trip_info.time) == (1234, 1.234)


def test_p_limit_is_required(scenario):
    with pytest.raises(ScenarioError) as e:
        parse_hil(scenario, {"safety.p_limit": {"rear": "2 psi", "central": "4 psi"}})
    msg = str(e.value)
    assert "[hil.safety] p_limit" in msg and "no limit for sensor front" in msg
    assert msg.startswith("--set hil.safety.p_limit=")  # the value came from the override: blame it


def test_latch_persisted_by_default(scenario):
    assert parse_hil(scenario).safety.latch_file == str((ROOT / "results" / "hil_gait.latch.json").resolve())
    raw = {k: v for k, v in scenario.hil["safety"].items() if k != "latch_file"}
    c = parse_hil(scenario, {"safety": raw})
    assert c.safety.latch_file.endswith("results/hil_latch_hil_gait.json") and Path(c.safety.latch_file).is_absolute()
    assert parse_hil(scenario, {"safety.latch_file": ""}).safety.latch_file == ""


def test_second_channels_and_valves_of_the_sensors(scenario):
    from orchestrator.hil.daq import channel_index

    c = parse_hil(scenario, {"sensors.front.channel2": "Dev1/ai5", "sensors.rear.channel2": "Dev1/ai3",
                             "sensors.central.valve": ""})
    # every sensor's channel in [hil.sensors] order, then the second channels in the same order
    assert [(x.name, x.second, x.channel) for x in c.channels] == [
        ("rear", False, "Dev1/ai0"), ("central", False, "Dev1/ai1"), ("front", False, "Dev1/ai2"),
        ("rear", True, "Dev1/ai3"), ("front", True, "Dev1/ai5")]
    assert channel_index(c.sensors, "front", 2) == 4 and channel_index(c.sensors, "central") == 1
    # a sensor's valve: by default the valve of its name; "" = none (the model-free rule skips it)
    assert [x.valve for x in c.sensors] == ["rear", "", "front"]
    assert Safety(c).resp_pairs == [(0, 0), (2, 2)] and Safety(c).second == [3, -1, 4]
    shipped = parse_hil(scenario)
    assert [x.channel2 for x in shipped.sensors] == ["", "", ""] and len(shipped.channels) == 3
    sf = shipped.safety   # the defaults docs/hil.md gives
    assert (sf.disagree_tolerance, sf.disagree_ticks) == (pytest.approx(0.5 * PSI), 20)
    assert (sf.fill_time, sf.fill_duty, sf.fill_rise) == (pytest.approx(0.05), 0.8, pytest.approx(0.03 * PSI))
    assert (sf.vent_time, sf.vent_above, sf.vent_fall) == (pytest.approx(0.2), pytest.approx(0.2 * PSI),
                                                           pytest.approx(0.1 * PSI))
    assert sf.response_ticks == 10


def test_watchdog_on_in_the_shipped_scenario(cfg):
    assert cfg.safety.watchdog_line == "Dev1/port0/line7" and cfg.safety.watchdog_timeout == pytest.approx(0.05)


@pytest.mark.parametrize("faults, words", [
    ([{"kind": "sensor_ofset", "sensor": "rear", "at": 0.3}], "unknown fault kind 'sensor_ofset'"),
    ([{"sensor": "rear"}], "expected {\"kind\""),
    ({"kind": "stale"}, "must be a JSON list"),
    ([{"kind": "stale", "sensor": "middle", "at": 1.0}], "'middle' is not a sensor"),
    ([{"kind": "stale", "sensor": "rear", "at": "soon"}], "must be a time"),
    ([{"kind": "stale", "sensor": "rear", "channel": 2, "at": 1.0}], "sensor 'rear' has no channel2"),
    ([{"kind": "stale", "sensor": "rear", "channel": 3, "at": 1.0}], "must be 1 (the sensor's channel) or 2"),
])
def test_faults_are_checked(cfg, faults, words):
    from orchestrator.errors import CosimError
    from orchestrator.hil import check_faults

    with pytest.raises(CosimError) as e:
        check_faults(faults, cfg)
    assert words in str(e.value), str(e.value)


@pytest.mark.parametrize("arg, words", [("[{\"kind\": \"nope\", \"at\": 1}]", "unknown fault kind 'nope'"),
                                        ("[{kind: stale}]", "--faults is not valid JSON")])
def test_cli_faults_errors_exit_2(arg, words, tmp_path, fmu_dir, capsys):
    from orchestrator.cli import main

    code = main(["hil", str(SCENARIO), "--daq", "emulated", "--duration", "0.1", "--out", str(tmp_path / "o"),
                 "--fmu-dir", str(fmu_dir), "--faults", arg, "--set", f"hil.safety.latch_file={tmp_path / 'l.json'}"])
    err = capsys.readouterr().err
    assert code == 2 and words in err and "Traceback" not in err, err
    assert not (tmp_path / "o" / "results.partial.csv").exists()


def test_remote_grpc_without_tls_is_refused(cfg):
    import grpc  # test extra: missing is a failure
    from orchestrator.hil.daq import DaqError
    from orchestrator.hil.nidaq import NidaqmxDaq

    with pytest.raises(DaqError, match="refusing an unencrypted link"):
        NidaqmxDaq(cfg, grpc_address="rig-pc.example:31763")._make_channel(grpc)
    NidaqmxDaq(cfg, grpc_address="127.0.0.1:31763")._make_channel(grpc).close()   # this machine: allowed
    import dataclasses

    c = dataclasses.replace(cfg, daq=dataclasses.replace(cfg.daq, insecure=True))
    be = NidaqmxDaq(c, grpc_address="rig-pc.example:31763")
    be._make_channel(grpc).close()
    assert "insecure = true" in be.log[-1]


# ------------------------------------------------------------------ log writer
def test_rerun_keeps_an_earlier_partial_log(tmp_path):
    (tmp_path / "results.partial.csv").write_text("time,a.x\n0,1\n")
    (tmp_path / "results.partial.1.csv").write_text("older\n")
    log = RingLog(tmp_path, ["time", "a.x"], capacity=64)
    try:
        assert log.kept_aside == tmp_path / "results.partial.2.csv"
        assert (tmp_path / "results.partial.2.csv").read_text() == "time,a.x\n0,1\n"
        assert (tmp_path / "results.partial.1.csv").read_text() == "older\n"
    finally:
        log.abort()


def test_log_values_round_trip_exactly(tmp_path):
    vals = [0.1 + 0.2, 1 / 3, 6894.757293168361, 1e-300, -2.5e17 + 1, np.nextafter(1.0, 2.0)]
    log = RingLog(tmp_path, ["time", "a.x"], capacity=64)
    for i, v in enumerate(vals):
        log.row()[:] = (i * 1e-3, v)
        log.commit()
    path, rows = log.finish()
    _, data = read_log(path)
    assert rows == len(vals) and [float(x) for x in data[:, 1]] == [float(v) for v in vals]


def _proc_state(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"


def test_log_check_sees_a_dead_writer(tmp_path):
    import os
    import signal

    log = RingLog(tmp_path, ["time", "a.x"], capacity=64)
    assert log.check(time.monotonic_ns()) is None
    os.kill(log.writer_pid, signal.SIGKILL)
    log.proc.wait()
    msg = log.check(time.monotonic_ns())
    assert msg is not None and "died" in msg and str(log.writer_pid) in msg
    with pytest.raises(RuntimeError):
        log.abort()


def test_log_check_sees_a_stuck_writer(tmp_path):
    import os
    import signal

    log = RingLog(tmp_path, ["time", "a.x"], capacity=64, writer_timeout=0.5)
    os.kill(log.writer_pid, signal.SIGSTOP)
    t_end = time.monotonic() + 10
    while _proc_state(log.writer_pid) != "T" and time.monotonic() < t_end:
        time.sleep(0.01)
    now = time.monotonic_ns()
    assert log.check(now) is None                     # the first look: the heartbeat as it is
    assert log.check(now + 400_000_000) is None       # 0.4 s without a beat: not yet
    msg = log.check(now + 600_000_000)
    assert msg is not None and "has not answered for 600 ms" in msg
    os.kill(log.writer_pid, signal.SIGKILL)
    log.proc.wait()
    with pytest.raises(RuntimeError):
        log.abort()


def test_log_check_sees_a_failed_write(tmp_path):
    """A disk that fills up (the kernel refuses the writer's writes past a size): the loop is told why,
    and what reached the disk reads back as whole lines."""
    log = RingLog(tmp_path, ["time", "a.x", "hil.seq"], capacity=4096, file_size_limit=4000)
    msg = None
    for i in range(2000):
        log.row()[:] = (i * 1e-3, np.sin(i), i)
        log.commit()
        msg = msg or log.check(time.monotonic_ns())
        if i % 100 == 0:
            time.sleep(0.03)
    t_end = time.monotonic() + 10
    while msg is None and time.monotonic() < t_end:
        time.sleep(0.02)
        msg = log.check(time.monotonic_ns())
    assert msg is not None and "could not write" in msg and "File too large" in msg
    with pytest.raises(RuntimeError):
        log.abort()
    header, data = read_log(tmp_path / "results.partial.csv")
    assert 10 < len(data) < 2000 and np.array_equal(data[:, 2], np.arange(len(data)))


def test_summary_survives_a_full_disk(tmp_path, monkeypatch):
    import errno
    import json

    from orchestrator import hil

    reserve = hil.reserve_summary(tmp_path)
    assert reserve.stat().st_size == hil.SUMMARY_RESERVE

    def full(path, summary):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(hil, "write_summary", full)
    hil.write_summary_reserved(tmp_path / "summary.json", {"status": "tripped (log_writer)", "x": float("nan")},
                               reserve)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "tripped (log_writer)" and s["x"] is None and "reserved" in s["summary_note"]
    assert not reserve.exists()


# ------------------------------------------------------------------ closing mutants of safety.py (mutmut)
def test_safety_counts_ticks_from_the_config(cfg):
    s = Safety(cfg)
    assert (s.warmup_ticks, s.model_warmup_ticks, s.period_ns, s.max_gap_ns) == (100, 50, 1_000_000, 20_000_000)
    assert s.max_step == pytest.approx(100 * PSI * 1e-3) and s.tolerance == pytest.approx(0.5 * PSI)


def test_limits_and_bands_are_strict(cfg):
    s = Safety(cfg)
    lim = [cfg.safety.p_limit[n] for n in ("rear", "central", "front")]
    lo, hi = cfg.sensors[0].band
    k = s.model_warmup_ticks
    # exactly at a limit, a band edge, the tolerance: not a fault (the rules say above / outside / further)
    for i in range(3 * cfg.safety.model_ticks):
        v = [lo if i % 2 else hi, 1.0 + 1e-4 * i, 1.2 + 1e-4 * i]
        assert s.check_sensors(v, list(lim), k + i, 0.0)
        assert s.check_model([lim[0] - cfg.safety.model_tolerance, lim[1], lim[2]], list(lim), k + i, 0.0)
    assert not s.tripped


def test_first_bad_reading_is_debounced(cfg):
    s = Safety(cfg)                                         # out of band from the very first reading
    assert s.check_sensors([0.02, 1.0, 1.1], [0.0] * 3, 0, 0.0)
    assert not s.check_sensors([0.02, 1.0 + 1e-3, 1.1 + 1e-3], [0.0] * 3, 1, 0.0)
    s = Safety(cfg)
    k = s.model_warmup_ticks
    far = [2 * PSI, 0.0, 0.0]
    results = [s.check_model(far, [0.0] * 3, k + i, 0.0) for i in range(cfg.safety.model_ticks)]
    assert results.count(False) == 1 and results[-1] is False


def test_trip_messages_say_what_happened(cfg):
    s = Safety(cfg)
    k0 = s.warmup_ticks
    for i in range(cfg.safety.max_consecutive_misses):
        s.check_timing(_tick(k0 + i, (i + 1) * 1_000_000, skipped=1), False, 0.0)
    assert s.trip_info.kind == "overrun" and "5 ticks in a row missed their deadline" in s.trip_info.message
    s = Safety(cfg)
    s.check_timing(_tick(0, 1_000_000), False, 0.0)
    s.check_timing(_tick(40, 41_000_000), False, 0.0)
    assert "40.0 ms between two ticks" in s.trip_info.message
    s = Safety(cfg)
    s.check_sensors([1.0, 1.1, 1.2], [0.0, 5 * PSI * 0.9, 0.0], 0, 0.0)
    assert s.trip_info.kind == "overpressure" and "central pressure" in s.trip_info.message
    assert "4.500 psi" in s.trip_info.message and "above its limit" in s.trip_info.message


def test_later_trips_kept_for_the_record(cfg):
    s = Safety(cfg)
    s.trip("gap", "first")
    s.trip("exception", "a")
    s.trip("exception", "a again")                         # the same kind in a row: once
    assert [x["kind"] for x in s.later] == ["exception"]
    for i in range(40):
        s.trip("signal" if i % 2 else "daq_error", str(i))
    assert len(s.later) == 20 and s.trip_info.message == "first"


def test_reset_of_a_trip_that_does_not_latch(cfg):
    s = Safety(cfg)
    s.trip("sensor_band", "broken wire")
    high = [2 * x for x in s.limits]
    assert s.reset(high) and not s.tripped                  # not an over-pressure: no pressure condition
    s.trip("overpressure", "high")
    assert not s.reset() and not s.reset(high) and s.tripped


def test_latch_file_refuses_the_next_run(cfg, tmp_path):
    from orchestrator.hil.safety import LatchError

    s = Safety(cfg)
    s.latch_file = tmp_path / "deep" / "latch.json"
    assert s.check_latch() is None                          # no latch yet
    s.tick, s.t = 77, 0.077
    s.trip("model_overpressure", "predicted high")
    assert json.loads(s.latch_file.read_text())["kind"] == "model_overpressure"
    assert not list(s.latch_file.parent.glob("*.tmp"))
    s2 = Safety(cfg)
    s2.latch_file = s.latch_file
    with pytest.raises(LatchError, match="predicted high.*--reset-latch"):
        s2.check_latch()
    assert s2.check_latch(reset=True)["tick"] == 77 and not s.latch_file.exists()
    s.latch_file.write_text("{not json")
    with pytest.raises(LatchError, match="unreadable latch file"):
        s2.check_latch()
    s3 = Safety(cfg)
    s3.latch_file = tmp_path / "a_file"
    s3.latch_file.write_text("")
    s3.latch_file = s3.latch_file / "latch.json"          # its folder is a file: cannot be written
    s3.trip("overpressure", "x")
    assert s3.latch_problem and "could not be written" in s3.latch_problem


def test_the_readme_emulated_example_completes(tmp_path, fmu_dir, capsys):
    """README's `--daq emulated` line, as written (out, FMU folder and latch redirected, 1 s), ends
    'completed' with exit 0 on any machine load: it runs the rig lock-step."""
    import shlex

    from orchestrator.cli import main

    readme = (ROOT / "README.md").read_text()
    line = next(ln for ln in readme.splitlines() if ln.startswith("worm-cosim hil") and "--daq emulated" in ln)
    argv = shlex.split(line.split("#")[0])[1:]
    argv[argv.index("--out") + 1] = str(tmp_path / "o")
    argv[argv.index("--duration") + 1] = "1"
    code = main(argv + ["--fmu-dir", str(fmu_dir), "--set", f"hil.safety.latch_file={tmp_path / 'l.json'}"])
    assert code == 0, capsys.readouterr().err
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["status"] == "completed"
