"""The DAQ backend interface and the ``[hil]`` section of a scenario.

A backend owns the clock and the I/O of one rig::

    open()          create the tasks/channels, start the clock (first tick one period later)
    wait(tick)      block until the next tick; fills ``tick`` (index, lateness, skipped ticks)
    read(volts)     the voltages of every AI channel sampled at that tick (:func:`ai_channels`:
                    the sensors' ``channel`` in ``[hil.sensors]`` order, then their ``channel2``)
    write(duties, watchdog)   the valve duty cycles (0..1, ``[hil.valves]`` order) and the
                    level of the watchdog line
    safe_state()    every valve off (normally closed: the actuators vent to vacuum); never raises
    close()         release everything; never raises, may be called twice

``[hil]`` (every key optional unless marked; numbers are SI, strings may carry
units: ``"5 psi"``, ``"20 ms"``, ``"100 Hz"``, ``"1.5 V"``, ``"200 us"``)::

    [hil]
    controller = "controller"        # runs in the HIL master against the DAQ
    plant = "pneumatics"             # the component the rig replaces (required)
    twin = "worm_dynamics"           # optional digital twin, fed by the measured pressures

    [hil.daq]
    product = "PCI-6229"             # used to check the counter count (2 on a 6229)
    timing = "hw_single_point"       # or "software" (on-demand I/O paced by the host)
    do_sample_clock = ""             # e.g. "/Dev1/ai/SampleClock": digital PWM lines hardware-timed
    session_prefix = "worm_hil"      # task names = gRPC session names: <prefix>_ai, <prefix>_ctr0, ...
    grpc_address = ""                # host:port of an NI gRPC Device Server (or --grpc)
    tls_ca = ""                      # PEM file of the CA that signed the server's certificate: TLS
    tls_server_name = ""             # the name in that certificate, when it differs from the host
    insecure = false                 # allow a non-loopback gRPC server without TLS (refused otherwise)
    read_timeout = "0.5 s"

    [hil.sensors.rear]               # one table per sensor, in the order they are read
    reads = "pneumatics.p_rear_meas" # required: the plant output this sensor measures
    channel = "Dev1/ai0"             # required
    terminal = "RSE"                 # RSE, NRSE, DIFF, PSEUDO_DIFF, DEFAULT
    input_range = [0.0, 5.0]         # V, the AI range to request
    supply = "5 V"                   # sensor supply (Honeywell ASDX: 5 V or 3.3 V)
    p_min = "0 psi"                  # pressure at out_min * supply
    p_max = "5 psi"                  # pressure at out_max * supply
    out_min = 0.10                   # ASDX analog: 10 % .. 90 % of supply over the range
    out_max = 0.90
    band = ["0.25 V", "4.75 V"]      # plausible readings; default 5 % of supply outside the span
    channel2 = "Dev1/ai3"            # optional: a second sensor of the same part on the same chamber,
                                     # read every tick with the same calibration, terminal, input_range
                                     # and band; its own channel (differs from every other channel)
    valve = "rear"                   # the [hil.valves] table that fills and vents this chamber
                                     # (default: the valve of the same name; "" = none): sensor_unresponsive

    [hil.valves.rear]
    drives = "pneumatics.duty_rear"  # required: the plant input this valve drives
    kind = "counter"                 # counter-output PWM, or "digital" (PWM on a DO line)
    channel = "Dev1/ctr0"            # counter: Dev1/ctrN; digital: Dev1/portX/lineY
    terminal = ""                    # counter output terminal, e.g. "/Dev1/PFI12" (default: the counter's)
    frequency = "100 Hz"
    min_duty = 1e-4                  # counter: shortest pulse as a duty (below it: minimum pulse = closed)
    update = "period"                # counter: rewrite the pulse spec once per PWM period, or "tick"

    [hil.safety]
    p_limit = { rear = "2 psi", central = "4 psi", front = "2 psi" }   # required for every sensor
    stale_ticks = 50                 # identical readings in a row that count as a stale sensor
    band_ticks = 2                   # out-of-band readings in a row before a trip
    max_consecutive_misses = 5       # ticks in a row that were skipped or overran
    max_gap = "20 ms"                # longest allowed time between two ticks
    hold_after_trip = "0.2 s"        # keep reading (valves off) after a trip, then stop
    watchdog_line = ""               # DO line toggled every tick (external hardware watchdog)
    watchdog_timeout = "50 ms"       # emulated rigs: the relay drops the valves after this
    latch_file = "../results/x.json" # over-pressure latch that survives the run (relative to the
                                     # scenario file; default results/hil_latch_<scenario>.json in the
                                     # current folder; "" = not persisted; reset: --reset-latch)
    model_tolerance = "0.5 psi"      # sensor against the pressure model driven by the valve outputs
    model_ticks = 50                 # ... ticks in a row beyond it: sensor_implausible
    max_rate = "100 psi/s"           # faster reading changes than the plant can make: sensor_rate
    rate_ticks = 2                   # ... ticks in a row
    model_warmup = "0.05 s"          # no model/rate checks in the first ticks
    writer_timeout = "2 s"           # log writer without a heartbeat this long: log_writer trip
    disagree_tolerance = "0.5 psi"   # a sensor's two channels (channel2) further apart than this ...
    disagree_ticks = 20              # ... ticks in a row: sensor_disagree
    fill_time = "50 ms"              # model-free: a valve open >= fill_duty of the last fill_time
    fill_duty = 0.8                  # must have raised its chamber's reading by fill_rise,
    fill_rise = "0.03 psi"
    vent_time = "0.2 s"              # a valve off for the whole last vent_time must have lowered a reading
    vent_above = "0.2 psi"           # that started above vent_above by vent_fall ...
    vent_fall = "0.1 psi"
    response_ticks = 10              # ... else, ticks in a row: sensor_unresponsive

    [hil.timing]
    spin = "200 us"                  # busy-wait the last part of each period
    realtime_priority = 80           # SCHED_FIFO priority; 0 = do not ask
    lock_memory = true               # mlockall(MCL_CURRENT | MCL_FUTURE)
    freeze_gc = true                 # gc.freeze() + gc.disable() during the loop
    cpu = -1                         # pin the loop to this CPU (-1: no pinning)
    warmup = "0.1 s"                 # late ticks in the first 0.1 s are counted, not tripped on
                                     # (NI's RealTime.NumOfWarmupIters, which is set to match)
    clock = "wall"                   # "lockstep" (emulated rig or its gRPC test server only):
                                     # one rig step per tick, no wall time: deterministic on any load

    [hil.emulated]
    components = ["pneumatics", "worm_dynamics"]   # rig side (default: all but controller)
    adc_noise = "0.3 mV"             # rms noise of the emulated ADC
    adc_bits = 16
    cpu = -1

Every error names the scenario file, the line where known and the key.
"""
from __future__ import annotations

