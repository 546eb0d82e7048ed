"""HIL contract tests: the same checks against the ``emulated`` backend and against ``nidaqmx``
talking (through NI's own nidaqmx package, gRPC session options) to the loopback test server.

Every run here is lock-step (``[hil.timing] clock = "lockstep"``): the rig takes exactly one step
per tick and no wall clock is involved, so a loaded machine gives the same verdict as an idle one
(bench/bench_hil_timing.py measures real timing).  The watchdog line is on, as shipped.

The safe state is checked at the DAQ's outputs, not at the master: the emulated rig records, step
by step, the valve drive the DAQ put out; the test server records every output write (counter
start/stop/duty, DO lines, the watchdog line) with the tick it happened in.  Every fault must leave
every valve output off within one tick of the trip, read from those histories up to the first
task cleared (ClearTask would zero a counter by itself).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from orchestrator import run_scenario
from orchestrator.hil import parse_hil, run_hil, tracking
from orchestrator.hil.daq import DaqError
from orchestrator.hil.emulated import EmulatedDaq
from orchestrator.hil.grpc_testserver import start_server_process, stop_server_process, valve_states
from orchestrator.hil.logwriter import read_log
from orchestrator.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "hil_gait.toml"
PSI = 6894.757293168361
VALVES = ("rear", "central", "front")
# lock-step: the emulated backend's clock is the tick count; through gRPC the test server's rig steps
# once per read, but the master's gap rule still sees wall time between reads, and the log writer's
# heartbeat is wall time (a starved writer on a loaded machine is slow, not stuck): both get room
LOCKSTEP = {"hil.timing.clock": "lockstep", "hil.safety.max_gap": "2 s", "hil.safety.writer_timeout": "10 s"}
BACKENDS = ["emulated", "nidaqmx"]


def _overrides(tmp_path, extra=None):
    ov = dict(LOCKSTEP)
    ov["hil.safety.latch_file"] = str(tmp_path / "latch.json")   # never the shared default
    ov.update(extra or {})
    return ov


class Run:
    """One HIL run and what the DAQ's outputs did (``on_after(tick)``, ``ever_on_before(tick)``)."""

    def __init__(self, backend, tmp_path, fmu_dir, faults=(), overrides=None, duration=1.5, server_faults=None):
        ov = _overrides(tmp_path, overrides)
        out = tmp_path / backend
        self.error = None
        self.result = None
        self.report = {}
        self.backend = backend
        master_faults = [f for f in faults if backend == "emulated" or f["kind"] in
                         ("exception", "kill_writer", "stop_writer", "disk_full", "watchdog_stuck")]
        if backend == "emulated":
            from orchestrator import hil

            sim_over, hil_over = hil._split_overrides(ov)
            sc = load_scenario(SCENARIO, sim_over or None, fmu_dir)
            be = EmulatedDaq(parse_hil(sc, hil_over), scenario_path=SCENARIO, fmu_dir=fmu_dir, overrides=sim_over,
                             hil_overrides=hil_over, faults=list(faults))
            try:
                self.result = run_hil(SCENARIO, "emulated", duration, out, fmu_dir=fmu_dir, overrides=ov,
                                      faults=master_faults, backend=be)
            except (DaqError, RuntimeError) as exc:
                self.error = exc
            h = be.history
            assert h is not None and len(h), "the rig kept no output history"
            self.steps = h[:, 0].astype(int)
            self.raw = h[:, 1:4]            # what the DAQ put out, per rig step
            self.eff = h[:, 4:7]            # after the watchdog relay
            self.wd_line = h[:, 7]
            self.dropped = h[:, 8]          # 1 while the relay has cut the valve supply
        else:
            import nidaqmx  # noqa: F401  (test extra: missing is a failure)
            import grpc  # noqa: F401  (test extra: missing is a failure)
            rig_faults = [f for f in faults if f["kind"] not in ("exception", "kill_writer", "stop_writer",
                                                                 "disk_full", "watchdog_stuck")]
            proc, addr = start_server_process(SCENARIO, fmu_dir, overrides=ov,
                                              faults=list(server_faults if server_faults is not None else rig_faults))
            try:
                try:
                    self.result = run_hil(SCENARIO, "nidaqmx", duration, out, fmu_dir=fmu_dir, overrides=ov,
                                          grpc_address=addr, faults=master_faults)
                except (DaqError, RuntimeError) as exc:
                    self.error = exc
            finally:
                self.report = stop_server_process(proc)
            self.history = self.report["history"]
            self.states = valve_states(self.history, 3)
            assert self.states, "the test server saw no valve write"
        self.summary = json.loads((out / "summary.json").read_text())
        self.trip = self.summary["hil"]["safety"]["trip"]

    def off_from(self, tick):
        """True when every valve output was off from the end of ``tick`` on (to the first task cleared)."""
        if self.backend == "emulated":
            # row s: the drive during [t_s, t_s+1); a run that ended at the trip has its last row there
            sel = self.steps >= min(tick, int(self.steps.max()))
            return bool(np.all(self.raw[sel] == 0.0))
        before = [on for t, on in self.states if t <= tick]
        after = [on for t, on in self.states if t > tick]
        state = before[-1] if before else [False, False, False]
        return not any(state) and not any(any(on) for on in after)

    def ever_on_before(self, tick):
        if self.backend == "emulated":
            return bool(np.any(self.raw[self.steps < tick] > 0.0))
        return any(any(on) for t, on in self.states if t < tick)

    def watchdog_levels_after(self, tick):
        if self.backend == "emulated":
            return set(self.wd_line[self.steps > tick].tolist())
        return {e[5] for e in self.history if e[3] == "watchdog" and e[0] > tick}


