"""Hardware in the loop: the controller FMU at 1 kHz against a DAQ, with the simulation's scenarios.

::

    from orchestrator.hil import run_hil
    result = run_hil("scenarios/hil_gait.toml", daq="emulated", duration=5.0, out_dir="results/hil")
    result.summary["hil"]["timing"]["lateness_us"]["p99"], result.summary["status"]

Roles, from ``[hil]`` (see :mod:`orchestrator.hil.daq`):

``controller``   the controller FMU, stepped in this process every tick
``plant``        replaced by the rig: its sensor outputs come from the DAQ's analog
                 inputs (volts -> Pa through each sensor's calibration), its duty inputs
                 go to the valves (counter PWM or digital PWM)
``twin``         optional: the body FMU as a digital twin, fed with the plant outputs
                 estimated from the *measured* pressures (f_a = area * p_central, the
                 friction coefficients from the contact model of the extremal actuators)

One tick (deadline ``t_k = t0 + k h``)::

    backend.wait -> read volts -> pressures -> safety checks
        -> controller.set_inputs/step/get_outputs -> backend.write(duties, watchdog)
        -> twin step -> one record into the log ring

The record holds the scenario's ``[record]`` columns (the simulation master's
``time`` then ``component.variable``; rig-side signals the DAQ cannot measure
are the emulated rig's true values, or NaN on real hardware) followed by
``hil.seq`` (record number, no gaps), ``hil.tick`` (deadline index: a jump is
a skipped tick), ``hil.lateness_us``, ``hil.exec_us``, ``hil.safe``,
``hil.v_<sensor>`` (raw volts; ``hil.v2_<sensor>`` of a second channel, ``channel2``),
``hil.duty_<valve>`` (the controller's command),
``hil.out_<valve>`` (what the DAQ was told to put out: a counter's duty while its task runs,
0 once stopped; a digital line's level), ``hil.p_model_<sensor>`` (the pressure predicted from
the valve outputs, :mod:`~orchestrator.hil.plausibility`) and ``hil.watchdog``.  Every exit path (normal end, safety trip, exception,
Ctrl-C, SIGTERM) goes through ``backend.safe_state()`` (every valve off).
"""
from __future__ import annotations

import ctypes
import json
import os
import platform
import signal
import time
import traceback
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np

from fmus.common.vartable import PSI

from ..components import Component
from ..errors import CosimError, ScenarioError
from ..recorder import Result, write_summary
from ..scenario import Scenario, load_scenario
from .daq import BACKENDS, DaqBackend, DaqError, HilConfig, Tick, make_backend, parse_hil
from .logwriter import RingLog, read_log
from .pacing import GcFrozen, LatencyStats, plot_timing, realtime_setup, realtime_teardown
from .plausibility import PressureModel
from .safety import LatchError, Safety

__all__ = ["run_hil", "parse_hil", "HilConfig", "DaqBackend", "DaqError", "Shutdown", "BACKENDS"]


class Shutdown(BaseException):
    """Raised by the loop when SIGTERM/SIGHUP arrived (KeyboardInterrupt for SIGINT)."""


# Signals only note themselves here; the loop raises at the top of the next tick.  An exception raised
# from the handler itself could land inside an FMU's Python code (the FMUs share this interpreter),
# where the wrapper turns it into fmi2Error and the stop would read as an FMU failure.
_STOP: List[str] = []


class RigSide(Component):
    """A rig-side component as the master sees it: outputs from the DAQ (or NaN), inputs to the valves."""

    def __init__(self, name, spec):
        self.name, self.info = name, spec.info

    def setup(self, parameters, start_time, stop_time):
        for i in range(len(self.real_outputs)):
            self.y_real[i] = float("nan")

    def set_inputs(self):
        pass

    def step(self, t, h):
        pass

    def get_outputs(self):
        pass

    def safe_stop(self):
        pass


