"""Plots drawn by forked processes, so that matplotlib's start-up is off the critical path.

Importing ``matplotlib.pyplot`` takes about 0.4 s, and a process's first figure also loads its
fonts, the mathtext parser and the PNG writer; none of that needs the results.  ``start()``
forks workers at the beginning of a run or a sweep (before any FMU is loaded) that do all of it
on the other CPUs while the simulation runs, then wait on a pipe.  ``draw(workers, module,
functions, *args)`` sends the arguments (the recorded arrays, the scenario, the summary) through
the pipes and returns ``[module.f(*args) for f in functions]``, the functions shared out among
the workers (with more than two CPUs, an analysis with two figures draws them in two processes
at once): the same
functions on the same values, the same PNG files byte for byte (tests/test_plotworker.py).

The workers only make the plots earlier, never different or missing: whenever a worker cannot
give its functions' values (no ``os.fork`` on this platform, a single CPU, other threads running
in this process (a fork copies their locks), the worker died, its reply cannot be read, or a
function raised there), those functions run in this process instead, as they did before the
workers existed, with their errors and tracebacks.

Only a process's first plotting run gets workers (``worm-cosim run`` and ``sweep`` have one): a
worker starts matplotlib from nothing, which pays only while it overlaps a run, whereas a process
that runs scenario after scenario (the paper job, a test session, a script) imports matplotlib once
and then plots warm.  So after the first, and once matplotlib is imported here, plots are drawn
in-process.  ``WORM_PLOT_WORKER=0`` turns the workers off, ``WORM_PLOT_WORKER=1`` starts them for
every run.

A worker ignores SIGINT (Ctrl-C reaches the whole process group; the parent decides), resets
SIGTERM to its default, asks the kernel to SIGTERM it when the parent dies, and exits when its
pipe closes (the parent died, or no plot is wanted after all).  The parent reaps every worker
(``close``): no zombie, no orphan.  Their pipe ends are closed in any process forked later (a
sweep's workers), so that only the parent holds them.
"""
from __future__ import annotations

import atexit
import importlib
import io
import os
import pickle
import signal
import sys
import threading
from typing import List, Optional, Sequence

_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}
_LIVE: List["PlotWorker"] = []  # the workers this process started and has not closed
_spent = False  # this process has started workers once: its later plots are drawn in-process


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def platform_unavailable() -> str:
    """'' when this platform can run a plot worker at all (fork, two CPUs), else why not."""
    if not (hasattr(os, "fork") and sys.platform.startswith("linux")):
        return "no fork on this platform"
    if _cpus() < 2:
        return "one CPU"
    return ""


def unavailable() -> str:
    """'' when a plot worker can be started here, else why not."""
    setting = os.environ.get("WORM_PLOT_WORKER", "").strip().lower()
    if setting in ("0", "no", "off", "false"):
        return "WORM_PLOT_WORKER=0"
    if setting not in ("1", "yes", "on", "true"):  # the default: a process's first plots only
        if _spent:
            return "this process has plotted before (it plots in-process from then on)"
        if "matplotlib.pyplot" in sys.modules:
            return "matplotlib is imported here already"
    platform = platform_unavailable()
    if platform:
        return platform
    if threading.current_thread() is not threading.main_thread() or threading.active_count() > 1:
        return "other threads are running"
    return ""


def start(modules: Sequence[str] = (), count: int = 1) -> Optional[List["PlotWorker"]]:
    """Up to ``count`` workers that have imported pyplot and ``modules`` by the time they are asked,
    leaving one CPU to the simulation (so one worker on two CPUs: on the shared 2-CPU machine of
    bench/bench_startup.py a second one slowed the run's stepping more than it drew faster); None if
    ``unavailable()`` (the caller then plots in its own process)."""
    if unavailable():
        return None
    cpus = _cpus()
    global _spent
    _spent = True
    workers: List[PlotWorker] = []
    for _ in range(max(1, min(int(count), cpus - 1))):
        try:
            workers.append(PlotWorker(tuple(modules)))
        except OSError:  # no more processes or pipes: the others (or this process) plot
            break
    return workers or None


def draw(workers: Optional[List["PlotWorker"]], module: str, functions: Sequence[str], *args, **kwargs) -> list:
    """``[module.f(*args, **kwargs) for f in functions]``: function i drawn by worker i mod n (all
    of them asked before any answer is awaited), or here for those a worker does not answer.
    The workers are closed (reaped) on return."""
    functions, workers = list(functions), list(workers or [])
    values = {}
    try:
        use = workers[:len(functions)]
        try:
            blob = pickle.dumps((args, kwargs), protocol=pickle.HIGHEST_PROTOCOL) if use else b""
        except Exception:  # cannot be sent: plot here
            use = []
        asked = [w for k, w in enumerate(use) if w.send(module, functions[k::len(use)], blob)]
        for w in asked:
            got = w.receive()
            if got is not None:
                values.update(got)
    finally:
        close(workers)
    for f in functions:
        if f not in values:
            values[f] = getattr(importlib.import_module(module), f)(*args, **kwargs)
    return [values[f] for f in functions]


def close(workers: Optional[List["PlotWorker"]]) -> None:
    for w in workers or []:
        w.close()