def _check_safe_end(run: Run, kind):
    s = run.summary
    trip = run.trip
    assert trip is not None, (s["status"], s.get("error"))
    assert trip["kind"] == kind, trip
    assert trip["message"]
    k = trip["tick"]
    assert k >= 0, trip
    # at the DAQ's outputs: something was on before the trip (the check can see "on"), all off one tick after
    assert run.ever_on_before(k), "no valve was ever on: this run cannot show a broken safe state"
    assert run.off_from(k + 1), f"a valve output was still on after tick {k + 1} ({kind})"
    # the watchdog line stopped toggling: the external relay drops too
    assert len(run.watchdog_levels_after(k + 1)) <= 1
    assert s["hil"]["safety"]["safe_state"] == "all valves off"
    header, data = read_log(Path(s["hil"]["log"]["file"]))
    seq = data[:, header.index("hil.seq")]
    assert np.array_equal(seq, np.arange(len(seq))), "no gaps in the sequence numbers"
    tick = data[:, header.index("hil.tick")]
    safe = data[:, header.index("hil.safe")]
    out = data[:, [header.index(f"hil.out_{v}") for v in VALVES]]
    after = tick > k
    # the log says what the DAQ was told: off, latched, on every row after the trip tick
    assert np.all(safe[after] == 1) and np.all(out[after] == 0.0)
    assert np.any(out[tick < k] > 0.0)
    return header, data