class TwinInputs:
    """The plant outputs a body twin needs, estimated from the measured pressures.

    ``f_a = area_central * p_central`` (``area_central_vacuum`` below zero, where the
    plant has it), ``mu = mu_low + (mu_high - mu_low) z`` with ``z`` the smoothstep load
    share between ``p_contact`` and ``p_firm`` through a first-order lag, as in the
    pneumatics FMU, computed by that model's own functions (``fmus.pneumatics.model``); the
    parameters are the plant's (scenario values or FMU defaults).
    """

    def __init__(self, sc: Scenario, cfg: HilConfig, wanted: Sequence[str]):
        spec = sc.components[cfg.plant]
        var = spec.info.variables

        def par(n, default=None):
            if n in spec.parameters:
                return float(spec.parameters[n])
            if n in var and var[n].start is not None:
                return float(var[n].start)
            if default is None:
                raise ScenarioError(f"[hil] twin = {cfg.twin!r}: the plant {cfg.plant!r} has no parameter {n!r} "
                                    f"to estimate its outputs from the measured pressures", sc.path)
            return default

        self.sensor_of = {}
        for i, s in enumerate(cfg.sensors):
            v = s.reads[1]
            for act in ("rear", "central", "front"):
                if v in (f"p_{act}_meas", f"p_{act}"):
                    self.sensor_of[act] = i
        self.wanted = list(wanted)
        for w in self.wanted:
            need = {"f_a": ["central"], "mu1": ["rear"], "mu2": ["front"]}.get(w)
            if need is None:
                raise ScenarioError(f"[hil] twin = {cfg.twin!r} needs {cfg.plant}.{w}, which cannot be estimated "
                                    f"from the measured pressures (only f_a, mu1, mu2 and the sensor signals)",
                                    sc.path)
            for a in need:
                if a not in self.sensor_of:
                    raise ScenarioError(f"[hil] twin needs {cfg.plant}.{w}, i.e. a sensor on the {a} actuator "
                                        f"(a [hil.sensors.*] reading p_{a}_meas)", sc.path)
        if "f_a" in self.wanted:
            self.area = par("area_central")
            self.area_vac = par("area_central_vacuum", self.area)
        if "mu1" in self.wanted or "mu2" in self.wanted:
            self.mu_low, self.mu_high = par("mu_low"), par("mu_high")
            self.p_contact, self.p_firm = par("p_contact"), par("p_firm")
            self.tau = par("contact_time_constant", 0.0)
        self.z = [0.0, 0.0]

    def values(self, pressures, h) -> List[float]:
        # the pneumatics model's own coupling laws: one source of truth for plant and twin
        from fmus.pneumatics.model import actuator_force, contact_lag, friction_coefficient, load_share

        out = []
        for w in self.wanted:
            if w == "f_a":
                out.append(actuator_force(pressures[self.sensor_of["central"]], self.area, self.area_vac))
            else:
                j = 0 if w == "mu1" else 1
                p = pressures[self.sensor_of["rear" if j == 0 else "front"]]
                self.z[j] = contact_lag(self.z[j], load_share(p, self.p_contact, self.p_firm), h, self.tau)
                out.append(friction_coefficient(self.z[j], self.mu_low, self.mu_high))
        return out


def hil_columns(cfg: HilConfig) -> List[str]:
    return (["hil.seq", "hil.tick", "hil.lateness_us", "hil.exec_us", "hil.safe"]
            + [f"hil.v2_{c.name}" if c.second else f"hil.v_{c.name}" for c in cfg.channels]
            + [f"hil.duty_{v.name}" for v in cfg.valves]
            + ["hil.watchdog"] + [f"hil.out_{v.name}" for v in cfg.valves]
            + [f"hil.p_model_{s.name}" for s in cfg.sensors])


# fault kinds run_hil knows (--faults): where each is injected
LOOP_FAULTS = ("exception", "kill_writer", "stop_writer", "disk_full", "watchdog_stuck")
RIG_FAULT_KINDS = ("out_of_range", "stale", "sensor_offset", "stuck", "drift", "intermittent")
DAQ_FAULTS = ("daq_error", "delay", "late")
FAULT_KINDS = LOOP_FAULTS + RIG_FAULT_KINDS + DAQ_FAULTS


