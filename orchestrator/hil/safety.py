"""The safety supervisor: when to go to the safe state, and why.

The safe state is every valve off: the valves are normally closed, so an
unpowered valve connects its actuator to the vacuum pump and the actuator
deflates.  The loop calls :meth:`Safety.check_sensors` and
:meth:`Safety.check_timing` every tick; the first rule that fails trips the
supervisor, which then stays tripped (latched) for the rest of the run:

Readings are per AI channel (:func:`~orchestrator.hil.daq.ai_channels`: every sensor's
``channel``, then the ``channel2`` of the sensors that have a second one); band, stale and rate
apply to every channel, the other rules to each sensor:

``sensor_band``     a reading outside its plausible band for ``band_ticks`` ticks in a row
                    (broken wire, short to supply, unpowered sensor)
``sensor_stale``    ``stale_ticks`` bit-identical readings in a row (a frozen ADC or driver
                    buffer: a live analog channel always carries a few LSB of noise)
``overpressure``    a pressure above its ``p_limit`` (the larger of a sensor's two channels);
                    latched like a pneumatic pressure
                    switch: it stays tripped when the pressure falls, until :meth:`reset`
                    (and, with ``latch_file``, across runs until ``--reset-latch``)
``sensor_rate``     a reading that changes faster than ``max_rate`` for ``rate_ticks`` ticks in a
                    row (a loose contact, interference: no chamber can move that fast)
``sensor_implausible``  a reading further than ``model_tolerance`` from the pressure predicted
                    from the valve outputs (:mod:`~orchestrator.hil.plausibility`) for
                    ``model_ticks`` ticks in a row: an offset, drift or stuck sensor that stays
                    in band and looks plausible to the PID
``model_overpressure``  the predicted pressure above its ``p_limit``, whatever the sensor says;
                    latched like ``overpressure``
``sensor_disagree`` a sensor's two channels further apart than ``disagree_tolerance`` for
                    ``disagree_ticks`` ticks in a row: one of them lies (an in-band offset, a drift)
``sensor_unresponsive``  model-free, the reading does not follow its valve: over the last
                    ``fill_time`` the chamber's valve was open at least ``fill_duty`` of the time
                    and the reading rose by less than ``fill_rise``, or over the last
                    ``vent_time`` the valve was off throughout, the reading started above
                    ``vent_above`` and fell by less than ``vent_fall``; ``response_ticks`` ticks
                    in a row (a dead or stuck sensor, a stuck valve, no supply: no plant
                    parameter enters)
``overrun``         ``max_consecutive_misses`` ticks in a row that skipped deadlines or overran
                    (not counted during the first ``[hil.timing] warmup`` seconds)
``gap``             two ticks further apart than ``max_gap``
``daq_error``, ``exception``, ``signal``, ``interrupt``, ``log_overflow``, ``log_writer``
                    reported by the loop through :meth:`trip` (``log_writer``: the log writer
                    died, stopped answering for ``writer_timeout`` or failed to write)

The model and rate rules start after ``model_warmup``; ``sensor_unresponsive`` once a whole window
has been seen.

Nothing here allocates per tick; a trip builds its message once.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional

from fmus.common.vartable import PSI

from ..errors import CosimError
from .daq import HilConfig, Tick, ai_channels
from .plausibility import INEFFECTIVE_PULSE

KINDS = ("sensor_band", "sensor_stale", "sensor_rate", "sensor_implausible", "overpressure",
         "model_overpressure", "sensor_disagree", "sensor_unresponsive", "overrun", "gap", "daq_error", "exception",
         "signal", "interrupt", "log_overflow", "log_writer")
LATCHING = ("overpressure", "model_overpressure")


@dataclass
class TripInfo:
    kind: str
    message: str
    tick: int
    time: float
    wall: float

    def to_dict(self) -> dict:
        return {"kind": self.kind, "message": self.message, "tick": self.tick, "time_s": self.time,
                "wall_time": self.wall}


class LatchError(CosimError):
    """An over-pressure latch from an earlier run is still set."""


class Safety:
    def __init__(self, cfg: HilConfig):
        self.cfg = cfg
        s = cfg.safety
        self.sensors = cfg.sensors
        self.channels = ai_channels(cfg.sensors)
        n = len(self.channels)                                     # band, stale, rate: per AI channel
        self.band = [cfg.sensors[c.sensor].band for c in self.channels]
        self.limits = [s.p_limit[x.name] for x in cfg.sensors]   # parse_hil refuses a sensor without one
        # the second channel of each sensor (index into the readings), or -1
        self.second = [next((j for j, c in enumerate(self.channels) if c.second and c.sensor == i), -1)
                       for i in range(len(cfg.sensors))]
        self.disagree_tol = s.disagree_tolerance
        self.disagree_ticks = s.disagree_ticks
        self._apart = [0] * len(cfg.sensors)
        # sensor_unresponsive: (sensor, valve) pairs; per pair a ring of the last readings and valve outputs
        vnames = [v.name for v in cfg.valves]
        self.resp_pairs = [(i, vnames.index(x.valve)) for i, x in enumerate(cfg.sensors) if x.valve in vnames]
        self.fill_n = max(1, int(round(s.fill_time / cfg.period)))
        self.vent_n = max(1, int(round(s.vent_time / cfg.period)))
        self.fill_duty, self.fill_rise = s.fill_duty, s.fill_rise
        self.vent_above, self.vent_fall = s.vent_above, s.vent_fall
        self.resp_ticks = s.response_ticks
        ring = max(self.fill_n, self.vent_n)
        self._ring = ring
        self._ring_p = [[0.0] * ring for _ in self.resp_pairs]
        self._ring_o = [[0.0] * ring for _ in self.resp_pairs]
        self._sum_fill = [0.0] * len(self.resp_pairs)   # valve output summed over the last fill_n ticks
        self._sum_vent = [0.0] * len(self.resp_pairs)
        self._count = 0
        self._dead = [0] * len(self.resp_pairs)
        self.stale_ticks = s.stale_ticks
        self.band_ticks = s.band_ticks
        self.max_misses = s.max_consecutive_misses
        self.max_gap_ns = int(s.max_gap * 1e9)
        self.period_ns = int(round(cfg.period * 1e9))
        self.warmup_ticks = int(round(cfg.timing.warmup / cfg.period))
        self._last = [float("nan")] * n
        self._same = [0] * n
        self._out = [0] * n
        self._misses = 0
        self._prev_wake = 0
        self.max_step = s.max_rate * cfg.period       # Pa per tick
        self.rate_ticks = s.rate_ticks
        self.tolerance = s.model_tolerance
        self.model_ticks = s.model_ticks
        self.model_warmup_ticks = int(round(s.model_warmup / cfg.period))
        self._p_prev = [float("nan")] * n
        self._k_prev = -1
        self._fast = [0] * n
        self._off = [0] * len(cfg.sensors)            # the model rule: per sensor (its first channel)
        self.tick = -1                  # the loop's current tick and time: the default of a trip
        self.t = float("nan")
        self.trip_info: Optional[TripInfo] = None
        self.later: List[dict] = []     # rules that failed after the trip (kept for the record, at most 20)
        self.overpressure_latched = False
        self.latch_file = Path(s.latch_file) if s.latch_file else None
        self.latch_problem: Optional[str] = None

    @property
    def tripped(self) -> bool:
        return self.trip_info is not None

    # ------------------------------------------------------------ rules
    def check_sensors(self, volts, pressures, tick_index: int, t: float) -> bool:
        """True while every reading is plausible, fresh and below its limit, and every sensor's two
        channels agree.  ``volts`` and ``pressures``: one per AI channel (:attr:`channels` order)."""
        ok = True
        chans = self.channels
        for i in range(len(self._last)):
            v = volts[i]
            lo, hi = self.band[i]
            if not (lo <= v <= hi):   # also catches NaN
                self._out[i] += 1
                if self._out[i] >= self.band_ticks:
                    c = chans[i]
                    ok = self._fail("sensor_band", f"sensor {c.name} ({c.channel}) reads {v:.4g} V, outside its "
                                    f"plausible band [{lo:g}, {hi:g}] V for {self._out[i]} ticks", tick_index, t) and ok
            else:
                self._out[i] = 0
            if v == self._last[i]:
                self._same[i] += 1
                if self._same[i] + 1 >= self.stale_ticks:
                    c = chans[i]
                    ok = self._fail("sensor_stale", f"sensor {c.name} ({c.channel}) stale: {self._same[i] + 1} "
                                    f"identical readings ({v!r} V) in a row", tick_index, t) and ok
            else:
                self._same[i] = 0
                self._last[i] = v
            p = pressures[i]
            if tick_index >= self.model_warmup_ticks and self._k_prev >= 0:
                dp = p - self._p_prev[i]
                allowed = self.max_step * (tick_index - self._k_prev)
                if dp > allowed or -dp > allowed or dp != dp:
                    self._fast[i] += 1
                    if self._fast[i] >= self.rate_ticks:
                        c = chans[i]
                        ok = self._fail("sensor_rate", f"sensor {c.name} ({c.channel}) changed by {dp:.0f} Pa in "
                                        f"{tick_index - self._k_prev} tick(s), faster than max_rate "
                                        f"{self.max_step / self.cfg.period / PSI:g} psi/s, {self._fast[i]} ticks "
                                        f"in a row", tick_index, t) and ok
                else:
                    self._fast[i] = 0
            self._p_prev[i] = p
        self._k_prev = tick_index
        for i in range(len(self.limits)):
            p = pressures[i]
            j = self.second[i]
            q = pressures[j] if j >= 0 else p
            top, which = (q, f" (second channel {chans[j].channel})") if q > p else (p, "")
            if top > self.limits[i]:
                s = self.sensors[i]
                ok = self._fail("overpressure", f"{s.name} pressure {top:.0f} Pa ({top / PSI:.3f} psi){which} "
                                f"above its limit {self.limits[i]:.0f} Pa "
                                f"({self.limits[i] / PSI:.3f} psi); latched", tick_index, t) and ok
            if j >= 0:
                e = p - q
                if self._in_a_row(self._apart, i, not -self.disagree_tol <= e <= self.disagree_tol) \
                        >= self.disagree_ticks:
                    s = self.sensors[i]
                    ok = self._fail("sensor_disagree", f"sensor {s.name}: its two channels {s.channel} and "
                                    f"{s.channel2} read {p / PSI:.3f} and {q / PSI:.3f} psi, {abs(e) / PSI:.3f} "
                                    f"psi apart (disagree_tolerance {self.disagree_tol / PSI:g} psi) for "
                                    f"{self._apart[i]} ticks", tick_index, t) and ok
        return ok

    @staticmethod
    def _in_a_row(counts, i, bad: bool) -> int:
        """The debounce of a rule: how many ticks in a row ``bad`` has held for item ``i`` (NaN is bad: the
        callers test ``not lo <= x <= hi``)."""
        counts[i] = counts[i] + 1 if bad else 0
        return counts[i]

    def check_response(self, pressures, outputs, tick_index: int, t: float) -> bool:
        """The model-free rule: each chamber's reading must follow its valve.  ``outputs``: what the DAQ
        put on each valve ([hil.valves] order) since the last tick; ``pressures``: the readings (a sensor's
        first channel).  True while every reading responds."""
        c = self._count
        self._count = c + 1
        L = self._ring
        nf, nv = self.fill_n, self.vent_n
        slot = c % L
        ok = True
        for m, (i, v) in enumerate(self.resp_pairs):
            p, o = pressures[i], outputs[v]
            rp, ro = self._ring_p[m], self._ring_o[m]
            what = None
            # the outputs of the last n ticks (this one included) and the reading n ticks ago
            self._sum_fill[m] += o - (ro[(c - nf) % L] if c >= nf else 0.0)
            self._sum_vent[m] += o - (ro[(c - nv) % L] if c >= nv else 0.0)
            if c >= nf:
                mean = self._sum_fill[m] / nf
                dp = p - rp[(c - nf) % L]
                if mean >= self.fill_duty and not dp >= self.fill_rise:
                    what = f"rose by {dp / PSI:.3f} psi in {nf} ticks with its valve open {100 * mean:.0f} % of the time " \
                           f"(at least {self.fill_rise / PSI:g} psi expected)"
            if what is None and c >= nv and self._sum_vent[m] <= INEFFECTIVE_PULSE * nv:
                p0 = rp[(c - nv) % L]
                if p0 > self.vent_above and not p0 - p >= self.vent_fall:
                    what = f"fell by {(p0 - p) / PSI:.3f} psi from {p0 / PSI:.3f} psi in {nv} ticks with its valve " \
                           f"off (at least {self.vent_fall / PSI:g} psi expected)"
            if self._in_a_row(self._dead, m, what is not None) >= self.resp_ticks:
                s = self.sensors[i]
                ok = self._fail("sensor_unresponsive", f"sensor {s.name} ({s.channel}) {what}, {self._dead[m]} "
                                f"ticks in a row: a dead or stuck sensor, a stuck valve or no supply",
                                tick_index, t) and ok
            rp[slot] = p
            ro[slot] = o
        return ok

    def check_model(self, pressures, predicted, tick_index: int, t: float) -> bool:
        """True while every sensor agrees with the pressure predicted from the valve outputs and every
        prediction is below its limit."""
        if tick_index < self.model_warmup_ticks:
            return True
        ok = True
        for i in range(len(self._off)):
            q = predicted[i]
            s = self.sensors[i]
            if q > self.limits[i] or q != q:
                ok = self._fail("model_overpressure", f"{s.name} pressure predicted from the valve outputs "
                                f"{q:.0f} Pa ({q / PSI:.3f} psi) above its limit {self.limits[i] / PSI:.3f} psi "
                                f"(the sensor reads {pressures[i] / PSI:.3f} psi); latched", tick_index, t) and ok
            # the sensor reads only its span (the +-5 psi part reads -5 psi at most below atmosphere)
            e = pressures[i] - (s.p_min if q < s.p_min else (s.p_max if q > s.p_max else q))
            if self._in_a_row(self._off, i, not -self.tolerance <= e <= self.tolerance) >= self.model_ticks:
                ok = self._fail("sensor_implausible", f"sensor {s.name} ({s.channel}) reads "
                                f"{pressures[i] / PSI:.3f} psi, the pressure predicted from the valve outputs "
                                f"is {q / PSI:.3f} psi: {abs(e) / PSI:.3f} psi apart (model_tolerance "
                                f"{self.tolerance / PSI:g} psi) for {self._off[i]} ticks", tick_index, t) and ok
        return ok

    def check_timing(self, tick: Tick, overran: bool, t: float) -> bool:
        """True while the loop keeps its deadlines well enough."""
        ok = True
        if (tick.skipped or overran or tick.daq_late) and tick.index >= self.warmup_ticks:
            self._misses += 1
            if self._misses >= self.max_misses:
                ok = self._fail("overrun", f"{self._misses} ticks in a row missed their deadline "
                                f"(last: {tick.skipped} skipped, lateness {tick.late_ns / 1e3:.0f} us)",
                                tick.index, t)
        else:
            self._misses = 0
        if self._prev_wake:
            gap = tick.wake_ns - self._prev_wake
            if gap > self.max_gap_ns:
                ok = self._fail("gap", f"{gap / 1e6:.1f} ms between two ticks, more than max_gap "
                                f"{self.max_gap_ns / 1e6:g} ms", tick.index, t) and ok
        self._prev_wake = tick.wake_ns
        return ok

    # ------------------------------------------------------------ trips
    def _fail(self, kind, message, tick, t) -> bool:
        self.trip(kind, message, tick, t)
        return False

    def trip(self, kind: str, message: str, tick: Optional[int] = None, t: Optional[float] = None) -> None:
        if tick is None:
            tick, t = self.tick, self.t
        info = TripInfo(kind, message, tick, t, time.time())
        if kind in LATCHING and not self.overpressure_latched:   # first or not: the latch survives the run
            self.overpressure_latched = True
            self._write_latch(info)
        if self.trip_info is None:
            self.trip_info = info
        elif len(self.later) < 20 and (not self.later or self.later[-1]["kind"] != kind):
            self.later.append({"kind": kind, "message": message, "tick": tick, "time_s": t})

    def reset(self, pressures=None) -> bool:
        """Clear the trip; an over-pressure latch clears only once every pressure is below its limit."""
        if self.overpressure_latched and pressures is not None:
            if any(p > lim for p, lim in zip(pressures, self.limits)):
                return False
        elif self.overpressure_latched:
            return False
        self.trip_info = None
        self.overpressure_latched = False
        self._same = [0] * len(self._same)
        self._out = [0] * len(self._out)
        self._misses = 0
        self._fast = [0] * len(self._fast)
        self._off = [0] * len(self._off)
        self._apart = [0] * len(self._apart)
        self._dead = [0] * len(self._dead)
        return True

    # ------------------------------------------------------------ latch file
    def _write_latch(self, info: TripInfo) -> None:
        if self.latch_file is None:
            return
        try:
            self.latch_file.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.latch_file.with_suffix(self.latch_file.suffix + ".tmp")
            with open(tmp, "w") as fh:
                json.dump(info.to_dict(), fh)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.latch_file)
        except OSError as exc:
            self.latch_problem = f"the latch file {self.latch_file} could not be written: {exc}"

    def check_latch(self, reset: bool = False) -> Optional[dict]:
        """Refuse to start while an over-pressure latch from an earlier run is set (unless ``reset``)."""
        if self.latch_file is None or not self.latch_file.exists():
            return None
        try:
            info = json.loads(self.latch_file.read_text())
        except (OSError, ValueError):
            info = {"message": "unreadable latch file"}
        if reset:
            self.latch_file.unlink(missing_ok=True)
            return info
        raise LatchError(f"safety latch set by an earlier run ({self.latch_file}): {info.get('message')}; "
                         f"inspect the rig, then start again with --reset-latch")
