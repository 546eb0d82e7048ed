"""Scenario files (TOML): what to connect, how to step it, what to record.

The format, every section and key: docs/scenarios.md (tests/test_scenario_docs.py keeps it in step
with this parser).

::

    [simulation]
    name = "fig4a"
    step_size = 1e-3            # s
    stop_time = 60.0            # s
    algorithm = "gauss-seidel"  # or "jacobi"
    order = ["controller", "worm_dynamics"]   # optional; derived from the connections otherwise

    [components.controller]
    fmu = "controller"          # a built FMU by name (build/fmus/controller.fmu) or a path to an .fmu
    [components.controller.parameters]
    mode = "feedforward"        # Integer modes may be named
    phi = "0.4 pi rad"          # numbers are SI; strings "<number> <unit>" are converted once, here

    [[connections]]
    from = "controller.f_a"
    to = "worm_dynamics.f_a"

    [record]
    signals = ["worm_dynamics.x1", "worm_dynamics.*"]   # default: every output
    interval = 1e-3                                     # s, default: every step

    [analysis]
    kind = "fig4a"              # post-processing in orchestrator/analysis/

Loading checks everything it can before any FMU runs: every connection joins
an existing output to an existing input of the same type and unit, every
parameter exists, is settable and lies within its bounds.  Errors name the
file, the line, the component and the closest matches.
"""
from __future__ import annotations

import copy
import difflib
import math
import os
import re
try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Tuple

from .errors import CosimError, ScenarioError
from .modelinfo import ModelInfo, file_key, read_model_info
from .units import to_si

ALGORITHMS = ("gauss-seidel", "jacobi")
EXECUTIONS = ("binary", "in-process")  # in-process: pythonfmu FMUs' Python class called directly
_SECTIONS = ("extends", "simulation", "components", "connections", "record", "analysis", "sweep", "hil",
             "optimize", "fit")  # [optimize], [fit]: read by orchestrator/optimize.py, fit.py
# every key the parser reads, per table (docs/scenarios.md documents each; tests/test_scenario_docs.py checks)
SIMULATION_KEYS = ("name", "description", "start_time", "stop_time", "step_size", "algorithm", "order", "execution")
COMPONENT_KEYS = ("fmu", "parameters")
CONNECTION_KEYS = ("from", "to", "unit")
RECORD_KEYS = ("signals", "interval")


def _merge_into(base: dict, child: dict) -> dict:
    """Deep merge for ``extends`` of two tables this caller owns (fresh copies, sharing nothing):
    tables merge key by key, everything else is replaced; ``base`` is updated."""
    for k, v in child.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _merge_into(base[k], v)
        else:
            base[k] = v
    return base


def _read_text(path: Path) -> str:
    """The scenario's text; an FMU, a binary or a non-UTF-8 file is refused with the line of the bad byte."""
    try:
        data = path.read_bytes()
    except IsADirectoryError:
        raise ScenarioError("is a folder, not a scenario file (give a .toml file)", path) from None
    if data[:2] == b"PK":
        what = "an FMU" if path.suffix == ".fmu" else "a zip archive"
        raise ScenarioError(f"is {what}, not a scenario file; give a .toml scenario and name the FMU in it "
                            f"([components.NAME] fmu = \"{path.name}\", see docs/scenarios.md)", path)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise ScenarioError(f"not UTF-8 text (byte 0x{data[exc.start]:02x}); save the file as UTF-8", path,
                            line) from None


_PARSED: Dict[str, dict] = {}  # TOML text -> parsed tables: a sweep or a fit loads its scenario once per point


def _parse_toml(text: str) -> dict:
    raw = _PARSED.get(text)
    if raw is None:
        raw = tomllib.loads(text)
        if len(_PARSED) > 32:
            _PARSED.clear()
        _PARSED[text] = raw
    return copy.deepcopy(raw)