def check_faults(faults, cfg: HilConfig) -> List[dict]:
    """The ``--faults`` list, checked: a list of tables with a known ``kind``, a numeric ``at``."""
    if faults is None:
        return []
    if not isinstance(faults, (list, tuple)):
        raise CosimError(f"--faults must be a JSON list of {{\"kind\": ..., \"at\": seconds}}, got {faults!r}")
    names = [s.name for s in cfg.sensors]
    out = []
    for i, f in enumerate(faults):
        if not isinstance(f, dict) or "kind" not in f:
            raise CosimError(f"--faults[{i}] = {f!r}: expected {{\"kind\": ..., \"at\": seconds}}")
        kind = f["kind"]
        if kind not in FAULT_KINDS:
            raise CosimError(f"--faults[{i}]: unknown fault kind {kind!r}; known kinds: {', '.join(FAULT_KINDS)}")
        at = f.get("at", 0.0)
        if isinstance(at, bool) or not isinstance(at, (int, float)) or not at >= 0:
            raise CosimError(f"--faults[{i}] ({kind}): \"at\" = {at!r} must be a time >= 0 in seconds")
        if kind in RIG_FAULT_KINDS and f.get("sensor") not in names:
            raise CosimError(f"--faults[{i}] ({kind}): \"sensor\" = {f.get('sensor')!r} is not a sensor "
                             f"({', '.join(names)})")
        if kind in RIG_FAULT_KINDS and f.get("channel", 1) not in (1, 2):
            raise CosimError(f"--faults[{i}] ({kind}): \"channel\" = {f.get('channel')!r} must be 1 (the sensor's "
                             f"channel) or 2 (its channel2)")
        if kind in RIG_FAULT_KINDS and f.get("channel", 1) == 2 and not cfg.sensor(f["sensor"]).channel2:
            raise CosimError(f"--faults[{i}] ({kind}): sensor {f['sensor']!r} has no channel2 in [hil.sensors."
                             f"{f['sensor']}]")
        out.append(dict(f))
    return out


def _split_overrides(overrides):
    sim, hil = {}, {}
    for k, v in (overrides or {}).items():
        if k.startswith("hil."):
            hil[k[4:]] = v
        else:
            sim[k] = v
    return sim, hil