class PlotWorker:
    """One forked process for one request (``send``, then ``receive``); ``close()`` always reaps it."""

    def __init__(self, modules: tuple):
        self.owner = os.getpid()
        self.pid: Optional[int] = None
        self.functions: List[str] = []
        req_r, req_w = os.pipe()
        try:
            rep_r, rep_w = os.pipe()
        except OSError:
            os.close(req_r)
            os.close(req_w)
            raise
        for f in (sys.stdout, sys.stderr):  # the child must not inherit (and later write) unflushed text
            try:
                f.flush()
            except (AttributeError, OSError, ValueError):
                pass
        # a signal that reaches the child before it has reset its handlers would run this process's
        # handlers (inherited through fork) there: block them over the fork
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        try:
            pid = os.fork()
        except OSError:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
            for fd in (req_r, req_w, rep_r, rep_w):
                os.close(fd)
            raise
        if pid == 0:  # the worker: never returns
            code = 1
            try:
                os.close(req_w)
                os.close(rep_r)
                signal.signal(signal.SIGINT, signal.SIG_IGN)
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                signal.pthread_sigmask(signal.SIG_SETMASK, old)
                code = _serve(req_r, rep_w, modules, self.owner)
            except BaseException:
                pass
            finally:
                for f in (sys.stdout, sys.stderr):
                    try:
                        f.flush()
                    except BaseException:
                        pass
                os._exit(code)
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
        os.close(req_r)
        os.close(rep_w)
        self.pid, self._req, self._rep = pid, req_w, rep_r
        _LIVE.append(self)

    def send(self, module: str, functions: List[str], blob: bytes) -> bool:
        """Ask for ``module.f(*args, **kwargs)`` for each f in ``functions`` (``blob``: the pickled
        ``(args, kwargs)``); False if it cannot be asked (then reaped)."""
        if self.pid is None or self._req is None or os.getpid() != self.owner:
            return False
        self.functions = list(functions)
        try:
            fh = os.fdopen(self._req, "wb", closefd=True)
            self._req = None
            with fh:
                fh.write(pickle.dumps((module, self.functions)))
                fh.write(blob)
            return True
        except Exception:  # died (broken pipe): plot here
            self.close()
            return False

    def receive(self) -> Optional[dict]:
        """{function: value} from the worker, or None if it did not give them (then reaped)."""
        try:
            chunks = []
            while True:
                b = os.read(self._rep, 1 << 20)
                if not b:
                    break
                chunks.append(b)
            status, values = pickle.loads(b"".join(chunks))
            return dict(zip(self.functions, values)) if status == "ok" else None
        except Exception:  # died, a reply cut short or unreadable: plot here
            return None
        finally:
            self.close()

    def _close_fds(self) -> None:
        for name in ("_req", "_rep"):
            fd = getattr(self, name, None)
            setattr(self, name, None)
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass

    def close(self) -> None:
        """Close the pipe and reap the worker; one still running (never asked, or its answer is no
        longer awaited: an interrupt) is killed first: it holds nothing of this process's."""
        if os.getpid() != self.owner:
            return
        self._close_fds()
        if self in _LIVE:
            _LIVE.remove(self)
        pid, self.pid = self.pid, None
        if pid is None:
            return
        try:
            if os.waitpid(pid, os.WNOHANG)[0] == 0:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
        except (ChildProcessError, ProcessLookupError, OSError):
            pass

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def _serve(req_r: int, rep_w: int, modules: tuple, parent: int) -> int:
    """The worker's life: warm up, wait for one request, answer it, exit."""
    _die_with_parent()
    if os.getppid() != parent:  # the parent died before prctl took effect
        return 0
    try:
        _warm(modules)
    except Exception:  # the call itself will say what is wrong (here or, after the fallback, in the parent)
        pass
    with os.fdopen(req_r, "rb") as fh:
        data = fh.read()
    if not data:  # the parent closed the pipe: nothing to plot
        return 0
    try:
        fh = io.BytesIO(data)
        module, functions = pickle.load(fh)
        args, kwargs = pickle.load(fh)
        mod = importlib.import_module(module)
        reply = ("ok", [getattr(mod, f)(*args, **kwargs) for f in functions])
        out = pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # the parent runs the function itself, and raises what it raises
        out = pickle.dumps(("failed", None))
    with os.fdopen(rep_w, "wb") as fh:
        fh.write(out)
    return 0


def _warm(modules: tuple) -> None:
    """What a process's first figure loads, loaded before the results arrive: pyplot, the Agg
    backend, the default font, the mathtext parser, the PNG writer (one small figure, discarded)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for m in modules:
        importlib.import_module(m)
    fig, ax = plt.subplots(figsize=(1, 1))
    ax.plot([0.0, 1.0], [0.0, 1.0], label="$x_1$")
    ax.set_title("warm-up")
    ax.legend()
    fig.tight_layout()
    fig.savefig(io.BytesIO(), format="png", dpi=20)
    plt.close(fig)


def _die_with_parent() -> None:
    try:
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _close_inherited() -> None:
    """In a process forked from this one: the workers' pipe ends belong to the parent alone."""
    for w in _LIVE:
        w._close_fds()
        w.pid = None
    _LIVE.clear()


def _close_all() -> None:
    for w in list(_LIVE):
        w.close()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_close_inherited)
atexit.register(_close_all)