# ---------------------------------------------------------------------- normal runs
def test_lockstep_run_says_no_timing_was_measured(tmp_path, fmu_dir, capsys):
    """`worm-cosim hil` in lock-step: the clock is the tick count, so the text, summary.json and
    hil_timing.png say no wall-clock timing was measured, not lateness zeros and SCHED_FIFO / spin
    claims (no real-time scheduling is asked for)."""
    from orchestrator.cli import main
    from orchestrator.hil.pacing import LatencyStats, timing_figure

    argv = ["hil", str(SCENARIO), "--daq", "emulated", "--duration", "0.3", "--out", str(tmp_path / "o"),
            "--fmu-dir", str(fmu_dir)]
    for k, v in _overrides(tmp_path).items():
        argv += ["--set", f"{k}={v}"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    head = text.splitlines()[0]
    assert head == (f"hil_gait on emulated: completed; 300 ticks of 1 ms, lockstep: no wall-clock timing measured, "
                    f"0 skipped; results in {tmp_path / 'o'}"), text
    assert "  clock: lockstep: no real-time clock (SCHED_FIFO, mlockall and the spin not used)" in text
    for claim in ("lateness", "sched_fifo", "mlockall:", "spin_us", "overruns"):
        assert claim not in text, (claim, text)
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert set(s["hil"]["realtime"]) == {"clock", "gc"}
    assert s["hil"]["timing"]["note"] == "lockstep: no wall-clock timing measured"
    assert (tmp_path / "o" / "hil_timing.png").stat().st_size > 1000
    # the plot says so too (the figure hil_timing.png is drawn from), with no axes of zeros
    stats = LatencyStats(300)
    stats.n = 300
    fig = timing_figure(stats, 1e-3, "t", lockstep=True)
    import matplotlib.pyplot as plt

    try:
        texts = [t.get_text() for ax in fig.axes for t in ax.texts]
        assert texts[0] == "lockstep: no wall-clock timing measured"
        assert all(not ax.axison for ax in fig.axes)
    finally:
        plt.close(fig)


@pytest.mark.parametrize("backend", BACKENDS)
def test_normal_run_contract(backend, tmp_path, fmu_dir):
    run = Run(backend, tmp_path, fmu_dir, duration=1.5)
    summary, result = run.summary, run.result
    assert summary["status"] == "completed", (summary["status"], summary.get("error"), run.error)
    # same result format as the simulation master: time, then component.variable, then hil.*
    sc = load_scenario(SCENARIO, fmu_dir=fmu_dir)
    sim_cols = ["time"] + ["{}.{}".format(*s) for s in sc.record]
    assert result.columns[: len(sim_cols)] == sim_cols
    assert all(c.startswith("hil.") for c in result.columns[len(sim_cols):])
    assert Path(summary["hil"]["log"]["file"]).name == "results.csv" and summary["hil"]["log"]["finalised"]
    assert not (result.out_dir / "results.partial.csv").exists()
    seq, tick = result["hil.seq"], result["hil.tick"]
    assert np.array_equal(seq, np.arange(len(seq))) and summary["hil"]["log"]["sequence_gaps"] == 0
    # lock-step: every tick served, one record each, on the time grid
    assert np.array_equal(tick, np.arange(len(tick))) and len(tick) == 1500
    assert summary["hil"]["timing"]["skipped_ticks"] == 0
    assert np.allclose(result.time, sc.start_time + tick * sc.step_size)
    tm = summary["hil"]["timing"]
    # lock-step has no wall clock: no lateness histogram of zeros, a note instead
    assert tm["clock"] == "lockstep" and tm["note"] == "lockstep: no wall-clock timing measured"
    assert tm["ticks"] == 1500 and "lateness_us" not in tm and "histogram" not in tm
    assert (result.out_dir / "hil_timing.png").exists()
    # the sensors saw the rig: the rear actuator inflates in phase 1 (1.2 psi reference)
    p_rear = result["pneumatics.p_rear_meas"]
    assert 0.9 * PSI < np.nanmax(p_rear) < 1.5 * PSI
    # the independent pressure model followed the sensors from the first checked tick (model_warmup,
    # 50 ticks) on: on the emulated rig what is left is the sensors' noise and quantisation (measured
    # 0.004 psi); the bound is a tenth of the trip tolerance, far below the 0.25 psi a valve supply
    # that comes on a PWM period late at the start gives
    cfg = parse_hil(sc, {"safety.model_tolerance": "0.5 psi"})
    bound = 0.05 * PSI
    assert bound <= 0.1 * parse_hil(sc).safety.model_tolerance
    for i, s in enumerate(("rear", "central", "front")):
        meas = result[f"pneumatics.p_{s}_meas"]
        model = np.clip(result[f"hil.p_model_{s}"], cfg.sensors[i].p_min, cfg.sensors[i].p_max)
        assert np.max(np.abs(meas - model)[50:]) < bound, (s, np.max(np.abs(meas - model)[50:]) / PSI)
    # the +-5 psi differential parts: vented at the start, each reads 2.5 V (0 psi); a chamber on the
    # vacuum pump reads below atmosphere, and the master and the body twin see it negative (no clip at 0)
    for s in ("rear", "central", "front"):
        assert abs(result[f"hil.v_{s}"][0] - 2.5) < 0.005, s
    p_front = np.asarray(result["pneumatics.p_front_meas"])
    assert np.min(p_front) < -0.03 * PSI and np.min(result["hil.v_front"]) < 2.5 - 0.4 * 0.03
    p_c, f_a = np.asarray(result["pneumatics.p_central_meas"]), np.asarray(result["pneumatics.f_a"])
    below = p_c < -0.003 * PSI
    assert np.any(below) and np.all(f_a[below] < 0.0)
    # the readings change well below the rate rule's max_rate (100 psi/s): docs/hil.md says < 40 psi/s
    for s in ("rear", "central", "front"):
        assert np.max(np.abs(np.diff(result[f"pneumatics.p_{s}_meas"]))) / sc.step_size < 40 * PSI, s
    # the log's outputs are what the DAQ was told: the controller's duty, clamped to the counter's range
    duty, out = result["hil.duty_rear"], np.asarray(result["hil.out_rear"])
    told = np.clip(duty, 1e-4, 1 - 1e-4)
    if backend == "emulated":
        assert np.allclose(out, told)
    else:   # update = "period": a counter's pulse spec is rewritten once per PWM period (10 ticks)
        new = np.flatnonzero(np.diff(out) != 0) + 1
        assert len(new) > 10 and np.all(new % 10 == new[0] % 10)
        assert np.allclose(out[new], told[new])
        assert not np.allclose(out, told)
    assert set(np.unique(result["hil.out_central"])) <= {0.0, 1.0}
    # the central line's software PWM (50 Hz: 20 ticks) latches the duty at each period start and carries
    # its rounding residue on: its on-ticks are the latched duties' sum, to within one tick
    on_ticks, latched = np.sum(result["hil.out_central"]), np.clip(result["hil.duty_central"][::20], 0.0, 1.0)
    assert len(tick) % 20 == 0 and abs(on_ticks - 20 * np.sum(latched)) <= 1.0, (on_ticks, 20 * np.sum(latched))
    # the digital twin moved: the body's centre of mass, driven by the measured pressures, elongates forward
    assert result["worm_dynamics.x_cm"][-1] > result["worm_dynamics.x_cm"][0]
    v = result["hil.v_rear"]
    assert np.all((v > 0.25) & (v < 4.75))
    if backend == "nidaqmx":
        calls = run.report["calls"]
        for rpc in ("CreateTask", "CreateAIVoltageChan", "CfgSampClkTiming", "CreateCOPulseChanFreq", "CreateDOChan",
                    "StartTask", "ReadAnalogF64", "WriteCtrFreqScalar", "WriteDigitalLines", "StopTask", "ClearTask"):
            assert calls.get(rpc, 0) > 0, (rpc, calls)
        assert calls["ReadAnalogF64"] == len(seq) + 1   # the last wait finds the end of the run
        assert calls["CreateTask"] == 4   # worm_hil_ai, _do, _rear, _front
        assert run.report["open_sessions"] == [], "every task (gRPC session) must be cleared at the end"
        # the watchdog line toggled every tick through the whole run
        wd = [e for e in run.history if e[3] == "watchdog"]
        assert len(wd) >= 1500
    else:
        # the emulated rig's relay never dropped: the line toggled every tick
        assert np.all(run.dropped[run.steps > 0] == 0)
    # the end of a normal run is the safe state too, at the outputs
    assert run.off_from(len(tick))


# ---------------------------------------------------------------------- faults
# each rule is shown alone: the rules that would catch the same fault first are relaxed out of the way, so
# removing the rule under test leaves the run without a trip (or with another kind), and the test fails
NO_RESPONSE_RULE = {"hil.safety.response_ticks": 10 ** 9}      # the model-free sensor_unresponsive
NO_MODEL_RULE = {"hil.safety.model_tolerance": "100 psi"}       # sensor_implausible
FAULTS = {
    # name: (faults, gRPC server faults or None (= the same), extra overrides, expected trip kind, duration)
    "out_of_range": ([{"kind": "out_of_range", "sensor": "central", "at": 0.5, "volts": 0.02}], None, {},
                     "sensor_band", 1.5),
    "stale": ([{"kind": "stale", "sensor": "rear", "at": 0.5}], None, {}, "sensor_stale", 1.5),
    # an in-band offset: the PID and the limit check see a plausible 1.2 psi, the rear chamber would sit
    # 1.4 psi higher (-0.56 V at 2.5 psi/V), above p_limit (issue 9); the pressure model driven by the
    # valve outputs catches it
    "sensor_offset": ([{"kind": "sensor_offset", "sensor": "rear", "volts": -0.56, "at": 0.3}], None,
                      NO_RESPONSE_RULE, "sensor_implausible", 2.5),
    "stuck": ([{"kind": "stuck", "sensor": "rear", "at": 0.3}], None, NO_RESPONSE_RULE, "sensor_implausible", 2.5),
    "drift": ([{"kind": "drift", "sensor": "rear", "volts_per_s": -0.5, "at": 0.3}], None, NO_RESPONSE_RULE,
              "sensor_implausible", 2.5),
    "intermittent": ([{"kind": "intermittent", "sensor": "rear", "volts": -0.5, "at": 0.3}], None, {},
                     "sensor_rate", 1.5),
    "daq_error": ([{"kind": "daq_error", "at": 0.5}],
                  [{"kind": "rpc_error", "method": "ReadAnalogF64", "at": 0.5, "code": "UNAVAILABLE"}], {},
                  "daq_error", 1.5),
    "gap": ([{"kind": "delay", "at": 0.5, "seconds": 0.4}],
            [{"kind": "delay", "method": "ReadAnalogF64", "at": 0.5, "seconds": 2.5}],
            {"hil.safety.max_gap": "0.2 s"}, "gap", 1.5),
    "overrun": ([{"kind": "late", "at": 0.5, "count": 400}],
                [{"kind": "late", "method": "ReadAnalogF64", "at": 0.5, "count": 400}], {}, "overrun", 1.5),
    "overpressure": ([], None, {"hil.safety.p_limit.rear": "0.6 psi"}, "overpressure", 1.5),
    "exception": ([{"kind": "exception", "at": 0.5}], None, {}, "exception", 1.5),
    "writer_killed": ([{"kind": "kill_writer", "at": 0.5}], None, {}, "log_writer", 1.5),
    "disk_full": ([{"kind": "disk_full", "bytes": 150000}], None, {}, "log_writer", 1.5),
}
GAP_OVERRIDES_GRPC = {"hil.safety.max_gap": "1 s"}   # wall time between two reads through the server


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("fault", list(FAULTS))
def test_fault_ends_in_safe_state(backend, fault, tmp_path, fmu_dir):
    faults, server_faults, ov, kind, duration = FAULTS[fault]
    if fault == "gap" and backend == "nidaqmx":
        ov = GAP_OVERRIDES_GRPC
    run = Run(backend, tmp_path, fmu_dir, faults, ov, duration=duration, server_faults=server_faults)
    header, data = _check_safe_end(run, kind)
    summary, trip = run.summary, run.trip
    at = faults[0].get("at", 0.0) if faults else 0.0
    if kind in ("daq_error", "exception"):
        assert summary["status"] == "failed" and run.error is not None
        # lock-step: the tick it was injected in (a DAQ error while waiting for it: the last tick served)
        assert round(at / 1e-3) - (kind == "daq_error") == trip["tick"], trip
    else:
        assert summary["status"] == f"tripped ({kind})", summary["status"]
        # the run went on reading for hold_after_trip (0.2 s: 200 ticks) with every valve off, then stopped
        served = summary["steps_done"] + summary["hil"]["timing"]["skipped_ticks"]   # a stall skips ticks
        assert served == trip["tick"] + 200, (summary["steps_done"], trip)
        if kind != "log_writer":     # ... and logged them (a dead writer cannot)
            assert data[-1, header.index("hil.tick")] == trip["tick"] + 199
    if fault in ("out_of_range", "stale", "intermittent", "overrun"):
        # these rules act at once: at the injection tick plus their debounce (band 2, stale 50, rate 2, misses 5)
        delay = {"out_of_range": 1, "stale": 49, "intermittent": 2, "overrun": 4}[fault]
        assert round(at / 1e-3) <= trip["tick"] <= round(at / 1e-3) + delay + 1, trip
    if fault in ("sensor_offset", "stuck", "drift"):
        assert "predicted from the valve outputs" in trip["message"]
        assert trip["time_s"] >= at
        if backend == "emulated":   # the rig's true rear pressure never reached the limit
            p_true = data[:, header.index("pneumatics.p_rear")]
            assert np.nanmax(p_true) < run.summary["hil"]["config"]["safety"]["p_limit"]["rear"]
    if fault == "overpressure":
        assert summary["hil"]["safety"]["overpressure_latched"]
        p = data[:, header.index("pneumatics.p_rear_meas")]
        safe = data[:, header.index("hil.safe")] > 0
        assert p[safe][-1] < 0.6 * PSI        # the pressure fell back below the limit, the valves stayed off
        assert "latched" in trip["message"]
        assert (tmp_path / "latch.json").exists()   # and the latch outlives the run
    if fault in ("writer_killed", "disk_full"):
        words = {"writer_killed": "died", "disk_full": "could not write"}[fault]
        assert words in trip["message"], trip
        assert trip["tick"] - round(at / 1e-3) <= 1 or fault == "disk_full"
        # what reached the disk is readable: whole lines, the sequence without gaps (checked above)
        assert len(data) > 100
    if backend == "nidaqmx" and server_faults:
        assert run.report["events"], "the injected server fault fired"
    if backend == "nidaqmx":
        assert run.report["open_sessions"] == []


def test_writer_stopped_trips(tmp_path, fmu_dir):
    """A writer that stops answering (SIGSTOP: alive, not writing) trips log_writer after writer_timeout."""
    run = Run("emulated", tmp_path, fmu_dir, [{"kind": "stop_writer", "at": 0.3}],
              {"hil.safety.writer_timeout": "0.3 s"}, duration=30.0)
    trip = run.trip
    assert trip is not None and trip["kind"] == "log_writer", run.summary["status"]
    assert "has not answered" in trip["message"]
    assert run.off_from(trip["tick"] + 1) and run.ever_on_before(trip["tick"])
    assert run.summary["hil"]["safety"]["safe_state"] == "all valves off"
    assert trip["tick"] < 30000 - 200


@pytest.mark.parametrize("overrides, kind", [({}, "sensor_unresponsive"), (NO_RESPONSE_RULE, "sensor_implausible")])
def test_watchdog_not_kicked_cuts_the_valves(overrides, kind, tmp_path, fmu_dir):
    """The master keeps writing duties but stops toggling the watchdog line: the rig's relay cuts the valve
    supply by itself after watchdog_timeout (50 ms), whatever the DAQ puts out."""
    run = Run("emulated", tmp_path, fmu_dir, [{"kind": "watchdog_stuck", "at": 0.3}], overrides, duration=1.5)
    stuck = 300
    # the master does not see the relay; the chambers stop following the valves, which the model-free rule
    # sees first (a valve open, no rise: "no supply"), and without it the pressure model
    trip = run.trip
    assert trip["kind"] == kind and trip["tick"] > stuck + 50, trip
    late = (run.steps > stuck + 50 + 1) & (run.steps < trip["tick"])
    assert np.any(run.raw[late] > 0.0), "the DAQ still drove a valve"
    assert np.all(run.eff[late] == 0.0), "the relay did not cut the supply"
    assert np.all(run.dropped[late] == 1)
    # not before the timeout
    assert np.all(run.dropped[(run.steps > 0) & (run.steps < stuck + 45)] == 0)


def test_emulated_rig_voltages_are_the_plants_part_not_the_calibration(tmp_path, fmu_dir):
    """The emulated rig makes its voltages from the plant's own ASDX part (+-5 psi differential: 2.5 V
    vented), not from [hil.sensors]: a rear sensor calibrated as a 0-5 psi gauge part (0.5 V = 0 psi)
    reads the vented chamber as 2.5 psi, over its 2.5 psi limit, and the rig says why."""
    run = Run("emulated", tmp_path, fmu_dir, overrides={"hil.sensors.rear.p_min": "0 psi"}, duration=0.3)
    assert run.trip is not None and run.trip["kind"] == "overpressure" and run.trip["tick"] == 0, run.trip
    assert "rear pressure" in run.trip["message"]
    log = " ".join(run.summary["hil"]["backend"]["log"])
    assert "sensor rear: pneumatics models a -34473.8..34473.8 Pa part" in log, log
    assert "reads wrong pressures" in log and "sensor central" not in log


def test_persistent_link_loss_is_not_called_safe(tmp_path, fmu_dir):
    """Every RPC fails from 0.5 s on: the run stops, says the safe state could not be confirmed, fails."""
    run = Run("nidaqmx", tmp_path, fmu_dir, [],
              server_faults=[{"kind": "rpc_error", "method": "*", "at": 0.5, "count": 10 ** 6,
                              "code": "UNAVAILABLE"}])
    s = run.summary
    assert s["status"] == "failed" and run.error is not None
    assert s["hil"]["safety"]["trip"]["kind"] == "daq_error"
    assert s["hil"]["safety"]["safe_state_confirmed"] is False
    assert "could not be confirmed" in s["hil"]["safety"]["safe_state"]
    assert "could not be confirmed" in str(run.error)


# ---------------------------------------------------------------------- tracking
def test_gait_tracking_through_grpc_matches_simulation(tmp_path, fmu_dir):
    """One stride (4 s) of the gait through nidaqmx + the test server tracks like the simulation.

    Lock-step, so the verdict does not depend on the machine's load.  Tolerance, per actuator, on
    the RMS of (reference - measured pressure): |RMSE_hil - RMSE_sim| <= 0.15 RMSE_sim + 0.02 psi.
    The 0.02 psi is the paper's own tracking specification; the 15 % covers what HIL adds on purpose:
    ADC noise and quantisation, a counter takes a new duty only at its next PWM period (up to 10 ms),
    and the central valve's software PWM resolves 1 ms.
    """
    sc = load_scenario(SCENARIO, {"simulation.stop_time": 4.0}, fmu_dir)
    sim = run_scenario(sc, None, plots=False, write_csv=False, analysis=False)
    t_sim = tracking(sim, parse_hil(sc))
    run = Run("nidaqmx", tmp_path, fmu_dir, duration=4.0)
    assert run.summary["status"] == "completed", (run.summary.get("error"), run.trip)
    tm = run.summary["hil"]["timing"]
    assert tm["skipped_ticks"] == 0 and tm["ticks"] == 4000
    t_hil = run.summary["hil"]["tracking"]
    for a in VALVES:
        rs, rh = t_sim[a]["rmse_psi"], t_hil[a]["rmse_psi"]
        assert abs(rh - rs) <= 0.15 * rs + 0.02, (a, rh, rs, t_hil, t_sim)
    # and the digital twin, fed by the measured pressures, moved forward like the simulated body
    x_hil, x_sim = run.result["worm_dynamics.x_cm"][-1], sim["worm_dynamics.x_cm"][-1]
    assert x_sim > 0 and abs(x_hil - x_sim) <= 0.25 * x_sim, (x_hil, x_sim)
    # the model-free rule (sensor_unresponsive) ran through the whole stride without a trip, and with room:
    # docs/hil.md's margins (smallest rise with a valve open >= 80 % of 50 ms: 0.07 psi against fill_rise
    # 0.03 psi; smallest fall with a valve off for 0.2 s from above 0.2 psi: 0.17 psi against vent_fall 0.1 psi)
    cfg = parse_hil(sc)
    rise, fall = response_margins(run.result, cfg)
    assert min(rise.values()) >= 2 * cfg.safety.fill_rise, {a: r / PSI for a, r in rise.items()}
    assert min(fall.values()) >= 1.5 * cfg.safety.vent_fall, {a: f / PSI for a, f in fall.items()}
    assert set(rise) >= {"central"} and set(fall) >= {"rear", "central"}   # the rule had something to judge
    assert rise["rear"] > 0.5 * PSI   # a small chamber rises fast: docs/hil.md's overshoot within a debounce


def response_margins(result, cfg):
    """The model-free rule's view of a run, per sensor: the smallest rise of a reading over a fill window
    whose valve was open >= fill_duty, the smallest fall over a vent window with the valve off throughout
    and the reading above vent_above at its start (the windows of Safety.check_response: at tick c, the
    outputs of ticks c-n..c-1 as logged and the reading n ticks ago)."""
    from orchestrator.hil.plausibility import INEFFECTIVE_PULSE

    sf = cfg.safety
    nf, nv = int(round(sf.fill_time / 1e-3)), int(round(sf.vent_time / 1e-3))
    rise, fall = {}, {}
    for s in cfg.sensors:
        if not s.valve:
            continue
        p = np.asarray(result["{}.{}".format(*s.reads)])
        out = np.asarray(result[f"hil.out_{s.valve}"])
        cs = np.concatenate([[0.0], np.cumsum(out)])
        c = np.arange(nf, len(p))
        mean = (cs[c] - cs[c - nf]) / nf
        sel = mean >= sf.fill_duty
        if np.any(sel):
            rise[s.name] = float(np.min((p[c] - p[c - nf])[sel]))
        c = np.arange(nv, len(p))
        off = (cs[c] - cs[c - nv]) <= INEFFECTIVE_PULSE * nv
        sel = off & (p[c - nv] > sf.vent_above)
        if np.any(sel):
            fall[s.name] = float(np.min((p[c - nv] - p[c])[sel]))
    return rise, fall


# ---------------------------------------------------------------------- a second channel per sensor
CHANNEL2 = {"hil.sensors.rear.channel2": "Dev1/ai3", "hil.sensors.front.channel2": "Dev1/ai4"}


@pytest.mark.parametrize("backend", BACKENDS)
def test_two_channel_run_completes(backend, tmp_path, fmu_dir):
    """rear and front read their chambers on two AI channels each; a healthy run completes, every rule on."""
    run = Run(backend, tmp_path, fmu_dir, overrides=CHANNEL2, duration=1.5)
    assert run.summary["status"] == "completed", (run.summary["status"], run.trip, run.error)
    r = run.result
    assert len(r.data) == 1500 and "hil.v2_central" not in r.columns
    for s in ("rear", "front"):
        v, v2 = np.asarray(r[f"hil.v_{s}"]), np.asarray(r[f"hil.v2_{s}"])
        # one chamber, two parts: apart by the ADC noise (0.3 mV rms) and quantisation only, and independently
        assert np.max(np.abs(v - v2)) < 0.005 and not np.array_equal(v, v2), s
    assert np.ptp(r["hil.v2_rear"]) > 0.3   # the second channel saw the rear inflate (0.4 V per psi)
    if backend == "nidaqmx":           # the server served the extra AI channels
        assert run.report["calls"]["CreateAIVoltageChan"] == 5
    assert run.off_from(len(r.data))


TWO_CHANNEL_FAULTS = {
    # the PID's own channel reads 1.4 psi low (the in-band offset of issue 9), or the second one does (a second
    # channel that read 1.4 psi high would read 2.6 psi: overpressure, the larger of the two, at once)
    "offset_channel1": [{"kind": "sensor_offset", "sensor": "rear", "volts": -0.56, "at": 0.3}],
    "offset_channel2": [{"kind": "sensor_offset", "sensor": "rear", "channel": 2, "volts": -0.56, "at": 0.3}],
}


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("fault", list(TWO_CHANNEL_FAULTS))
def test_disagreeing_channels_trip(backend, fault, tmp_path, fmu_dir):
    """One channel of a two-channel sensor lies by an in-band offset: sensor_disagree after disagree_ticks
    (20), every valve off at the DAQ within one tick; the model rules are relaxed out of the way."""
    ov = {**CHANNEL2, **NO_MODEL_RULE, **NO_RESPONSE_RULE}
    run = Run(backend, tmp_path, fmu_dir, TWO_CHANNEL_FAULTS[fault], ov, duration=1.5)
    header, data = _check_safe_end(run, "sensor_disagree")
    assert run.summary["status"] == "tripped (sensor_disagree)"
    # lock-step: the offset is in the reading of tick 300; the 20th disagreeing tick in a row trips
    assert run.trip["tick"] == 300 + 20 - 1, run.trip
    assert "sensor rear: its two channels Dev1/ai0 and Dev1/ai3" in run.trip["message"]
    # the fault sat on one channel only: the two channels were apart by the offset from tick 300 on
    tick = data[:, header.index("hil.tick")]
    apart = data[:, header.index("hil.v_rear")] - data[:, header.index("hil.v2_rear")]
    sign = 1.0 if fault == "offset_channel1" else -1.0
    assert np.all(np.abs(apart[tick < 300]) < 0.005)
    assert np.allclose(sign * apart[tick >= 300], -0.56, atol=0.005)
    if backend == "emulated":   # the true rear pressure stayed well below the limit
        p_true = data[:, header.index("pneumatics.p_rear")]
        assert np.nanmax(p_true) < 2.0 * PSI < run.summary["hil"]["config"]["safety"]["p_limit"]["rear"]


# ---------------------------------------------------------------------- the model-free rule
RESPONSE_FAULTS = {
    # a dead sensor that reads 0 psi (2.5 V) while the gait holds the rear at 1.2 psi: the PID opens the valve
    # and the reading does not rise; one stuck at 1.5 psi (3.1 V): the PID shuts the valve, the reading does
    # not fall.  Fresh ADC noise on both, so sensor_stale does not see them
    "dead_low": ([{"kind": "stuck", "sensor": "rear", "at": 0.3, "volts": 2.5}], "with its valve open", (300, 360)),
    "stuck_high": ([{"kind": "stuck", "sensor": "rear", "at": 0.3, "volts": 3.1}], "with its valve off", (500, 560)),
}


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("fault", list(RESPONSE_FAULTS))
def test_unresponsive_sensor_trips_without_the_model(backend, fault, tmp_path, fmu_dir):
    """The model-free rule alone (sensor_implausible relaxed): a reading that does not follow its valve trips
    sensor_unresponsive, every valve off at the DAQ within one tick, the true pressure below its limit."""
    faults, words, (lo, hi) = RESPONSE_FAULTS[fault]
    run = Run(backend, tmp_path, fmu_dir, faults, NO_MODEL_RULE, duration=1.5)
    header, data = _check_safe_end(run, "sensor_unresponsive")
    assert words in run.trip["message"] and "sensor rear (Dev1/ai0)" in run.trip["message"]
    # fill: within fill_time (50 ms) + response_ticks (10) of the fault; vent: vent_time (0.2 s) + 10 after it
    assert lo <= run.trip["tick"] <= hi, run.trip
    if backend == "emulated":
        p_true = data[:, header.index("pneumatics.p_rear")]
        assert np.nanmax(p_true) < 2.0 * PSI < run.summary["hil"]["config"]["safety"]["p_limit"]["rear"]


# ---------------------------------------------------------------------- TLS
def _self_signed(tmp_path, name):
    import shutil
    import subprocess

    if shutil.which("openssl") is None:
        pytest.fail("the TLS test makes its certificate with the openssl command line tool; install openssl")
    cert, key = tmp_path / f"{name}.crt", tmp_path / f"{name}.key"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj",
                    f"/CN={name}", "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost",
                    "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True)
    return cert, key


def test_grpc_over_tls_with_a_self_signed_certificate(tmp_path, fmu_dir):
    import nidaqmx  # noqa: F401  (test extra: missing is a failure)
    cert, key = _self_signed(tmp_path, "device-server")
    other, _ = _self_signed(tmp_path, "someone-else")
    ov = _overrides(tmp_path)
    proc, addr = start_server_process(SCENARIO, fmu_dir, overrides=ov, tls_cert=cert, tls_key=key)
    try:
        res = run_hil(SCENARIO, "nidaqmx", 0.3, tmp_path / "tls", fmu_dir=fmu_dir, grpc_address=addr,
                      overrides={**ov, "hil.daq.tls_ca": str(cert)})
        assert res.summary["status"] == "completed"
        assert any("over TLS" in line for line in res.summary["hil"]["backend"]["log"])
        assert len(res.data) == 300
        # a server whose certificate another CA signed is not talked to
        with pytest.raises(DaqError, match="over TLS"):
            run_hil(SCENARIO, "nidaqmx", 0.3, tmp_path / "wrong_ca", fmu_dir=fmu_dir, grpc_address=addr,
                    overrides={**ov, "hil.daq.tls_ca": str(other)})
        # and a plain-text client gets nowhere with a TLS server
        with pytest.raises(DaqError, match="within 5 s"):
            run_hil(SCENARIO, "nidaqmx", 0.3, tmp_path / "plain", fmu_dir=fmu_dir, grpc_address=addr, overrides=ov)
    finally:
        report = stop_server_process(proc)
    assert report["calls"]["CreateTask"] == 4      # only the TLS run with the right CA created tasks


def test_response_rule_misses_a_sensor_stuck_just_below_its_reference(tmp_path, fmu_dir):
    """docs/hil.md's limit of the model-free rule: the rear sensor frozen at the 1.19 psi it read while the
    gait holds 1.2 psi.  The PID winds its duty up slowly (about 0.5 to 0.7), never to fill_duty, the chamber
    reaches the limit first: the pressure model (model_overpressure) is what catches it, not
    sensor_unresponsive (the model's tolerance rule is relaxed here, as in the tests of the response rule)."""
    run = Run("emulated", tmp_path, fmu_dir, [{"kind": "stuck", "sensor": "rear", "at": 0.3}], NO_MODEL_RULE,
              duration=1.5)
    header, data = _check_safe_end(run, "model_overpressure")
    assert 300 + 200 < run.trip["tick"] < 300 + 500, run.trip
    tick = data[:, header.index("hil.tick")]
    duty = data[:, header.index("hil.duty_rear")]
    before = (tick >= 300) & (tick < run.trip["tick"])
    assert duty[tick == 300][0] < 0.55 and 0.65 < np.max(duty[before]) < 0.8, np.max(duty[before])
    assert "sensor_unresponsive" not in [x["kind"] for x in run.summary["hil"]["safety"]["after_trip"]]
