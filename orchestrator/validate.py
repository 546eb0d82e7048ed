"""``worm-cosim validate``: fmpy's validation, this project's stricter rules, and a load check.

The load check instantiates the FMU through its binary with the model description's GUID, initialises
it, reads every variable by its valueReference and takes one step (in a child process): a truncated
binary, a GUID from another build or a bogus valueReference fail here, not in a user's run.
"""
from __future__ import annotations

import zipfile
from pathlib import Path
from typing import List, Optional
from xml.etree import ElementTree

from .errors import CosimError


def project_rules(path: Path) -> List[str]:
    """Checks fmpy does not make: units everywhere, no execution tool, a linux64 binary, bounds typed."""
    problems = []
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            root = ElementTree.fromstring(z.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ElementTree.ParseError) as exc:
        return [f"cannot read the FMU: {exc}"]
    cs = root.find("CoSimulation")
    if cs is None:
        return ["no CoSimulation element (only FMI 2.0 Co-Simulation is supported)"]
    if cs.get("needsExecutionTool", "false") != "false":
        problems.append('CoSimulation needsExecutionTool is not "false"')
    ident = cs.get("modelIdentifier")
    if f"binaries/linux64/{ident}.so" not in names:
        problems.append(f"no binaries/linux64/{ident}.so")
    units = {u.get("name") for u in root.iter("Unit")}
    for sv in root.iter("ScalarVariable"):
        real = sv.find("Real")
        if real is not None:
            unit = real.get("unit")
            if not unit:
                problems.append(f"Real variable {sv.get('name')!r} has no unit")
            elif unit not in units:
                problems.append(f"variable {sv.get('name')!r}: unit {unit!r} is not in UnitDefinitions")
        if sv.get("causality") == "parameter" and not sv.get("variability"):
            problems.append(f"parameter {sv.get('name')!r} has no variability")
    return problems


def load_check(path: Path) -> List[str]:
    """Load the FMU through its binary as a host would: instantiate with the model description's GUID,
    initialise, read every variable by its valueReference, take one step, terminate.

    Runs in a child process, so that a binary that crashes is reported instead of ending the validation.
    """
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_load_child, args=(str(path), child), daemon=True)
    p.start()
    child.close()
    try:
        problems = parent.recv() if parent.poll(120) else ["loading the FMU took over 120 s"]
    except EOFError:
        problems = None
    p.join(5)
    if p.is_alive():
        p.kill()
        p.join()
    if problems is None:
        from .workerpool import exit_text

        how = exit_text(p.exitcode)
        problems = [f"cannot load the FMU's binary: it killed the process ({how}); the binary is damaged "
                    f"or not built for this machine"]
    return problems


def _load_child(path: str, conn) -> None:
    import faulthandler

    faulthandler.disable()  # a binary that kills this child is a finding, reported by the parent: no dump
    problems = []
    try:
        problems = _load(path)
    except BaseException as exc:  # noqa: BLE001 - everything is a finding here
        from .modelinfo import describe_md_error

        problems = [f"cannot load the FMU: {describe_md_error(exc).splitlines()[0]}"]
    conn.send(problems)
    conn.close()


def _load(path: str) -> List[str]:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(path, validate=False)
    if md.coSimulation is None:
        return []  # reported by project_rules
    log: List[str] = []

    def logger(component, instance, status, category, message):
        log.append(message.decode(errors="replace") if isinstance(message, bytes) else str(message))

    d = extract(path)
    try:
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName="validate")
    except Exception as exc:
        return [f"cannot load binaries/linux64/{md.coSimulation.modelIdentifier}.so: {exc}"]
    problems = []

    def call(what, fn, *a):
        try:
            return fn(*a)
        except Exception as exc:
            problems.append(f"{what} failed: {exc}" + (f" ({log[-1]})" if log else ""))
            raise

    try:
        call("fmi2Instantiate", lambda: fmu.instantiate(loggingOn=True, callbacks=_callbacks(logger)))
        call("fmi2SetupExperiment", lambda: fmu.setupExperiment(startTime=0.0))
        call("fmi2EnterInitializationMode", fmu.enterInitializationMode)
        call("fmi2ExitInitializationMode", fmu.exitInitializationMode)
        getters = {"Real": fmu.getReal, "Integer": fmu.getInteger, "Boolean": fmu.getBoolean,
                   "Enumeration": fmu.getInteger, "String": fmu.getString}
        for v in md.modelVariables:
            try:
                getters[v.type]([v.valueReference])
            except Exception as exc:
                problems.append(f"variable {v.name!r} (valueReference {v.valueReference}) cannot be read: "
                                f"{exc}" + (f" ({log[-1]})" if log else ""))
        step = (md.defaultExperiment.stepSize if md.defaultExperiment and md.defaultExperiment.stepSize
                else 1e-3)
        call("fmi2DoStep", lambda: fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=float(step)))
        fmu.terminate()
    except Exception:
        pass
    finally:
        try:
            fmu.freeInstance()
        except Exception:
            pass
    return problems