import difflib
import math
import re
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from fmus.common.vartable import PSI

from ..errors import CosimError, ScenarioError
from ..units import to_si

BACKENDS = ("emulated", "nidaqmx")
TIMINGS = ("hw_single_point", "software")
VALVE_KINDS = ("counter", "digital")
TERMINALS = ("DEFAULT", "RSE", "NRSE", "DIFF", "PSEUDO_DIFF")
UPDATES = ("period", "tick")
CLOCKS = ("wall", "lockstep")
# counters per product, for the "three valves on two counters" check
PRODUCT_COUNTERS = {"PCI-6229": 2, "PCIe-6259": 2, "PCI-6221": 2, "USB-6229": 2, "PCIe-6321": 4, "PCIe-6363": 4}
_EXTRA_UNITS = {"V": (1.0, "V"), "mV": (1e-3, "V"), "us": (1e-6, "s"), "kHz": (1e3, "Hz"),
                "psi/s": (PSI, "Pa/s"), "Pa/s": (1.0, "Pa/s"), "kPa/s": (1e3, "Pa/s")}


class DaqError(CosimError):
    """The DAQ (or its driver, or the gRPC link to it) reported an error."""


@dataclass
class Tick:
    """Filled in place by :meth:`DaqBackend.wait` (no allocation per tick)."""

    index: int = -1          # deadline index since the clock started (time = t0 + index * h)
    late_ns: int = 0         # wake-up time minus the deadline that was due (before any skip)
    skipped: int = 0         # deadlines passed without being served before this one
    daq_late: bool = False   # the driver itself reported a late read/missed sample clock
    wake_ns: int = 0         # time.monotonic_ns() at wake-up
    deadline_ns: int = 0     # the deadline served


# ------------------------------------------------------------------ config
@dataclass
class SensorConfig:
    name: str
    reads: Tuple[str, str]
    channel: str
    terminal: str = "RSE"
    input_range: Tuple[float, float] = (0.0, 5.0)
    supply: float = 5.0
    p_min: float = 0.0
    p_max: float = 5.0 * PSI
    out_min: float = 0.10
    out_max: float = 0.90
    band: Tuple[float, float] = (0.25, 4.75)
    channel2: str = ""       # a second AI channel on the same chamber (same part and calibration), or ""
    valve: str = ""          # the valve that fills and vents the chamber it reads, or ""

    @property
    def slope(self) -> float:
        """Pa per V."""
        return (self.p_max - self.p_min) / ((self.out_max - self.out_min) * self.supply)

    def to_pressure(self, v: float) -> float:
        return self.p_min + (v - self.out_min * self.supply) * self.slope

    def to_volts(self, p: float) -> float:
        return self.out_min * self.supply + (p - self.p_min) / self.slope


@dataclass
class ValveConfig:
    name: str
    drives: Tuple[str, str]
    kind: str
    channel: str
    frequency: float = 100.0
    terminal: str = ""
    min_duty: float = 1e-4
    update: str = "period"
    command: Optional[Tuple[str, str]] = None   # the controller output that feeds ``drives``


@dataclass
class SafetyConfig:
    p_limit: Dict[str, float] = field(default_factory=dict)
    stale_ticks: int = 50
    band_ticks: int = 2
    max_consecutive_misses: int = 5
    max_gap: float = 0.02
    hold_after_trip: float = 0.2
    watchdog_line: str = ""
    watchdog_timeout: float = 0.05
    latch_file: str = ""
    model_tolerance: float = 0.5 * PSI
    model_ticks: int = 50
    max_rate: float = 100 * PSI
    rate_ticks: int = 2
    model_warmup: float = 0.05
    writer_timeout: float = 2.0
    disagree_tolerance: float = 0.5 * PSI
    disagree_ticks: int = 20
    fill_time: float = 0.05
    fill_duty: float = 0.8
    fill_rise: float = 0.03 * PSI
    vent_time: float = 0.2
    vent_above: float = 0.2 * PSI
    vent_fall: float = 0.1 * PSI
    response_ticks: int = 10