def run_hil(scenario_path, daq: str = "emulated", duration: Optional[float] = None, out_dir=None, *,
            fmu_dir=None, overrides: Optional[Mapping[str, object]] = None, grpc_address: Optional[str] = None,
            faults: Optional[Sequence[dict]] = None, rig_factory: Optional[str] = None, realtime: bool = True,
            reset_latch: bool = False, plots: bool = True, progress=None, backend: Optional[DaqBackend] = None,
            quiet: bool = True) -> Result:
    """Run a scenario's controller against a DAQ in real time; write results.csv and summary.json.

    ``overrides`` take ``component.parameter``, ``simulation.key`` and ``hil.table.key``
    (e.g. ``{"hil.safety.max_gap": "0.5 s"}``).  ``faults`` (testing) is a list of
    ``{"kind": ..., "at": seconds, ...}`` (:data:`FAULT_KINDS`, checked by :func:`check_faults`):
    ``out_of_range`` (``volts``), ``stale``, ``stuck`` (at ``volts``, default the value it had: with fresh
    ADC noise), ``sensor_offset`` (``volts``), ``drift``
    (``volts_per_s``), ``intermittent`` (``volts``), each with ``sensor`` and optionally ``channel``
    (1, the default, or 2: the sensor's ``channel2`` only) (emulated rig);
    ``daq_error``, ``delay`` (``seconds``), ``late`` (``count``) (emulated backend); ``exception``,
    ``kill_writer``, ``stop_writer``, ``watchdog_stuck`` (the loop) and ``disk_full`` (``bytes``: the
    log writer's file size limit).  A safe state that could not be confirmed at the DAQ raises
    :class:`DaqError` after the files are written.  Returns the :class:`~orchestrator.recorder.Result`;
    ``result.summary["status"]`` is ``completed``, ``tripped (<kind>)``, ``stopped (...)`` or
    ``failed``; exceptions other than safety trips are re-raised after the files are written.
    """
    scenario_path = Path(scenario_path)
    sim_over, hil_over = _split_overrides(overrides)
    if duration is not None:
        if not duration > 0:
            raise CosimError(f"--duration {duration} must be > 0 s")
        sc0 = load_scenario(scenario_path, sim_over or None, fmu_dir)
        sim_over = dict(sim_over)
        n = max(1, int(round(duration / sc0.step_size)))
        sim_over["simulation.stop_time"] = sc0.start_time + n * sc0.step_size
    sc = load_scenario(scenario_path, sim_over or None, fmu_dir)
    cfg = parse_hil(sc, hil_over)
    faults = check_faults(faults, cfg)
    out = Path(out_dir) if out_dir is not None else Path("results") / f"hil_{sc.name}"
    out.mkdir(parents=True, exist_ok=True)
    safety = Safety(cfg)
    latch_cleared = safety.check_latch(reset_latch)
    loop_faults = sorted((f for f in faults if f.get("kind") in LOOP_FAULTS), key=lambda f: f.get("at", 0.0))
    disk = [f for f in loop_faults if f["kind"] == "disk_full"]
    reserve = reserve_summary(out)

    rec_cols = ["{}.{}".format(*s) for s in sc.record]
    columns = ["time"] + rec_cols + hil_columns(cfg)
    n_ticks = sc.n_steps
    summary = {
        "scenario": sc.name, "scenario_file": str(sc.path), "description": sc.description,
        "mode": "hil", "daq": daq if backend is None else backend.name,
        "algorithm": "hil", "order": [cfg.controller] + ([cfg.twin] if cfg.twin else []),
        "step_size_s": sc.step_size, "start_time_s": sc.start_time, "stop_time_s": sc.stop_time,
        "components": {n: {"fmu": str(s.fmu), "model": s.info.model_name, "guid": s.info.guid,
                           "parameters": s.parameters} for n, s in sc.components.items()},
        "connections": [str(c) for c in sc.connections],
        "host": {"python": platform.python_version(), "machine": platform.machine(), "node": platform.node(),
                 "kernel": platform.release()},
        "hil": {"controller": cfg.controller, "plant": cfg.plant, "twin": cfg.twin,
                "config": cfg.to_dict(), "faults": list(faults or [])},
    }
    if latch_cleared:
        summary["hil"]["latch_cleared"] = latch_cleared

    log = RingLog(out, columns, writer_timeout=cfg.safety.writer_timeout,
                  file_size_limit=int(disk[0].get("bytes", 20000)) if disk else 0)
    if log.kept_aside is not None:
        summary["hil"]["earlier_partial_log_kept_as"] = str(log.kept_aside)
    be: Optional[DaqBackend] = backend
    comps: Dict[str, Component] = {}
    stats = LatencyStats(n_ticks + 8)
    error: Optional[BaseException] = None
    status = "completed"
    rt_report: Dict[str, str] = {}
    safe_problems: List[str] = []
    old_handlers = {}
    wall0 = time.perf_counter()
    try:
        if be is None:
            be = make_backend(daq, cfg, scenario_path=scenario_path, fmu_dir=fmu_dir, overrides=sim_over,
                              hil_overrides=hil_over, faults=faults, rig_factory=rig_factory,
                              grpc_address=grpc_address)
        rig_side = [n for n in cfg.emulated.components if n != cfg.twin]

        def factory(name, spec):
            if name in rig_side:
                return RigSide(name, spec)
            if name not in (cfg.controller, cfg.twin):
                return RigSide(name, spec)   # neither run here nor on the rig: recorded as NaN
            return None

        from .. import make_components
        from ..master import Master

        comps = make_components(sc, factory)
        master = Master(sc, comps)
        for name in sc.order:
            if not isinstance(comps[name], RigSide):
                comps[name].setup(sc.components[name].parameters, sc.start_time, sc.stop_time)
            else:
                comps[name].setup({}, sc.start_time, sc.stop_time)

        _STOP.clear()
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            try:
                old_handlers[sig] = signal.signal(sig, _note_signal)
            except (ValueError, OSError):   # not in the main thread
                pass

        if cfg.timing.lockstep:   # the clock is the tick count: nothing real-time to ask the OS for
            rt_report = {"clock": "lockstep: no real-time clock (SCHED_FIFO, mlockall and the spin not used)"}
        elif realtime:   # before the clock starts: mlockall of a Python process takes a while
            rt_report = realtime_setup(cfg.timing.realtime_priority, cfg.timing.lock_memory, cfg.timing.cpu)
        else:
            rt_report = {"sched_fifo": "not requested (realtime=False)", "mlockall": "not requested"}
        with GcFrozen(cfg.timing.freeze_gc):
            be.open()
            _loop(sc, cfg, be, comps, master, safety, log, stats, n_ticks, loop_faults, PressureModel(sc, cfg))
    except KeyboardInterrupt:
        safety.trip("interrupt", "Ctrl-C (SIGINT)")
        status = "stopped (SIGINT)"
    except Shutdown as exc:
        safety.trip("signal", f"{exc} received")
        status = f"stopped ({exc})"
    except LatchError:
        raise
    except DaqError as exc:
        safety.trip("daq_error", f"{type(exc).__name__}: {exc}")
        error = exc
    except BaseException as exc:  # noqa: BLE001 - every exit path reaches the safe state
        kind = "daq_error" if _is_daq_exception(exc) else "exception"
        safety.trip(kind, f"{type(exc).__name__}: {exc}")
        error = exc
    finally:
        # a second Ctrl-C or SIGTERM must not interrupt the way to the safe state: note it, go on
        late_signals: List[str] = []
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            try:
                prev = signal.signal(sig, lambda n, f: late_signals.append(signal.Signals(n).name))
                old_handlers.setdefault(sig, prev)
            except (ValueError, OSError):
                pass
        if be is not None:
            safe_problems = be.safe_state()   # never raises; always, also after a normal end
        realtime_teardown(rt_report)
        for sig, h in old_handlers.items():
            try:
                signal.signal(sig, h)
            except (ValueError, OSError):
                pass
        if be is not None:
            be.close()
        for c in comps.values():
            c.safe_stop()
    wall = time.perf_counter() - wall0
    if late_signals:
        summary["hil"]["signals_during_shutdown"] = late_signals

    # ------------------------------------------------------------ the log
    normal = error is None and not status.startswith("stopped")
    try:
        path, rows = log.finish() if normal else log.abort()
    except Exception as exc:  # the writer failed: say so, keep what is on disk
        path, rows = log.partial, -1
        summary["log_error"] = str(exc)
    header, data = read_log(path)
    result = Result(header, data, summary, out)

    trip = safety.trip_info
    if trip is not None and status == "completed":
        status = f"tripped ({trip.kind})"
    if error is not None:
        status = "failed"
        summary["error"] = f"{type(error).__name__}: {error}"
        if not isinstance(error, CosimError):
            summary["traceback"] = traceback.format_exception(error)[-4:]
    summary["status"] = status
    summary["steps_done"] = int(stats.n)
    summary["end_time_s"] = float(data[-1, 0]) if len(data) else sc.start_time
    summary["wall_time_s"] = wall
    summary["us_per_step"] = 1e6 * wall / max(1, stats.n)
    summary["rows_recorded"] = int(len(data))
    seqs = data[:, header.index("hil.seq")] if len(data) else np.empty(0)
    gaps = int(np.sum(np.diff(seqs) != 1)) if len(seqs) > 1 else 0
    summary["hil"].update({
        "backend": be.info() if be is not None else {"backend": daq},
        "realtime": {**rt_report, "gc": "frozen and disabled during the loop" if cfg.timing.freeze_gc else "on",
                     **({} if cfg.timing.lockstep else {"spin_us": round(cfg.timing.spin * 1e6, 3)})},
        "timing": stats.summary(sc.step_size, int(round(cfg.timing.warmup / sc.step_size)), cfg.timing.lockstep),
        "safety": {"tripped": trip is not None, "trip": trip.to_dict() if trip else None,
                   "after_trip": safety.later, "overpressure_latched": safety.overpressure_latched,
                   "latch_file": str(safety.latch_file) if safety.latch_file else None,
                   "latch_problem": safety.latch_problem,
                   "safe_state": "all valves off" if not safe_problems else
                   "NOT CONFIRMED: the safe state could not be confirmed at the DAQ (" + "; ".join(safe_problems)
                   + "); only the hardware watchdog and the relief valve protect the rig now",
                   "safe_state_confirmed": not safe_problems,
                   "watchdog_line": cfg.safety.watchdog_line or None},
        "log": {"file": str(path), "rows": int(len(data)), "rows_on_disk_at_end": rows, "sequence_gaps": gaps,
                "writer_pid": log.writer_pid, "finalised": normal and path.name == "results.csv"},
        "tracking": tracking(result, cfg),
    })
    if trip is not None:
        print_fn = (lambda *a: None) if quiet else print
        print_fn(f"HIL safe state: {trip.kind}: {trip.message}")
    files = []
    if plots:
        try:
            p = plot_timing(stats, sc.step_size, out / "hil_timing.png",
                            f"{sc.name} on {summary['daq']}: {status}", lockstep=cfg.timing.lockstep)
            if p:
                files.append(p)
        except Exception as exc:  # pragma: no cover - plotting is a nicety
            summary["plot_error"] = f"{type(exc).__name__}: {exc}"
    if error is None and len(data) > 10 and sc.analysis.get("kind"):
        try:
            from ..analysis import analyze

            summary["analysis"], more = analyze(result, sc, out, plots)
            files += more
        except Exception as exc:  # the analysis assumes a simulation; keep the HIL result
            summary["analysis_error"] = f"{type(exc).__name__}: {exc}"
    summary["plots"] = files
    write_summary_reserved(out / "summary.json", summary, reserve)
    if safe_problems and not quiet:
        print("HIL: " + summary["hil"]["safety"]["safe_state"])
    if error is not None:
        if safe_problems and isinstance(error, CosimError):
            raise DaqError(f"{error}; {summary['hil']['safety']['safe_state']}") from error
        raise error
    if safe_problems:
        raise DaqError(summary["hil"]["safety"]["safe_state"])
    return result