def _read_toml(path: Path, seen=()) -> Tuple[dict, str]:
    text = _read_text(path)
    try:
        raw = _parse_toml(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise ScenarioError(f"not valid TOML: {exc}", path, int(m.group(1)) if m else None) from None
    if "extends" in raw:
        if not isinstance(raw["extends"], str):
            raise ScenarioError(f"extends = {raw['extends']!r} must be the path of another scenario file "
                                f"(a string)", path, _Lines(text).find("", "extends"))
        base_path = (path.parent / str(raw["extends"])).resolve()
        if base_path in seen:
            raise ScenarioError(f"extends loops back to {base_path}", path)
        if not base_path.is_file():
            raise ScenarioError(f"extends = {raw['extends']!r}: no such file {base_path}", path,
                                _Lines(text).find("", "extends"))
        base, _ = _read_toml(base_path, seen + (base_path,))
        child = {k: v for k, v in raw.items() if k != "extends"}
        # an [analysis] of another kind replaces the base's (its keys belong to the base's kind)
        if isinstance(child.get("analysis"), dict) and isinstance(base.get("analysis"), dict) and \
                child["analysis"].get("kind", "timeseries") != base["analysis"].get("kind", "timeseries"):
            base = {k: v for k, v in base.items() if k != "analysis"}
        raw = _merge_into(base, child)  # both fresh copies (_parse_toml)
    return raw, text


FMU_DIR_ENV = "WORM_FMU_DIR"


def default_fmu_dir() -> Path:
    """``$WORM_FMU_DIR`` (a folder that must exist), else ``build/fmus`` (of the current folder)."""
    given = os.environ.get(FMU_DIR_ENV)
    if given:
        if not os.path.isdir(given):
            raise CosimError(f"{FMU_DIR_ENV}={given}: " + ("no such folder" if not os.path.exists(given) else
                             "not a folder") + f" (where FMU names are looked up); build the FMUs there with "
                             f"`worm-cosim build --out {given}`, or unset {FMU_DIR_ENV} for build/fmus")
        return Path(given)
    return Path("build") / "fmus"


def fmu_dirs(fmu_dir=None) -> List[Path]:
    """Where FMU names are looked up after the scenario's own folder: ``fmu_dir`` (``--fmu-dir``) if
    given, else ``$WORM_FMU_DIR``, else ``build/fmus``: one folder, never a fallback to another (a
    user who names a folder runs that folder's FMUs or gets an error naming it)."""
    return [Path(fmu_dir) if fmu_dir else default_fmu_dir()]


def _fmu_dir_origin(fmu_dir=None) -> str:
    """How the FMU folder was chosen, for error messages."""
    if fmu_dir:
        return f"--fmu-dir {fmu_dir}"
    if os.environ.get(FMU_DIR_ENV):
        return f"{FMU_DIR_ENV}={os.environ[FMU_DIR_ENV]}"
    return ""


MAX_STEPS = 10 ** 9  # about three hours at a few microseconds per step: anything above is a typo


@dataclass
class Connection:
    src: str
    src_var: str
    dst: str
    dst_var: str
    line: Optional[int] = None
    unit: Optional[str] = None  # the connection's own unit statement (for FMUs that declare none)

    def __str__(self):
        return f"{self.src}.{self.src_var} -> {self.dst}.{self.dst_var}"


@dataclass
class ComponentSpec:
    name: str
    fmu: Path
    parameters: Dict[str, object]
    info: ModelInfo
    line: Optional[int] = None


@dataclass
class Scenario:
    path: Optional[Path]
    name: str
    description: str
    start_time: float
    stop_time: float
    step_size: float
    algorithm: str
    order: List[str]
    components: Dict[str, ComponentSpec]
    connections: List[Connection]
    record: List[Tuple[str, str]]
    record_interval: float
    analysis: Dict[str, object] = field(default_factory=dict)
    sweep: Dict[str, object] = field(default_factory=dict)
    hil: Dict[str, object] = field(default_factory=dict)
    raw: Dict[str, object] = field(default_factory=dict)
    execution: str = "binary"
    warnings: List[str] = field(default_factory=list)  # e.g. a connection to a side that declares no unit
    overrides: Dict[str, object] = field(default_factory=dict)  # the changes to the file (--set), as given

    @property
    def n_steps(self) -> int:
        return int(round((self.stop_time - self.start_time) / self.step_size))


def extends_chain(path) -> List[Tuple[Path, str]]:
    """``(file, text)`` of a scenario file and of the files it extends, nearest first (``extends``
    followed as :func:`_read_toml` follows it); the chain ends at a file that cannot be read or parsed
    (that error is :func:`load_scenario`'s to give) or that loops back."""
    chain: List[Tuple[Path, str]] = []
    p, seen = Path(path), set()
    while p.resolve() not in seen:
        seen.add(p.resolve())
        try:
            text = _read_text(p)
            raw = _parse_toml(text)
        except (ScenarioError, OSError, tomllib.TOMLDecodeError):
            break
        chain.append((p, text))
        if not isinstance(raw.get("extends"), str):
            break
        p = (p.resolve().parent / raw["extends"]).resolve()
    return chain


def find_line(path, table: str, key: Optional[str] = None) -> Tuple[object, Optional[int]]:
    """``(file, line)`` of ``[table] key`` for an error in a scenario loaded from ``path``: the nearest
    file of its ``extends`` chain that sets the key (its value is the one merged in), else the nearest
    that opens the table; ``(path, None)`` when none does (or ``path`` is None)."""
    if path is None:
        return None, None
    found = [(p, _Lines(text)) for p, text in extends_chain(path)]
    if key is not None:
        for p, lines in found:
            line = lines.find(table, key)
            if line:
                return p, line
    for p, lines in found:
        line = lines.find(table)
        if line:
            return p, line
    return path, None


# ---------------------------------------------------------------- line finding
class _Lines:
    """Finds the line of a table or key in the TOML text, for error messages."""

    _HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?")

    def __init__(self, text: str):
        self.entries = []  # (line, table, array_index, key)
        table, counts, idx = "", {}, None
        for no, raw in enumerate(text.splitlines(), start=1):
            line = raw.split("#", 1)[0] if '"' not in raw.split("#", 1)[0] else raw
            m = self._HEADER.match(line)
            if m:
                table = m.group(2).replace(" ", "")
                idx = None
                if m.group(1) == "[[":
                    counts[table] = counts.get(table, -1) + 1
                    idx = counts[table]
                self.entries.append((no, table, idx, None))
                continue
            km = re.match(r"^\s*(\"[^\"]*\"|[A-Za-z0-9_.\-\"]+)\s*=", line)  # a quoted key may hold "a,b"
            if km:
                key = km.group(1).strip('"')
                self.entries.append((no, table, idx, key))

    def find(self, table: str, key: Optional[str] = None, index: Optional[int] = None) -> Optional[int]:
        for no, t, idx, k in self.entries:
            if t == table and k == key and (index is None or idx == index):
                return no
        # dotted keys under a parent table, e.g. components.x.parameters.p inside [components.x]
        if key is not None:
            for no, t, idx, k in self.entries:
                if k and f"{t}.{k}" == f"{table}.{key}":
                    return no
        return None


def _a(word: str) -> str:
    return ("an " if word[:1] in "aeiou" else "a ") + word


def _close(word: str, options) -> str:
    matches = difflib.get_close_matches(word, list(options), n=3, cutoff=0.5)
    return f" (did you mean {', '.join(repr(m) for m in matches)}?)" if matches else ""


def parse_value(text: str):
    """A value given on the command line: a number, true/false, or a string (unit or mode name)."""
    t = text.strip()
    if t.lower() in ("true", "false"):
        return t.lower() == "true"
    try:
        return int(t)
    except ValueError:
        pass
    try:
        return float(t)
    except ValueError:
        return t


def apply_overrides(raw: dict, overrides: Mapping[str, object]) -> dict:
    """Apply ``component.parameter = value`` (or ``simulation.key = value``) overrides to raw TOML data."""
    return _apply_overrides_into(copy.deepcopy(raw), overrides)


def _apply_overrides_into(raw: dict, overrides: Mapping[str, object]) -> dict:
    """``apply_overrides`` on raw data this caller owns: ``raw`` is updated."""
    for key, value in overrides.items():
        if "." not in key:
            raise ScenarioError(f"override {key!r} must be COMPONENT.NAME=VALUE or simulation.KEY=VALUE")
        head, name = key.split(".", 1)
        if head == "simulation":
            sim = raw.setdefault("simulation", {})
            if not isinstance(sim, dict):
                raise ScenarioError(f"override {key!r}: the scenario's simulation is not a table")
            sim[name] = value
            continue
        comps = raw.get("components", {})
        if not isinstance(comps, dict) or head not in comps:
            names = list(comps) if isinstance(comps, dict) else []
            raise ScenarioError(f"--set {key}={value}: no component {head!r}{_close(head, names)}; the scenario's "
                                f"components: {', '.join(names) or 'none'} (or simulation.KEY)")
        if not isinstance(comps[head], dict) or not isinstance(comps[head].setdefault("parameters", {}), dict):
            raise ScenarioError(f"override {key!r}: components.{head} is not a table with parameters")
        comps[head]["parameters"][name] = value
    return raw


def _resolve_fmu(value, base: Path, dirs: List[Path], path, line, comp, origin: str = "") -> Path:
    """An FMU by path (relative to the scenario's folder, then to the current folder) or by name
    (``NAME.fmu`` in the scenario's folder, then in each of ``dirs``).  ``origin``: how ``dirs`` was
    chosen (``--fmu-dir X``, ``WORM_FMU_DIR=X``; empty for the default build/fmus)."""
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError(f"component {comp!r}: fmu = {value!r} must be a name (\"controller\") or the "
                            f"path of an .fmu file", path, line)
    p = Path(value)
    if p.suffix == ".fmu":
        candidates = [p] if p.is_absolute() else [base / p, p]
    else:
        candidates = [base / f"{value}.fmu"] + [d / f"{value}.fmu" for d in dirs]
    candidates = list(dict.fromkeys(c.resolve() if c.exists() else c for c in candidates))
    for c in candidates:
        if c.is_file():
            return c.resolve()
    segments = re.fullmatch(r"worm_dynamics_n(\d+)", Path(str(value)).stem)
    how = f"`worm-cosim build --segments {segments.group(1)} worm_dynamics`" if segments else "`worm-cosim build`"
    looked = f"looked for {', '.join(str(c) for c in candidates)}"
    if origin and p.suffix != ".fmu":
        folder = origin.split("=", 1)[1] if origin.startswith(FMU_DIR_ENV) else origin.split(" ", 1)[1]
        raise ScenarioError(
            f"component {comp!r}: FMU {value!r} not found in the folder given by {origin} ({looked}; names are "
            f"looked up only there, not in build/fmus); build it there with {how} and --out {folder}, "
            f"choose another folder, or give the path to an .fmu", path, line)
    raise ScenarioError(
        f"component {comp!r}: FMU {value!r} not found ({looked}); "
        f"build the FMUs with {how}, set WORM_FMU_DIR or --fmu-dir, or give the path to an .fmu",
        path, line)


_ZIP_NAMES: Dict[tuple, List[str]] = {}  # file_key(FMU) -> the names in its archive


def _check_binary(info: ModelInfo, comp, path, line, key=None, warnings: Optional[List[str]] = None) -> None:
    """The FMU holds a binary for this platform under its modelIdentifier (else fmpy fails obscurely later)."""
    import platform
    import sys
    import zipfile

    if not (sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")):
        return
    want = f"binaries/linux64/{info.model_identifier}.so"
    key = key or file_key(info.path)
    names = _ZIP_NAMES.get(key) if key else None
    if names is None:
        try:
            with zipfile.ZipFile(info.path) as z:
                names = z.namelist()
        except (OSError, zipfile.BadZipFile) as exc:
            raise ScenarioError(f"component {comp!r}: cannot open {info.path}: {exc}", path, line) from None
        if key:
            if len(_ZIP_NAMES) > 64:
                _ZIP_NAMES.clear()
            _ZIP_NAMES[key] = names
    _check_sources(info, names, comp, warnings)
    if want not in names:
        have = [n for n in names if n.startswith("binaries/linux64/") and n.endswith(".so")]
        found = f"it holds {', '.join(have)}, which does not match modelIdentifier " \
                f"{info.model_identifier!r}" if have else "it has no binaries/linux64/ folder"
        raise ScenarioError(f"component {comp!r}: {info.path.name} has no {want} ({found}); rebuild the FMU "
                            f"(`worm-cosim build`) or give an FMU with a Linux x86_64 binary", path, line)


_PACKAGE = re.compile(r"resources/(_worm_(\w+)_[0-9a-f]{10})/")
_CURRENT: Dict[str, Optional[str]] = {}  # model -> the package name this checkout's sources give it
STALE_PRINTED: set = set()  # the stale-FMU warnings already printed on stderr (``cmd_run`` skips them)


def current_package(model: str) -> Optional[str]:
    """The package name (``fmus.build.package_name``: the model and a digest of the sources it ships)
    a ``worm-cosim build`` of this checkout gives the FMU of ``model`` (``worm_dynamics_n5`` too), or
    None for a model this checkout does not build."""
    if model not in _CURRENT:
        from fmus import MODELS
        from fmus.build import package_name, sources

        seg = re.fullmatch(r"worm_dynamics_n(\d+)", model)
        name, segments = ("worm_dynamics", int(seg.group(1))) if seg else (model, 2)
        try:
            _CURRENT[model] = package_name(model, sources(name, segments)) if name in MODELS else None
        except (OSError, ValueError):
            _CURRENT[model] = None
    return _CURRENT[model]


def _check_sources(info: ModelInfo, names, comp, warnings: Optional[List[str]] = None) -> None:
    """One of this project's FMUs built from other model sources than this checkout's (e.g. build/fmus
    left from before a ``git pull``): a warning on stderr, once per FMU, and in the scenario's
    warnings (its results would not be those of this code: the batch engine, ``--in-process`` and the
    docs run the checkout's models).  FMUs this project did not build are not looked at."""
    import sys

    found = next((m for m in map(_PACKAGE.match, names) if m), None)
    if found is None:
        return
    shipped, model = found.group(1), found.group(2)
    current = current_package(model)
    if current is None or current == shipped:
        return
    msg = (f"component {comp!r}: {info.path} was built from other model sources than this checkout's "
           f"(it ships {shipped}, a build now gives {current}): its results are not this code's (the batch "
           f"engine and --in-process run this checkout's models); rebuild it with `worm-cosim build`")
    if msg not in STALE_PRINTED:
        STALE_PRINTED.add(msg)
        print(f"worm-cosim: warning: {msg}", file=sys.stderr)
    if warnings is not None:
        warnings.append(msg)


def _finite_time(value, where: str, unit_ok=("s",)):
    """A time given in a scenario: a finite number of seconds, or a string such as "10 ms"."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ValueError(f"{value!r} is not a time; write a number of seconds (1e-3) or a string such as \"1 ms\"")
    v, unit = to_si(value)
    if unit not in (None,) + tuple(unit_ok):
        raise ValueError(f"{value!r} is not a time")
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"{value!r} is not a finite time")
    return v


def load_scenario(source, overrides: Optional[Mapping[str, object]] = None,
                  fmu_dir: Optional[Path] = None) -> Scenario:
    """Read, check and resolve a scenario file (or a dict with the same content)."""
    if isinstance(source, Mapping):
        path, text, raw, base = None, "", copy.deepcopy(dict(source)), Path.cwd()
    else:
        path = Path(source)
        if not path.exists():
            raise ScenarioError(f"scenario file not found: {path}")
        raw, text = _read_toml(path.resolve())
        base = path.parent
    lines = _Lines(text)
    from_cli = dict(overrides or {})
    if overrides:
        raw = _apply_overrides_into(raw, overrides)  # raw is this call's own copy
    dirs = fmu_dirs(fmu_dir)

    def where(table, key):
        """(path, line) to blame for table.key: the --set option when the value came from there."""
        full = f"{table}.{key}"
        if full in from_cli:
            return f"--set {full}={from_cli[full]}", None
        return path, lines.find(table, key)
    for key in raw:
        if key not in _SECTIONS:
            raise ScenarioError(f"unknown section [{key}]{_close(key, _SECTIONS)}", path, lines.find(key))

    sim = raw.get("simulation", {})
    known_sim = SIMULATION_KEYS
    if not isinstance(sim, dict):
        raise ScenarioError("simulation must be a table: [simulation]", path, lines.find("", "simulation"))
    for key in sim:
        if key not in known_sim:
            raise ScenarioError(f"unknown key simulation.{key}{_close(key, known_sim)}", *where("simulation", key))

    def sim_float(key, default):
        value = sim.get(key, default)
        try:
            return _finite_time(value, f"simulation.{key}")
        except ValueError as exc:
            raise ScenarioError(f"simulation.{key}: {exc}", *where("simulation", key)) from None

    start = sim_float("start_time", 0.0)
    stop = sim_float("stop_time", 10.0)
    h = sim_float("step_size", 1e-3)
    if not h > 0:
        raise ScenarioError(f"simulation.step_size = {h} must be > 0 s", *where("simulation", "step_size"))
    if not stop > start:
        raise ScenarioError(f"simulation.stop_time = {stop} must be after start_time = {start}",
                            *where("simulation", "stop_time"))
    n = (stop - start) / h
    if not n <= MAX_STEPS:
        raise ScenarioError(f"(stop_time - start_time) / step_size = {n:.3g} steps is more than {MAX_STEPS:.0e}; "
                            f"check the units of stop_time and step_size (seconds)", *where("simulation", "stop_time"))
    # a step that does not divide the run would end past stop_time (or before it): refuse, up to rounding
    if abs(n - round(n)) > 1e-9 + 8 * n * 2.2e-16 or round(n) < 1:
        raise ScenarioError(f"(stop_time - start_time) = {stop - start:g} s is not a whole number of "
                            f"step_size = {h:g} s ({n:.9g} steps); choose a step that divides the run",
                            *where("simulation", "step_size" if "simulation.step_size" in from_cli else "stop_time"))
    for key in ("name", "description", "algorithm", "execution"):
        if key in sim and not isinstance(sim[key], str):
            raise ScenarioError(f"simulation.{key} = {sim[key]!r} must be a string", *where("simulation", key))
    algorithm = str(sim.get("algorithm", "gauss-seidel")).lower()
    if algorithm not in ALGORITHMS:
        raise ScenarioError(f"simulation.algorithm = {algorithm!r} is not one of {', '.join(ALGORITHMS)}"
                            f"{_close(algorithm, ALGORITHMS)}", *where("simulation", "algorithm"))

    execution = str(sim.get("execution", "binary"))
    if execution not in EXECUTIONS:
        raise ScenarioError(f"simulation.execution = {execution!r} is not one of {', '.join(EXECUTIONS)}"
                            f"{_close(execution, EXECUTIONS)}", *where("simulation", "execution"))

    # ------------------------------------------------------------ components
    warnings: List[str] = []  # e.g. an FMU built from other sources, a connection to a side with no unit
    comps_raw = raw.get("components", {})
    if not isinstance(comps_raw, dict) or not comps_raw:
        raise ScenarioError("no [components.NAME] tables", path)
    components: Dict[str, ComponentSpec] = {}
    for name, spec in comps_raw.items():
        table = f"components.{name}"
        cline = lines.find(table)
        if not isinstance(spec, dict) or "fmu" not in spec:
            raise ScenarioError(f"component {name!r} needs fmu = \"<name or path>\"", path, cline)
        for key in spec:
            if key not in COMPONENT_KEYS:
                raise ScenarioError(f"component {name!r}: unknown key {key!r}{_close(key, COMPONENT_KEYS)}",
                                    path, lines.find(table, key))
        fmu = _resolve_fmu(spec["fmu"], base, dirs, path, lines.find(table, "fmu") or cline, name,
                           _fmu_dir_origin(fmu_dir))
        key = file_key(fmu)  # read once for both
        try:
            info = read_model_info(fmu, key=key)
        except ValueError as exc:
            raise ScenarioError(f"component {name!r}: {exc}", path, cline) from None
        _check_binary(info, name, path, lines.find(table, "fmu") or cline, key=key, warnings=warnings)
        if not isinstance(spec.get("parameters", {}), dict):
            raise ScenarioError(f"component {name!r}: parameters must be a table "
                                f"([components.{name}.parameters])", path, lines.find(table, "parameters") or cline)
        params = {}
        for pname, value in spec.get("parameters", {}).items():
            ppath, pline = path, lines.find(f"{table}.parameters", pname) or cline
            if f"{name}.{pname}" in from_cli:  # the value came from the command line: blame it, not the file
                ppath, pline = f"--set {name}.{pname}={from_cli[f'{name}.{pname}']}", None
            params[pname] = _check_parameter(name, info, pname, value, ppath, pline)
        components[name] = ComponentSpec(name, fmu, params, info, cline)

    # ----------------------------------------------------------- connections
    connections = []
    conns_raw = raw.get("connections", [])
    if not isinstance(conns_raw, list):
        raise ScenarioError("connections must be a list of tables: [[connections]] from = ... to = ...", path,
                            lines.find("", "connections"))
    for i, c in enumerate(conns_raw):
        cl = lines.find("connections", "from", index=i) or lines.find("connections", index=i)
        if not isinstance(c, dict) or set(c) - set(CONNECTION_KEYS) or "from" not in c or "to" not in c:
            raise ScenarioError(f"connection {i + 1} needs from = \"comp.var\" and to = \"comp.var\" "
                                f"(and optionally unit = \"N\")", path, cl)
        (s, sv), (d, dv) = (_split(c["from"], components, path, cl), _split(c["to"], components, path, cl))
        conn = Connection(s, sv, d, dv, cl, c.get("unit"))
        _check_connection(conn, components, path, cl, warnings)
        connections.append(conn)
    seen = {}
    for c in connections:
        key = (c.dst, c.dst_var)
        if key in seen:
            raise ScenarioError(f"{c.dst}.{c.dst_var} is driven twice: by {seen[key]} and by {c}", path, c.line)
        seen[key] = str(c)

    order = _order(sim.get("order"), components, connections, *where("simulation", "order"))

    # ---------------------------------------------------------------- record
    rec = raw.get("record", {})
    if not isinstance(rec, dict):
        raise ScenarioError("record must be a table: [record]", path, lines.find("", "record"))
    for key in rec:
        if key not in RECORD_KEYS:
            raise ScenarioError(f"unknown key record.{key}{_close(key, RECORD_KEYS)}", path,
                                lines.find("record", key))
    signals = rec.get("signals", ["*"])
    if not isinstance(signals, list) or not signals:
        raise ScenarioError(f"record.signals = {signals!r} must be a non-empty list such as [\"*\"] or "
                            f"[\"worm_dynamics.x1\"]", path, lines.find("record", "signals"))
    record = []
    for sig in signals:
        record += _expand_signal(sig, components, path, lines.find("record", "signals"))
    record = list(dict.fromkeys(record))
    if not record:
        raise ScenarioError(f"record.signals = {signals!r} selects no signal (the components have no outputs); "
                            f"name inputs to record them", path, lines.find("record", "signals"))
    try:
        interval = _finite_time(rec.get("interval", h), "record.interval")
    except ValueError as exc:
        raise ScenarioError(f"record.interval: {exc}", path, lines.find("record", "interval")) from None
    ratio = interval / h
    if not ratio >= 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6 * max(1.0, ratio):
        raise ScenarioError(f"record.interval = {interval:g} s must be a whole multiple of step_size = {h:g} s",
                            path, lines.find("record", "interval"))
    analysis = raw.get("analysis", {})
    _check_analysis(analysis, path, lines)
    for key in ("sweep", "hil"):
        if not isinstance(raw.get(key, {}), dict):
            raise ScenarioError(f"{key} must be a table: [{key}]", path, lines.find("", key))

    return Scenario(path, str(sim.get("name", path.stem if path else "scenario")), str(sim.get("description", "")),
                    start, stop, h, algorithm, order, components, connections, record, float(interval),
                    dict(analysis), dict(raw.get("sweep", {})), dict(raw.get("hil", {})), raw,
                    execution, warnings, from_cli)


# [analysis] kind -> the keys that kind reads (orchestrator/analysis/*; tests/test_scenario_docs.py keeps
# this in step with the analysis modules)
ANALYSIS_KEYS = {
    "timeseries": (),
    "fig4a": ("target_speed_cm_s",),
    "experiment": ("settle_time_rear", "settle_time_central", "settle_time_front", "plot_window"),
}
# [analysis] keys every kind takes (orchestrator/__init__.py reads them)
ANALYSIS_COMMON = ("animate",)


def _check_analysis(analysis, path, lines) -> None:
    """The [analysis] table names a known kind and only the keys that kind reads, before anything runs."""
    if not isinstance(analysis, dict):
        raise ScenarioError("analysis must be a table: [analysis]", path, lines.find("", "analysis"))
    kind = analysis.get("kind", "timeseries")
    if kind not in ANALYSIS_KEYS:
        raise ScenarioError(f"analysis.kind = {kind!r} is not one of {', '.join(ANALYSIS_KEYS)}"
                            f"{_close(str(kind), ANALYSIS_KEYS)}", path, lines.find("analysis", "kind"))
    allowed = ("kind",) + ANALYSIS_COMMON + ANALYSIS_KEYS[kind]
    for key, value in analysis.items():
        if key not in allowed:
            raise ScenarioError(f"unknown key analysis.{key} for kind = {kind!r} (it reads "
                                f"{', '.join(allowed)}){_close(key, allowed)}", path, lines.find("analysis", key))
        if key == "animate" and not isinstance(value, bool):
            raise ScenarioError(f"analysis.animate = {value!r} must be true or false", path,
                                lines.find("analysis", key))
        if key == "plot_window":
            ok = (isinstance(value, list) and len(value) == 2 and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in value)
                and value[0] < value[1])
            if not ok:
                raise ScenarioError(f"analysis.plot_window = {value!r} must be [start, stop] in s, start < stop",
                                    path, lines.find("analysis", key))
        elif key not in ("kind", "animate"):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0:
                raise ScenarioError(f"analysis.{key} = {value!r} must be a finite number >= 0", path,
                                    lines.find("analysis", key))


INT32 = (-2 ** 31, 2 ** 31 - 1)  # fmi2Integer is a C int: larger values would wrap


def _check_parameter(comp, info: ModelInfo, pname, value, path, line):
    var = info.variables.get(pname)
    if var is None:
        raise ScenarioError(f"component {comp!r} ({info.path.name}) has no variable {pname!r}"
                            f"{_close(pname, info.variables)}", path, line)
    if var.causality not in ("parameter", "input"):
        raise ScenarioError(f"{comp}.{pname} is {_a(var.causality)}; only parameters and inputs can be set", path, line)
    if not isinstance(value, (bool, int, float, str)):
        raise ScenarioError(f"{comp}.{pname} = {value!r}: give a number, true/false, or a string such as "
                            f"\"1.2 psi\"", path, line)
    if var.type in ("Integer", "Enumeration") and isinstance(value, str) and var.choices:
        table = dict(var.choices)
        if value not in table:
            raise ScenarioError(f"{comp}.{pname} = {value!r} is not one of {', '.join(table)}"
                                f"{_close(value, table)}", path, line)
        value = table[value]
    elif var.type == "Boolean":
        if not isinstance(value, bool):
            raise ScenarioError(f"{comp}.{pname} is Boolean; write true or false", path, line)
    else:
        if isinstance(value, bool):
            raise ScenarioError(f"{comp}.{pname} is {var.type}" + (f" in {var.unit}" if var.unit else "")
                                + f"; got {str(value).lower()}", path, line)
        given = value
        try:
            value, unit = to_si(value)
        except ValueError as exc:
            raise ScenarioError(f"{comp}.{pname}: {exc}", path, line) from None
        if unit is not None and var.unit and unit != var.unit:
            raise ScenarioError(f"{comp}.{pname} = {given!r} is in {unit}, but the variable is in {var.unit}",
                                path, line)
        if not math.isfinite(value):
            raise ScenarioError(f"{comp}.{pname} = {given!r} is not a finite number; give a value in "
                                f"{var.bound_text()}", path, line)
        if var.type in ("Integer", "Enumeration"):
            if float(value) != int(value):
                names = f" or one of {', '.join(n for n, _ in var.choices)}" if var.choices else ""
                raise ScenarioError(f"{comp}.{pname} is Integer, got {given!r}; give a whole number{names}",
                                    path, line)
            value = int(value)
            if not INT32[0] <= value <= INT32[1]:
                raise ScenarioError(f"{comp}.{pname} = {value} does not fit an FMI Integer (32 bits, "
                                    f"{INT32[0]} .. {INT32[1]})", path, line)
        else:
            value = float(value)
    lo, hi = var.min, var.max
    if (lo is not None and value < lo) or (hi is not None and value > hi) or value != value:
        raise ScenarioError(f"{comp}.{pname} = {value!r} is outside its bounds {var.bound_text()}", path, line)
    return value


def _split(ref, components, path, line):
    if not isinstance(ref, str) or "." not in ref:
        raise ScenarioError(f"{ref!r} must be \"component.variable\"", path, line)
    comp, var = ref.split(".", 1)
    if comp not in components:
        raise ScenarioError(f"no component {comp!r} in {ref!r}{_close(comp, components)}", path, line)
    info = components[comp].info
    if var not in info.variables:
        raise ScenarioError(f"component {comp!r} ({info.path.name}) has no variable {var!r}"
                            f"{_close(var, info.variables)}", path, line)
    return comp, var


def _check_connection(c: Connection, components, path, line, warnings=None):
    s = components[c.src].info.variables[c.src_var]
    d = components[c.dst].info.variables[c.dst_var]
    if s.causality != "output":
        outs = components[c.src].info.names("output")
        raise ScenarioError(f"{c}: {c.src}.{c.src_var} is {_a(s.causality)}, not an output"
                            f"{_close(c.src_var, outs)}", path, line)
    if d.causality != "input":
        ins = components[c.dst].info.names("input")
        raise ScenarioError(f"{c}: {c.dst}.{c.dst_var} is {_a(d.causality)}, not an input"
                            f"{_close(c.dst_var, ins)}", path, line)
    if s.type != d.type:
        raise ScenarioError(f"{c}: type mismatch, {s.type} -> {d.type}", path, line)
    if c.unit is not None:
        if not isinstance(c.unit, str) or not c.unit:
            raise ScenarioError(f"{c}: unit = {c.unit!r} must be a unit string such as \"N\" or \"1\"", path, line)
        for side, var in ((f"{c.src}.{c.src_var}", s), (f"{c.dst}.{c.dst_var}", d)):
            if var.unit and var.unit != c.unit:
                raise ScenarioError(f"{c}: unit = {c.unit!r}, but {side} declares {var.unit!r}; the unit "
                                    f"statement only names the unit of a side that declares none", path, line)
    elif (s.unit or "") != (d.unit or ""):
        if s.unit and d.unit:
            raise ScenarioError(f"{c}: unit mismatch, {s.unit} -> {d.unit}; connect variables in the same unit",
                                path, line)
        missing = f"{c.src}.{c.src_var}" if not s.unit else f"{c.dst}.{c.dst_var}"
        if warnings is not None:
            warnings.append(f"{path or 'scenario'}:{line or '?'}: {c}: {missing} declares no unit; taken as "
                            f"{s.unit or d.unit} (write unit = \"{s.unit or d.unit}\" on the connection to say so)")
    if c.src == c.dst:
        raise ScenarioError(f"{c}: a component cannot feed itself", path, line)


def _order(declared, components, connections, path, line) -> List[str]:
    names = list(components)
    if declared is not None:
        if not isinstance(declared, list) or not all(isinstance(x, str) for x in declared):
            raise ScenarioError(f"simulation.order = {declared!r} must be a list of component names, e.g. "
                                f"{names!r}", path, line)
        if sorted(declared) != sorted(names):
            missing = set(names) - set(declared)
            extra = set(declared) - set(names)
            raise ScenarioError(f"simulation.order must list every component once (missing: "
                                f"{', '.join(sorted(missing)) or 'none'}; unknown: {', '.join(sorted(extra)) or 'none'})",
                                path, line)
        return list(declared)
    # Kahn's algorithm; where the connections form a loop, the component declared first goes first
    preds = {n: {c.src for c in connections if c.dst == n} for n in names}
    order = []
    while len(order) < len(names):
        ready = [n for n in names if n not in order and not (preds[n] - set(order))]
        order.append(ready[0] if ready else next(n for n in names if n not in order))
    return order


def _expand_signal(sig, components, path, line):
    if sig == "*":
        return [(c, v) for c, spec in components.items() for v in spec.info.names("output")]
    if not isinstance(sig, str) or "." not in sig:
        raise ScenarioError(f"record signal {sig!r} must be \"component.variable\", \"component.*\" or \"*\"",
                            path, line)
    comp, var = sig.split(".", 1)
    if comp not in components:
        raise ScenarioError(f"record signal {sig!r}: no component {comp!r}{_close(comp, components)}", path, line)
    info = components[comp].info
    if var == "*":
        return [(comp, v) for v in info.names("output")]
    if var not in info.variables:
        raise ScenarioError(f"record signal {sig!r}: {comp!r} ({info.path.name}) has no variable {var!r}"
                            f"{_close(var, info.variables)}", path, line)
    v = info.variables[var]
    if v.causality not in ("output", "input") or v.type not in ("Real", "Integer", "Boolean"):
        raise ScenarioError(f"record signal {sig!r} is {_a(v.causality)}; record outputs or inputs", path, line)
    return [(comp, var)]