@dataclass
class TimingConfig:
    spin: float = 200e-6
    realtime_priority: int = 80
    lock_memory: bool = True
    freeze_gc: bool = True
    cpu: int = -1
    warmup: float = 0.1
    clock: str = "wall"

    @property
    def lockstep(self) -> bool:
        return self.clock == "lockstep"


@dataclass
class DaqConfig:
    product: str = "PCI-6229"
    timing: str = "hw_single_point"
    do_sample_clock: str = ""
    session_prefix: str = "worm_hil"
    grpc_address: str = ""
    read_timeout: float = 0.5
    tls_ca: str = ""
    tls_server_name: str = ""
    insecure: bool = False


@dataclass
class EmulatedConfig:
    components: List[str] = field(default_factory=list)
    adc_noise: float = 0.3e-3
    adc_bits: int = 16
    cpu: int = -1


@dataclass
class HilConfig:
    path: Optional[Path]
    controller: str
    plant: str
    twin: Optional[str]
    period: float
    daq: DaqConfig
    sensors: List[SensorConfig]
    valves: List[ValveConfig]
    safety: SafetyConfig
    timing: TimingConfig
    emulated: EmulatedConfig

    @property
    def rate(self) -> float:
        return 1.0 / self.period

    def sensor(self, name: str) -> SensorConfig:
        return next(s for s in self.sensors if s.name == name)

    @property
    def channels(self) -> List["AiChannel"]:
        return ai_channels(self.sensors)

    def to_dict(self) -> dict:
        from dataclasses import asdict

        d = asdict(self)
        d["path"] = str(self.path) if self.path else None
        return d


@dataclass(frozen=True)
class AiChannel:
    """One analog input read every tick."""

    sensor: int       # index of its sensor in [hil.sensors]
    second: bool      # the sensor's channel2
    name: str         # the sensor's name
    channel: str      # the physical channel, e.g. "Dev1/ai3"


def ai_channels(sensors) -> List[AiChannel]:
    """Every AI channel, in the order of the volts arrays of every backend: each sensor's ``channel`` in
    ``[hil.sensors]`` order, then the ``channel2`` of the sensors that have one, in the same order."""
    out = [AiChannel(i, False, s.name, s.channel) for i, s in enumerate(sensors)]
    out += [AiChannel(i, True, s.name, s.channel2) for i, s in enumerate(sensors) if s.channel2]
    return out


def channel_index(sensors, name: str, channel: int = 1) -> int:
    """Index into the volts arrays of sensor ``name``'s channel 1 (``channel``) or 2 (``channel2``)."""
    for j, c in enumerate(ai_channels(sensors)):
        if c.name == name and c.second == (channel == 2):
            return j
    raise KeyError((name, channel))


# ------------------------------------------------------------------ parsing
def _close(word, options) -> str:
    m = difflib.get_close_matches(str(word), list(options), n=3, cutoff=0.5)
    return f" (did you mean {', '.join(repr(x) for x in m)}?)" if m else ""