SUMMARY_RESERVE = 1 << 18   # bytes set aside at the start for summary.json, for a disk that fills up


def reserve_summary(out: Path) -> Optional[Path]:
    """Claim the space of the summary before the run: a disk that fills up during the run still takes it."""
    p = out / ".summary.reserved"
    try:
        with open(p, "wb") as fh:
            fh.write(b" " * SUMMARY_RESERVE)
            fh.flush()
            os.fsync(fh.fileno())
        return p
    except OSError:
        return None


def write_summary_reserved(path: Path, summary: dict, reserve: Optional[Path]) -> None:
    """write_summary; on a full disk, the JSON goes into the reserved blocks (trailing blanks are valid JSON)."""
    try:
        write_summary(path, summary)
    except OSError as exc:
        if reserve is None or not reserve.exists():
            raise
        summary["summary_note"] = f"written into the space reserved at the start ({exc.strerror})"
        tmp = path.with_name(path.name + ".tmp")
        tmp.unlink(missing_ok=True)
        text = json.dumps(_clean(summary), indent=1).encode()
        if len(text) > SUMMARY_RESERVE:
            summary = {k: summary[k] for k in ("scenario", "status", "error", "hil") if k in summary}
            text = json.dumps(_clean(summary))[:SUMMARY_RESERVE].encode()
        with open(reserve, "r+b") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(reserve, path)
        return
    if reserve is not None:
        reserve.unlink(missing_ok=True)