def _callbacks(logger):
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2CallbackAllocateMemoryTYPE, \
        fmi2CallbackFreeMemoryTYPE
    from fmpy import calloc, free

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    return cb


def fmi_version(path: Path) -> Optional[str]:
    """The ``fmiVersion`` of an FMU's model description; None when it cannot be read (reported later)."""
    try:
        with zipfile.ZipFile(path) as z:
            root = ElementTree.fromstring(z.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ElementTree.ParseError):
        return None
    return root.get("fmiVersion")


def refuse_other_versions(paths) -> None:
    """A CosimError naming the FMUs that are not FMI 2.0 (validate's checks are written for FMI 2.0)."""
    other = [(str(p), v) for p in paths if Path(p).is_file()
             for v in [fmi_version(Path(p))] if v is not None and not v.startswith("2.")]
    if not other:
        return
    versions = sorted({v for _, v in other})
    fmi3 = all(v.startswith("3.") for v in versions)
    one = len(other) == 1
    what = ("an FMI 3.0 FMU" if one else "FMI 3.0 FMUs") if fmi3 else ("not an FMI 2.0 FMU" if one else
                                                                      "not FMI 2.0 FMUs")
    raise CosimError(
        f"{', '.join(p for p, _ in other)} {'is' if one else 'are'} {what} (fmiVersion {', '.join(versions)}): "
        f"validate checks FMI 2.0 FMUs"
        + ("; see docs/fmi3.md for how the FMI 3.0 FMUs are checked (tests/test_fmi3.py)" if fmi3 else ""))


def find_fmu(arg: str, folder: Path, origin: str = "") -> Path:
    """An FMU given on validate's command line: a file, else a bare name (``controller`` or
    ``controller.fmu``) looked up in ``folder`` (``--fmu-dir``, ``$WORM_FMU_DIR`` or build/fmus, named by
    ``origin``); a CosimError naming where it looked otherwise."""
    p = Path(arg)
    if p.is_file():
        return p
    if p.is_dir():
        raise CosimError(f"{arg} is a folder: give FMU files or names (worm-cosim validate --fmu-dir {arg} checks "
                         f"the three FMUs in it)")
    candidates = [p]
    if p.parent == Path(".") and p.name:
        candidates.append(folder / (p.name if p.suffix == ".fmu" else f"{p.name}.fmu"))
    for c in candidates[1:]:
        if c.is_file():
            return c
    where = (f"names are looked up in the folder given by {origin}" if origin else
             f"names are looked up in {folder}, the default; --fmu-dir or WORM_FMU_DIR choose another folder")
    raise CosimError(f"FMU {arg!r} not found (looked for {', '.join(str(c) for c in candidates)}; {where}); "
                     "build the FMUs with `worm-cosim build" + (f" --out {folder}" if origin else "")
                     + "`, or give the path to an .fmu")


def validate(paths, load: bool = True) -> dict:
    """{path: [problems]} for every FMU given; a CosimError for an FMU that is not FMI 2.0."""
    from fmpy.validation import validate_fmu

    refuse_other_versions(paths)
    out = {}
    for p in paths:
        p = Path(p)
        if not p.is_file():
            out[str(p)] = [f"file not found (build the FMUs with `worm-cosim build`)"]
            continue
        from .modelinfo import describe_md_error

        try:
            problems = list(validate_fmu(str(p)))
        except Exception as exc:  # fmpy opens the archive before its own error handling
            problems = [f"not a valid FMU archive: {exc}"]
        problems = [describe_md_error(IndexError()) if pr.strip() == "list index out of range" else pr
                    for pr in problems]
        rules = project_rules(p)
        problems += rules
        if load and not any(r.startswith(("cannot read", "no CoSimulation", "no binaries/")) for r in rules):
            problems += load_check(p)
        out[str(p)] = problems
    return out