class _Ctx:
    """Error reporting for one scenario file: names the file, the line and the key."""

    def __init__(self, path: Optional[Path], text: str, overrides: Optional[Dict[str, object]] = None):
        from ..scenario import _Lines

        self.path = path
        self.lines = _Lines(text) if text else None
        self.overrides = dict(overrides or {})   # "timing.clock" -> value: given by --set hil.timing.clock=...

    def _flag(self, table: str, key: Optional[str]) -> Optional[str]:
        """The ``--set hil.KEY=VALUE`` that gave ``[table] key`` (a key under it, or a table above it)."""
        full = f"{table}.{key}" if key else table
        rel = full[len("hil."):] if full.startswith("hil.") else ("" if full == "hil" else None)
        if not rel:
            return None
        for k, v in self.overrides.items():
            if k == rel or k.startswith(rel + ".") or rel.startswith(k + "."):
                return f"--set hil.{k}={v}"
        return None

    def line(self, table: str, key: Optional[str] = None) -> Optional[int]:
        if self.lines is None:
            return None
        return self.lines.find(table, key) or (self.lines.find(table) if key else None)

    def error(self, table: str, key: Optional[str], message: str) -> ScenarioError:
        where = f"[{table}] {key}" if key else f"[{table}]"
        flag = self._flag(table, key)
        if flag is not None:   # the value came from the command line: blame the flag, not the file's line
            return ScenarioError(f"{where}: {message}", flag)
        return ScenarioError(f"{where}: {message}", self.path, self.line(table, key))

    def keys(self, table: str, raw: dict, known: Sequence[str]) -> None:
        if not isinstance(raw, dict):
            raise self.error(table, None, "must be a table")
        for k in raw:
            if k not in known:
                raise self.error(table, k, f"unknown key{_close(k, known)}; known keys: {', '.join(known)}")

    def quantity(self, table, raw, key, default, unit, positive=False, allow_zero=True):
        if key not in raw:
            return default
        value = raw[key]
        try:
            v, u = _to_si(value)
        except ValueError as exc:
            raise self.error(table, key, str(exc)) from None
        if isinstance(v, bool):
            raise self.error(table, key, f"expected a number in {unit}, got {value!r}")
        if u is not None and unit is not None and u != unit:
            raise self.error(table, key, f"{value!r} is in {u}, expected {unit}")
        v = float(v)
        if not math.isfinite(v):
            raise self.error(table, key, f"{value!r} is not finite")
        if positive and (v < 0 or (v == 0 and not allow_zero)):
            raise self.error(table, key, f"{value!r} must be {'>= 0' if allow_zero else '> 0'}")
        return v

    def integer(self, table, raw, key, default, lo=None, hi=None):
        if key not in raw:
            return default
        v = raw[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(table, key, f"expected an integer, got {v!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise self.error(table, key, f"{v} is outside [{lo}, {hi}]")
        return v

    def string(self, table, raw, key, default, choices=None):
        if key not in raw:
            return default
        v = raw[key]
        if not isinstance(v, str):
            raise self.error(table, key, f"expected a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.error(table, key, f"{v!r} is not one of {', '.join(choices)}{_close(v, choices)}")
        return v

    def boolean(self, table, raw, key, default):
        if key not in raw:
            return default
        v = raw[key]
        if not isinstance(v, bool):
            raise self.error(table, key, f"expected true or false, got {v!r}")
        return v


def _to_si(value):
    if isinstance(value, str):
        m = re.match(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(\S.*?)?\s*$", value)
        if m and m.group(2) in _EXTRA_UNITS:
            f, u = _EXTRA_UNITS[m.group(2)]
            return float(m.group(1)) * f, u
    return to_si(value)


_AI = re.compile(r"^[A-Za-z][\w\-]*/ai\d+$")
_CTR = re.compile(r"^[A-Za-z][\w\-]*/ctr\d+$")
_LINE = re.compile(r"^[A-Za-z][\w\-]*/port\d+/line\d+$")


def apply_hil_overrides(raw: dict, overrides: Dict[str, object]) -> dict:
    """``{"safety.max_gap": "0.5 s", "sensors.rear.channel": "Dev1/ai3"}`` applied to a ``[hil]`` dict."""
    import copy

    raw = copy.deepcopy(raw)
    for key, value in (overrides or {}).items():
        parts = key.split(".")
        d = raw
        for i, p in enumerate(parts[:-1]):
            d = d.setdefault(p, {})
            if not isinstance(d, dict):
                raise ScenarioError(f"--set hil.{key}={value}: hil.{'.'.join(parts[:i + 1])} is not a table")
        d[parts[-1]] = value
    return raw


def parse_hil(scenario, overrides: Optional[Dict[str, object]] = None) -> HilConfig:
    """Check the ``[hil]`` section of a loaded scenario against its components and connections."""
    path = scenario.path
    text = Path(path).read_text() if path and Path(path).is_file() else ""
    ctx = _Ctx(path, text, overrides)
    raw = apply_hil_overrides(dict(scenario.hil or {}), overrides or {})
    if not raw:
        raise ScenarioError("no [hil] section: `worm-cosim hil` needs [hil] with plant, [hil.sensors.*] and "
                            "[hil.valves.*] (see scenarios/hil_gait.toml)", path)
    ctx.keys("hil", raw, ("controller", "plant", "twin", "rate", "daq", "sensors", "valves", "safety",
                          "timing", "emulated"))
    comps = scenario.components
    controller = ctx.string("hil", raw, "controller", "controller")
    if controller not in comps:
        raise ctx.error("hil", "controller", f"no component {controller!r}{_close(controller, comps)}")
    if "plant" not in raw:
        raise ctx.error("hil", None, "plant = \"<component>\" is required: the component the rig stands for")
    plant = ctx.string("hil", raw, "plant", None)
    if plant not in comps:
        raise ctx.error("hil", "plant", f"no component {plant!r}{_close(plant, comps)}")
    twin = ctx.string("hil", raw, "twin", "") or None
    if twin is not None and twin not in comps:
        raise ctx.error("hil", "twin", f"no component {twin!r}{_close(twin, comps)}")
    if len({controller, plant, twin or controller}) != (3 if twin else 2):
        raise ctx.error("hil", None, "controller, plant and twin must be different components")

    period = scenario.step_size
    if "rate" in raw:
        rate = ctx.quantity("hil", raw, "rate", None, "Hz", positive=True, allow_zero=False)
        if abs(rate * period - 1.0) > 1e-9:
            raise ctx.error("hil", "rate", f"{rate:g} Hz does not match simulation.step_size = {period:g} s")

    # ---------------------------------------------------------------- daq
    d = raw.get("daq", {})
    ctx.keys("hil.daq", d, ("product", "timing", "do_sample_clock", "session_prefix", "grpc_address",
                            "read_timeout", "tls_ca", "tls_server_name", "insecure"))
    daq = DaqConfig(
        product=ctx.string("hil.daq", d, "product", "PCI-6229"),
        timing=ctx.string("hil.daq", d, "timing", "hw_single_point", TIMINGS),
        do_sample_clock=ctx.string("hil.daq", d, "do_sample_clock", ""),
        session_prefix=ctx.string("hil.daq", d, "session_prefix", "worm_hil"),
        grpc_address=ctx.string("hil.daq", d, "grpc_address", ""),
        read_timeout=ctx.quantity("hil.daq", d, "read_timeout", 0.5, "s", positive=True, allow_zero=False),
        tls_ca=ctx.string("hil.daq", d, "tls_ca", ""),
        tls_server_name=ctx.string("hil.daq", d, "tls_server_name", ""),
        insecure=ctx.boolean("hil.daq", d, "insecure", False),
    )
    if daq.tls_ca and path and not Path(daq.tls_ca).is_absolute():
        daq.tls_ca = str((Path(path).parent / daq.tls_ca).resolve())
    if not re.match(r"^[A-Za-z_][\w\-]*$", daq.session_prefix):
        raise ctx.error("hil.daq", "session_prefix", f"{daq.session_prefix!r}: letters, digits, _ and - only")

    # ------------------------------------------------------------ emulated (rig side components)
    e = raw.get("emulated", {})
    ctx.keys("hil.emulated", e, ("components", "adc_noise", "adc_bits", "cpu"))
    rig_comps = e.get("components", [n for n in comps if n != controller])
    if not isinstance(rig_comps, list) or not all(isinstance(c, str) for c in rig_comps):
        raise ctx.error("hil.emulated", "components", "expected a list of component names")
    for c in rig_comps:
        if c not in comps:
            raise ctx.error("hil.emulated", "components", f"no component {c!r}{_close(c, comps)}")
        if c == controller:
            raise ctx.error("hil.emulated", "components", "the controller runs in the HIL master, not in the rig")
    if plant not in rig_comps:
        raise ctx.error("hil.emulated", "components", f"must include the plant {plant!r}")
    emulated = EmulatedConfig(
        components=list(rig_comps),
        adc_noise=ctx.quantity("hil.emulated", e, "adc_noise", 0.3e-3, "V", positive=True),
        adc_bits=ctx.integer("hil.emulated", e, "adc_bits", 16, 8, 24),
        cpu=ctx.integer("hil.emulated", e, "cpu", -1, -1, 1023),
    )

    def split(table, key, ref, want_causality):
        if not isinstance(ref, str) or "." not in ref:
            raise ctx.error(table, key, f"{ref!r} must be \"component.variable\"")
        c, v = ref.split(".", 1)
        if c not in rig_comps:
            raise ctx.error(table, key, f"{ref!r}: {c!r} is not a rig-side component "
                                        f"({', '.join(rig_comps)}){_close(c, rig_comps)}")
        info = comps[c].info
        if v not in info.variables:
            raise ctx.error(table, key, f"{ref!r}: {c} has no variable {v!r}{_close(v, info.variables)}")
        var = info.variables[v]
        if var.causality != want_causality or var.type != "Real":
            raise ctx.error(table, key, f"{ref!r} is a {var.type} {var.causality}; expected a Real {want_causality}"
                                        f"{_close(v, info.names(want_causality))}")
        return c, v

    # ------------------------------------------------------------- sensors
    sensors_raw = raw.get("sensors", {})
    if not isinstance(sensors_raw, dict) or not sensors_raw:
        raise ctx.error("hil", "sensors", "at least one [hil.sensors.NAME] table is required")
    sensors: List[SensorConfig] = []
    known_s = ("reads", "channel", "terminal", "input_range", "supply", "p_min", "p_max", "out_min", "out_max",
               "band", "channel2", "valve")
    for name, s in sensors_raw.items():
        t = f"hil.sensors.{name}"
        ctx.keys(t, s, known_s)
        for req in ("reads", "channel"):
            if req not in s:
                raise ctx.error(t, None, f"{req} is required")
        reads = split(t, "reads", s["reads"], "output")
        channel = ctx.string(t, s, "channel", None)
        if not _AI.match(channel):
            raise ctx.error(t, "channel", f"{channel!r} is not an analog input like \"Dev1/ai0\"")
        supply = ctx.quantity(t, s, "supply", 5.0, "V", positive=True, allow_zero=False)
        p_min = ctx.quantity(t, s, "p_min", 0.0, "Pa")
        p_max = ctx.quantity(t, s, "p_max", 5.0 * PSI, "Pa")
        if not p_max > p_min:
            raise ctx.error(t, "p_max", f"{p_max:g} Pa must be above p_min = {p_min:g} Pa")
        out_min = ctx.quantity(t, s, "out_min", 0.10, "1")
        out_max = ctx.quantity(t, s, "out_max", 0.90, "1")
        if not 0.0 <= out_min < out_max <= 1.0:
            raise ctx.error(t, "out_max", f"need 0 <= out_min < out_max <= 1 (fractions of the supply), "
                                          f"got {out_min:g}, {out_max:g}")
        rng = s.get("input_range", [0.0, supply])
        band_default = [max(0.0, (out_min - 0.05) * supply), min(supply, (out_max + 0.05) * supply)]
        band = s.get("band", band_default)
        pair = {}
        for key, val in (("input_range", rng), ("band", band)):
            if not isinstance(val, list) or len(val) != 2:
                raise ctx.error(t, key, f"expected [low, high] in V, got {val!r}")
            try:
                lo, hi = (float(_to_si(x)[0]) for x in val)
            except (ValueError, TypeError) as exc:
                raise ctx.error(t, key, str(exc)) from None
            if not lo < hi:
                raise ctx.error(t, key, f"low {lo:g} V must be below high {hi:g} V")
            pair[key] = (lo, hi)
        (rlo, rhi), (blo, bhi) = pair["input_range"], pair["band"]
        if blo < rlo or bhi > rhi:
            raise ctx.error(t, "band", f"[{blo:g}, {bhi:g}] V must lie inside input_range [{rlo:g}, {rhi:g}] V")
        span = (out_min * supply, out_max * supply)
        if blo > span[0] or bhi < span[1]:
            raise ctx.error(t, "band", f"[{blo:g}, {bhi:g}] V must contain the sensor's output span "
                                       f"[{span[0]:g}, {span[1]:g}] V")
        channel2 = ctx.string(t, s, "channel2", "")
        if channel2 and not _AI.match(channel2):
            raise ctx.error(t, "channel2", f"{channel2!r} is not an analog input like \"Dev1/ai3\"")
        sensors.append(SensorConfig(name, reads, channel, ctx.string(t, s, "terminal", "RSE", TERMINALS),
                                    (rlo, rhi), supply, p_min, p_max, out_min, out_max, (blo, bhi), channel2,
                                    ctx.string(t, s, "valve", None)))
    _unique(ctx, "hil.sensors", [(s.name, "channel", s.channel) for s in sensors]
            + [(s.name, "channel2", s.channel2) for s in sensors if s.channel2])

    # -------------------------------------------------------------- valves
    valves_raw = raw.get("valves", {})
    if not isinstance(valves_raw, dict) or not valves_raw:
        raise ctx.error("hil", "valves", "at least one [hil.valves.NAME] table is required")
    valves: List[ValveConfig] = []
    known_v = ("drives", "kind", "channel", "terminal", "frequency", "min_duty", "update")
    for name, v in valves_raw.items():
        t = f"hil.valves.{name}"
        ctx.keys(t, v, known_v)
        for req in ("drives", "channel"):
            if req not in v:
                raise ctx.error(t, None, f"{req} is required")
        drives = split(t, "drives", v["drives"], "input")
        kind = ctx.string(t, v, "kind", "counter", VALVE_KINDS)
        channel = ctx.string(t, v, "channel", None)
        if kind == "counter" and not _CTR.match(channel):
            raise ctx.error(t, "channel", f"{channel!r} is not a counter like \"Dev1/ctr0\" (kind = \"counter\")")
        if kind == "digital" and not _LINE.match(channel):
            raise ctx.error(t, "channel", f"{channel!r} is not a digital line like \"Dev1/port0/line0\" "
                                          f"(kind = \"digital\")")
        freq = ctx.quantity(t, v, "frequency", 100.0, "Hz", positive=True, allow_zero=False)
        if kind == "digital":
            n = 1.0 / (freq * period)
            if n < 2 - 1e-9:
                raise ctx.error(t, "frequency", f"{freq:g} Hz: a digital PWM line is updated once per tick "
                                                f"({1 / period:g} Hz), so the PWM period must be >= 2 ticks")
            if abs(n - round(n)) > 1e-6:
                raise ctx.error(t, "frequency", f"{freq:g} Hz: the PWM period must be a whole number of ticks "
                                                f"({1 / period:g} Hz / {freq:g} Hz = {n:g})")
        min_duty = ctx.quantity(t, v, "min_duty", 1e-4, "1", positive=True)
        if not min_duty < 0.5:
            raise ctx.error(t, "min_duty", f"{min_duty:g} must be below 0.5")
        # the controller output that feeds this plant input
        src = [c for c in scenario.connections if (c.dst, c.dst_var) == drives]
        if not src or src[0].src != controller:
            raise ctx.error(t, "drives", f"{v['drives']!r} must be connected from an output of the controller "
                                         f"{controller!r} in [[connections]]")
        valves.append(ValveConfig(name, drives, kind, channel, freq, ctx.string(t, v, "terminal", ""), min_duty,
                                  ctx.string(t, v, "update", "period", UPDATES), (src[0].src, src[0].src_var)))
    _unique(ctx, "hil.valves", [(x.name, "channel", x.channel) for x in valves])
    vnames = [x.name for x in valves]
    for s in sensors:   # the valve that fills and vents the chamber each sensor reads
        if s.valve is None:
            s.valve = s.name if s.name in vnames else ""
        elif s.valve and s.valve not in vnames:
            raise ctx.error(f"hil.sensors.{s.name}", "valve", f"{s.valve!r} is not a valve ({', '.join(vnames)})"
                                                             f"{_close(s.valve, vnames)}; \"\" for none")
    n_ctr = sum(x.kind == "counter" for x in valves)
    have = PRODUCT_COUNTERS.get(daq.product)
    if have is not None and n_ctr > have:
        raise ctx.error("hil.valves", None, f"{n_ctr} valves use counters, but the {daq.product} has {have} "
                                            f"(ctr0..ctr{have - 1}); drive the others with kind = \"digital\" "
                                            f"(PWM on a DO line, see docs/hil.md)")

    # -------------------------------------------------------------- safety
    sf = raw.get("safety", {})
    ctx.keys("hil.safety", sf, ("p_limit", "stale_ticks", "band_ticks", "max_consecutive_misses", "max_gap",
                                "hold_after_trip", "watchdog_line", "watchdog_timeout", "latch_file",
                                "model_tolerance", "model_ticks", "max_rate", "rate_ticks", "model_warmup",
                                "writer_timeout", "disagree_tolerance", "disagree_ticks", "fill_time", "fill_duty",
                                "fill_rise", "vent_time", "vent_above", "vent_fall", "response_ticks"))
    limits = {}
    lim_raw = sf.get("p_limit", {})
    if not isinstance(lim_raw, dict):
        raise ctx.error("hil.safety", "p_limit", "expected a table { sensor = \"<pressure>\" }")
    names = [s.name for s in sensors]
    for k, val in lim_raw.items():
        if k not in names:
            raise ctx.error("hil.safety", "p_limit", f"{k!r} is not a sensor ({', '.join(names)}){_close(k, names)}")
        lim = ctx.quantity("hil.safety", lim_raw, k, None, "Pa")
        sc = next(s for s in sensors if s.name == k)
        if not sc.p_min < lim < sc.p_max:
            raise ctx.error("hil.safety", "p_limit", f"{k} = {lim:g} Pa must lie inside the sensor's range "
                                                     f"({sc.p_min:g} .. {sc.p_max:g} Pa), or it could never trip")
        limits[k] = lim
    missing = [n for n in names if n not in limits]
    if missing:
        raise ctx.error("hil.safety", "p_limit", f"no limit for sensor {', '.join(missing)}: every sensor needs "
                                                 f"one (e.g. p_limit = {{ {missing[0]} = \"2.5 psi\" }}); "
                                                 f"the HIL master does not start without")
    safety = SafetyConfig(
        p_limit=limits,
        stale_ticks=ctx.integer("hil.safety", sf, "stale_ticks", 50, 2),
        band_ticks=ctx.integer("hil.safety", sf, "band_ticks", 2, 1),
        max_consecutive_misses=ctx.integer("hil.safety", sf, "max_consecutive_misses", 5, 1),
        max_gap=ctx.quantity("hil.safety", sf, "max_gap", 0.02, "s", positive=True, allow_zero=False),
        hold_after_trip=ctx.quantity("hil.safety", sf, "hold_after_trip", 0.2, "s", positive=True),
        watchdog_line=ctx.string("hil.safety", sf, "watchdog_line", ""),
        watchdog_timeout=ctx.quantity("hil.safety", sf, "watchdog_timeout", 0.05, "s", positive=True,
                                      allow_zero=False),
        latch_file=ctx.string("hil.safety", sf, "latch_file", None),
        model_tolerance=ctx.quantity("hil.safety", sf, "model_tolerance", 0.5 * PSI, "Pa",
                                     positive=True, allow_zero=False),
        model_ticks=ctx.integer("hil.safety", sf, "model_ticks", 50, 1),
        max_rate=ctx.quantity("hil.safety", sf, "max_rate", 100 * PSI, "Pa/s", positive=True,
                              allow_zero=False),
        rate_ticks=ctx.integer("hil.safety", sf, "rate_ticks", 2, 1),
        model_warmup=ctx.quantity("hil.safety", sf, "model_warmup", 0.05, "s", positive=True),
        writer_timeout=ctx.quantity("hil.safety", sf, "writer_timeout", 2.0, "s", positive=True,
                                    allow_zero=False),
        disagree_tolerance=ctx.quantity("hil.safety", sf, "disagree_tolerance", 0.5 * PSI, "Pa",
                                        positive=True, allow_zero=False),
        disagree_ticks=ctx.integer("hil.safety", sf, "disagree_ticks", 20, 1),
        fill_time=ctx.quantity("hil.safety", sf, "fill_time", 0.05, "s", positive=True, allow_zero=False),
        fill_duty=ctx.quantity("hil.safety", sf, "fill_duty", 0.8, "1", positive=True, allow_zero=False),
        fill_rise=ctx.quantity("hil.safety", sf, "fill_rise", 0.03 * PSI, "Pa", positive=True,
                               allow_zero=False),
        vent_time=ctx.quantity("hil.safety", sf, "vent_time", 0.2, "s", positive=True, allow_zero=False),
        vent_above=ctx.quantity("hil.safety", sf, "vent_above", 0.2 * PSI, "Pa"),
        vent_fall=ctx.quantity("hil.safety", sf, "vent_fall", 0.1 * PSI, "Pa", positive=True,
                               allow_zero=False),
        response_ticks=ctx.integer("hil.safety", sf, "response_ticks", 10, 1),
    )
    if not safety.fill_duty <= 1.0:
        raise ctx.error("hil.safety", "fill_duty", f"{safety.fill_duty:g} must be a duty in (0, 1]")
    for key in ("fill_time", "vent_time"):
        if getattr(safety, key) < 2 * period:
            raise ctx.error("hil.safety", key, f"{getattr(safety, key):g} s must be at least two periods "
                                               f"({2 * period:g} s)")
    if safety.max_gap < 2 * period:
        raise ctx.error("hil.safety", "max_gap", f"{safety.max_gap:g} s must be at least two periods ({2 * period:g} s)")
    if safety.watchdog_line:
        if not _LINE.match(safety.watchdog_line):
            raise ctx.error("hil.safety", "watchdog_line", f"{safety.watchdog_line!r} is not a line like "
                                                           f"\"Dev1/port0/line7\"")
        if safety.watchdog_line in [x.channel for x in valves]:
            raise ctx.error("hil.safety", "watchdog_line", "is also a valve line")
    if safety.latch_file is None:      # persisted by default, next to the default results folder
        safety.latch_file = str(Path(f"results/hil_latch_{scenario.name}.json").resolve())
    elif safety.latch_file and path and not Path(safety.latch_file).is_absolute():
        safety.latch_file = str((Path(path).parent / safety.latch_file).resolve())

    # -------------------------------------------------------------- timing
    tm = raw.get("timing", {})
    ctx.keys("hil.timing", tm, ("spin", "realtime_priority", "lock_memory", "freeze_gc", "cpu", "warmup", "clock"))
    timing = TimingConfig(
        spin=ctx.quantity("hil.timing", tm, "spin", 200e-6, "s", positive=True),
        realtime_priority=ctx.integer("hil.timing", tm, "realtime_priority", 80, 0, 99),
        lock_memory=ctx.boolean("hil.timing", tm, "lock_memory", True),
        freeze_gc=ctx.boolean("hil.timing", tm, "freeze_gc", True),
        cpu=ctx.integer("hil.timing", tm, "cpu", -1, -1, 1023),
        warmup=ctx.quantity("hil.timing", tm, "warmup", 0.1, "s", positive=True),
        clock=ctx.string("hil.timing", tm, "clock", "wall", CLOCKS),
    )
    if timing.spin >= period:
        raise ctx.error("hil.timing", "spin", f"{timing.spin:g} s must be shorter than the period {period:g} s")
    return HilConfig(path, controller, plant, twin, period, daq, sensors, valves, safety, timing, emulated)


def _unique(ctx, table, uses):
    """Every physical channel used once: ``uses`` = (table name, key, channel)."""
    seen = {}
    for name, key, ch in uses:
        if ch in seen:
            raise ctx.error(f"{table}.{name}", key, f"{ch!r} is also used by {table}.{seen[ch]}")
        seen[ch] = name


# ------------------------------------------------------------------ interface
class DaqBackend(ABC):
    """One rig behind one small interface; the backend owns the clock."""

    name = "abstract"

    def __init__(self, cfg: HilConfig):
        self.cfg = cfg
        self.n_sensors = len(cfg.sensors)
        self.n_channels = len(cfg.channels)   # AI channels read every tick (second channels included)
        self.n_valves = len(cfg.valves)
        self.log: List[str] = []          # what the backend wants said in summary.json
        self.truth_names: List[str] = []  # "component.variable" it can report besides the sensors

    @abstractmethod
    def open(self) -> None:
        """Create tasks and channels, put every output in its safe state, start the clock."""

    @abstractmethod
    def wait(self, tick: Tick) -> None:
        """Block until the next tick and fill ``tick``."""

    @abstractmethod
    def read(self, volts) -> None:
        """Fill ``volts`` (one float per AI channel, :func:`ai_channels` order) with the readings of this tick."""

    @abstractmethod
    def write(self, duties, watchdog: bool) -> None:
        """Apply the duty cycles (one per valve, 0..1) and the watchdog level."""

    @abstractmethod
    def safe_state(self) -> List[str]:
        """Every valve off. Never raises; returns the problems met on the way (empty: all off)."""

    @abstractmethod
    def close(self) -> None:
        """Release everything. Never raises; may be called twice."""

    def outputs(self, out) -> None:
        """What the DAQ was last told to put on each valve (``[hil.valves]`` order): a counter's duty while
        its task runs, 0 once it is stopped; a digital line's level (0 or 1)."""
        for i in range(self.n_valves):
            out[i] = float("nan")

    def read_truth(self, out) -> None:
        """Values of ``truth_names`` (only backends that know the plant's true state)."""

    def info(self) -> dict:
        return {"backend": self.name, "log": list(self.log)}


class SoftPwm:
    """PWM on a digital line, one decision per tick; the duty is latched at each period start.

    The on-time of a period is ``round(duty * N + carry)`` ticks out of ``N`` and the rounding
    residue is carried to the next period, so the mean duty is exact over time even though
    one period only resolves 1/N.
    """

    __slots__ = ("n", "phase", "on", "carry")

    def __init__(self, frequency: float, period: float):
        self.n = max(2, int(round(1.0 / (frequency * period))))
        self.phase = 0
        self.on = 0
        self.carry = 0.0

    def level(self, duty: float, advance: int = 1) -> bool:
        """The line level for this tick; ``advance`` = ticks since the last call (skips)."""
        ph = self.phase + advance - 1
        new_period = ph == 0
        if ph >= self.n:   # skipped ticks crossed a period boundary: the grid stays, the new period latches
            ph %= self.n
            new_period = True
        if new_period:
            d = 0.0 if duty != duty else (0.0 if duty < 0.0 else (1.0 if duty > 1.0 else duty))
            x = d * self.n + self.carry
            on = int(x + 0.5)
            on = 0 if on < 0 else (self.n if on > self.n else on)
            self.carry = x - on
            if self.carry > 1.0 or self.carry < -1.0:
                self.carry = 0.0
            self.on = on
        self.phase = ph + 1 if ph + 1 < self.n else 0
        return ph < self.on

    def reset(self) -> None:
        self.phase, self.on, self.carry = 0, 0, 0.0


def make_backend(name: str, cfg: HilConfig, **kw) -> DaqBackend:
    if name == "emulated":
        from .emulated import EmulatedDaq

        return EmulatedDaq(cfg, **kw)
    if name == "nidaqmx":
        from .nidaq import NidaqmxDaq

        return NidaqmxDaq(cfg, **kw)
    raise CosimError(f"unknown DAQ backend {name!r}; the backends are {', '.join(BACKENDS)}")