def _clean(x):
    if isinstance(x, float):
        return x if x == x and abs(x) != float("inf") else None
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.generic):
        return _clean(x.item())
    return x


def _note_signal(signum, frame):
    _STOP.append(signal.Signals(signum).name)


def _stop_requested() -> None:
    name = _STOP[0]
    if name == "SIGINT":
        raise KeyboardInterrupt
    raise Shutdown(name)


def _is_daq_exception(exc) -> bool:
    mod = type(exc).__module__ or ""
    return mod.startswith("nidaqmx") or mod.startswith("grpc")


def tracking(result: Result, cfg: HilConfig) -> dict:
    """RMS of reference minus measured pressure per actuator (all ticks, and ticks before any trip)."""
    out = {}
    cols = result.columns
    if not len(result.data):
        return out
    safe = result["hil.safe"] if "hil.safe" in cols else np.zeros(len(result.data))
    ok = safe == 0
    for s in cfg.sensors:
        ref = f"{cfg.controller}.p_ref_{s.name}"
        meas = "{}.{}".format(*s.reads)
        if ref in cols and meas in cols:
            e = result[ref][ok] - result[meas][ok]
            if len(e):
                out[s.name] = {"rmse_psi": float(np.sqrt(np.mean(e ** 2)) / PSI), "samples": int(len(e))}
    return out


