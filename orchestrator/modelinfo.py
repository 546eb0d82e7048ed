"""What the master knows of an FMU before it loads its binary: its model description."""
from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Dict, Optional, Tuple

_CHOICES = re.compile(r"\(((?:\s*\w+\s*=\s*-?\d+\s*,?)+)\)\s*$")


@dataclass(frozen=True)
class VarInfo:
    name: str
    value_reference: int
    type: str
    causality: str
    variability: str
    unit: Optional[str]
    start: object
    min: Optional[float]
    max: Optional[float]
    description: str
    choices: Tuple[Tuple[str, int], ...] = ()

    def bound_text(self) -> str:
        lo = "-inf" if self.min is None else f"{self.min:g}"
        hi = "inf" if self.max is None else f"{self.max:g}"
        return f"[{lo}, {hi}]" + (f" {self.unit}" if self.unit and self.unit != "1" else "")


@dataclass
class ModelInfo:
    path: Path
    model_name: str
    model_identifier: str
    guid: str
    fmi_version: str
    variables: Dict[str, VarInfo] = field(default_factory=dict)
    default_step: Optional[float] = None

    def value_reference(self, name: str) -> int:
        return self.variables[name].value_reference

    def names(self, causality: Optional[str] = None):
        return [n for n, v in self.variables.items() if causality in (None, v.causality)]


def _num(x):
    if x is None:
        return None
    try:
        return float(x)
    except (TypeError, ValueError):
        return None


def describe_md_error(exc: Exception) -> str:
    """fmpy's reading errors, said for people (an IndexError means a dangling variable index)."""
    if isinstance(exc, IndexError):
        return ("its modelDescription.xml refers (in ModelStructure) to a variable index that does not exist: "
                "a ScalarVariable is missing; rebuild the FMU or restore the variable")
    return f"{type(exc).__name__}: {exc}" if not str(exc) else str(exc)


def file_key(path: Path) -> Optional[tuple]:
    """(path, digest of the content) of an FMU file (or of an unzipped FMU's model description): what
    caches of its contents are keyed by, exact whatever the file system's timestamps; None if it
    cannot be read."""
    try:
        data = (path / "modelDescription.xml" if path.is_dir() else path).read_bytes()
    except OSError:
        return None
    return str(path.resolve()), hashlib.blake2b(data, digest_size=16).digest()


_CACHE: Dict[tuple, ModelInfo] = {}  # file_key -> info: a sweep or a fit loads a scenario per point


def read_model_info(path, key: Optional[tuple] = None) -> ModelInfo:
    """Read an FMU's modelDescription.xml (raises ValueError naming the file when it is not an FMU).

    Read once per file content (``file_key``): a sweep or a fit loads a scenario per point.  Each
    call returns its own ``ModelInfo`` (the variables themselves are immutable).  ``key``: the
    file's ``file_key``, if the caller has just read it.
    """
    path = Path(path)
    key = key or file_key(path)
    info = _CACHE.get(key) if key else None
    if info is None:
        info = _read_model_info(path)
        if key:
            if len(_CACHE) > 64:
                _CACHE.clear()
            _CACHE[key] = info
    return replace(info, path=path, variables=dict(info.variables))


def _read_model_info(path: Path) -> ModelInfo:
    from fmpy import read_model_description

    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:
        raise ValueError(f"{path} is not a readable FMU: {describe_md_error(exc)}") from None
    if md.coSimulation is None:
        raise ValueError(f"{path} has no Co-Simulation interface (only FMI 2.0 Co-Simulation FMUs are supported)")
    info = ModelInfo(path, md.modelName, md.coSimulation.modelIdentifier, md.guid, md.fmiVersion,
                     default_step=_num(getattr(md.defaultExperiment, "stepSize", None))
                     if md.defaultExperiment else None)
    for v in md.modelVariables:
        desc = v.description or ""
        choices = ()
        m = _CHOICES.search(desc)
        if m and v.type == "Integer":
            pairs = [p.split("=") for p in m.group(1).split(",") if "=" in p]
            choices = tuple((a.strip(), int(b)) for a, b in pairs)
        start = v.start
        if start is not None:
            if v.type == "Real":
                start = float(start)
            elif v.type in ("Integer", "Enumeration"):
                start = int(start)
            elif v.type == "Boolean":
                start = start in (True, "true", "1", 1)
        info.variables[v.name] = VarInfo(
            v.name, v.valueReference, v.type, v.causality, v.variability,
            getattr(v, "unit", None) or (v.declaredType.unit if getattr(v, "declaredType", None) else None),
            start, _num(v.min), _num(v.max), desc, choices)
    return info