def _loop(sc: Scenario, cfg: HilConfig, be: DaqBackend, comps, master, safety: Safety, log: RingLog,
          stats: LatencyStats, n_ticks: int, loop_faults, model: PressureModel) -> int:
    h, t0 = sc.step_size, sc.start_time
    period_ns = int(round(h * 1e9))
    ns, nv = len(cfg.sensors), len(cfg.valves)
    chans = cfg.channels
    nc = len(chans)                          # AI channels: every sensor's, then the second channels
    volts = (ctypes.c_double * nc)()
    duties = (ctypes.c_double * nv)()
    zeros = (ctypes.c_double * nv)()
    outs = (ctypes.c_double * nv)()          # what the DAQ was told, as the backend reports it
    predicted = model.pressures
    lockstep = cfg.timing.lockstep
    k_prev = 0
    pressures = [0.0] * nc                   # per channel; the first ns are the sensors' (the PID's) own
    sensors = cfg.sensors
    p_min = [sensors[c.sensor].p_min for c in chans]      # a second channel has its sensor's calibration
    v_off = [sensors[c.sensor].out_min * sensors[c.sensor].supply for c in chans]
    slope = [sensors[c.sensor].slope for c in chans]
    ctrl = comps[cfg.controller]
    twin = comps[cfg.twin] if cfg.twin else None
    ctrl_links = master.links[cfg.controller]
    twin_links = master.links[cfg.twin] if twin else []
    rig_links = [lk for n, c in comps.items() if isinstance(c, RigSide) for lk in master.links[n]]
    cmd = [(ctrl.y_real, ctrl.real_outputs.index(v.command[1])) for v in cfg.valves]
    # sensor readings into the rig-side components' outputs
    s_slots = []
    for i, s in enumerate(sensors):
        c = comps[s.reads[0]]
        if s.reads[1] in c.real_outputs:
            s_slots.append((i, c.y_real, c.real_outputs.index(s.reads[1])))
    # the rig's true values (emulated) for the other rig-side outputs
    measured = {"{}.{}".format(*s.reads) for s in sensors}
    t_slots = []
    truth = (ctypes.c_double * max(1, len(be.truth_names)))()
    for j, name in enumerate(be.truth_names):
        cn, v = name.split(".", 1)
        c = comps.get(cn)
        if isinstance(c, RigSide) and v in c.real_outputs and name not in measured:
            t_slots.append((j, c.y_real, c.real_outputs.index(v)))
    # the twin's inputs estimated from the measured pressures
    est, e_slots = None, []
    if twin is not None:
        plant = comps[cfg.plant]
        wanted = [c.src_var for c in sc.connections if c.src == cfg.plant and c.dst == cfg.twin
                  and "{}.{}".format(c.src, c.src_var) not in measured]
        wanted = list(dict.fromkeys(wanted))
        if wanted:
            est = TwinInputs(sc, cfg, wanted)
            e_slots = [(k, plant.y_real, plant.real_outputs.index(w)) for k, w in enumerate(wanted)]
    hold_ticks = int(round(cfg.safety.hold_after_trip / h))
    base = 1 + len(sc.record)
    c_seq, c_tick, c_late, c_exec, c_safe = base, base + 1, base + 2, base + 3, base + 4
    c_v, c_d, c_wd = base + 5, base + 5 + nc, base + 5 + nc + nv
    c_out, c_pm = c_wd + 1, c_wd + 1 + nv
    faults = [f for f in loop_faults if f["kind"] != "disk_full"]
    fault_tick = int(round(float(faults[0]["at"]) / h)) if faults else 1 << 62
    wd_stuck = False
    record = master._record
    mono = time.monotonic_ns
    tick = Tick()
    seq = 0
    t_comm = t0
    overran = False
    exec_prev = 0
    hold_until = -1
    wd = False
    written = duties
    late_arr, exec_arr, index_arr = stats.late, stats.exec_ns, stats.index
    while True:
        be.wait(tick)
        if _STOP:
            _stop_requested()
        k = tick.index
        if k >= n_ticks:
            break
        be.read(volts)
        t = t0 + k * h
        h_eff = t + h - t_comm
        for i in range(nc):
            pressures[i] = p_min[i] + (volts[i] - v_off[i]) * slope[i]
        for i, y, yi in s_slots:
            y[yi] = pressures[i]
        if t_slots:
            be.read_truth(truth)
            for j, y, yi in t_slots:
                y[yi] = truth[j]
        if est is not None:
            vals = est.values(pressures, h_eff)
            for j, y, yi in e_slots:
                y[yi] = vals[j]
        safety.tick, safety.t = k, t
        if k > k_prev:   # the pressures predicted for now from the valve outputs since the last tick
            model.step(outs, (k - k_prev) * h)
            k_prev = k
        while k >= fault_tick:
            f = faults.pop(0)
            fault_tick = int(round(float(faults[0]["at"]) / h)) if faults else 1 << 62
            if f["kind"] == "exception":
                raise RuntimeError(f"injected exception at t = {t:.3f} s")
            if f["kind"] == "kill_writer":
                os.kill(log.writer_pid, signal.SIGKILL)
                log.proc.wait()
            elif f["kind"] == "stop_writer":
                os.kill(log.writer_pid, signal.SIGSTOP)
            elif f["kind"] == "watchdog_stuck":
                wd_stuck = True
        if not safety.tripped:
            safety.check_sensors(volts, pressures, k, t)
            safety.check_model(pressures, predicted, k, t)
            safety.check_response(pressures, outs, k, t)
            safety.check_timing(tick, overran, t)
            if log.overflow:
                safety.trip("log_overflow", "the log writer fell behind; the ring is nearly full", k, t)
            problem = log.check(mono())
            if problem is not None:
                safety.trip("log_writer", problem, k, t)
        if not safety.tripped:
            for u, ui, y, yi in ctrl_links:
                u[ui] = y[yi]
            ctrl.set_inputs()
            ctrl.step(t_comm, h_eff)
            ctrl.get_outputs()
            for i in range(nv):
                y, yi = cmd[i]
                duties[i] = y[yi]
            if not wd_stuck:
                wd = not wd
            be.write(duties, wd)
            written = duties
        else:
            if hold_until < 0:
                be.safe_state()   # every valve off now; the watchdog line stops toggling
                hold_until = k + hold_ticks
                written = zeros
            elif k >= hold_until:
                break
        for u, ui, y, yi in rig_links:
            u[ui] = y[yi]
        if twin is not None:
            for u, ui, y, yi in twin_links:
                u[ui] = y[yi]
            twin.set_inputs()
            twin.step(t_comm, h_eff)
            twin.get_outputs()
        t_comm = t + h
        row = log.row()
        record(row, t)
        row[c_seq] = seq
        row[c_tick] = k
        row[c_late] = tick.late_ns * 1e-3
        row[c_exec] = exec_prev * 1e-3
        row[c_safe] = 1.0 if hold_until >= 0 else 0.0
        for i in range(nc):
            row[c_v + i] = volts[i]
        for i in range(nv):
            row[c_d + i] = written[i]
        row[c_wd] = 1.0 if wd else 0.0
        be.outputs(outs)
        for i in range(nv):
            row[c_out + i] = outs[i]
        for i in range(ns):
            row[c_pm + i] = predicted[i]
        log.commit()
        seq += 1
        n = stats.n
        late_arr[n] = tick.late_ns
        index_arr[n] = k
        end = mono()
        exec_prev = end - tick.wake_ns
        exec_arr[n] = exec_prev
        stats.n = n + 1
        if tick.skipped:
            stats.skipped += tick.skipped
        if tick.daq_late:
            stats.daq_late += 1
        overran = end > tick.deadline_ns + period_ns and not lockstep
        if overran:
            stats.overruns += 1
        if stats.n > 1:
            gap = tick.wake_ns - stats.last_wake
            if gap > stats.max_gap_ns:
                stats.max_gap_ns = gap
        stats.last_wake = tick.wake_ns
    return seq
