"""Real-time pacing: absolute deadlines, an optional spin, and what the OS allows.

:class:`Pacer` serves deadlines ``t0 + k * period`` on CLOCK_MONOTONIC.  It
sleeps with ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` until
``deadline - spin`` and busy-waits the rest, so a late wake-up never shifts
the following deadlines (no sleep-for-the-rest drift).  A wake-up later than
one whole period skips the deadlines that passed (they are counted, not
served back to back).

:func:`realtime_setup` asks for SCHED_FIFO (with SCHED_RESET_ON_FORK so that
child processes and threads started later do not inherit it), locks memory
(``mlockall``), pins the CPU where asked, and says which of these the OS
refused and why.  :class:`GcFrozen` collects once, freezes and disables the
garbage collector for the loop.

:class:`LatencyStats` keeps every tick's lateness in a preallocated array and
summarises it like cyclictest: percentiles, max, histogram, overruns, skips.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import time
from typing import Dict, Optional

import numpy as np

from .daq import Tick

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
EINTR = 4
MCL_CURRENT, MCL_FUTURE = 1, 2


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _libc():
    try:
        lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        lib.clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.c_void_p]
        lib.clock_nanosleep.restype = ctypes.c_int
        return lib
    except (OSError, AttributeError):
        return None


_LIBC = _libc()


class Pacer:
    """Absolute-deadline clock of ``period_s``; ``wait(tick)`` returns at the next deadline."""

    def __init__(self, period_s: float, spin_s: float = 0.0, simulated: bool = False):
        self.simulated = simulated   # lock-step: no sleeping, the clock is the tick count
        self.period_ns = int(round(period_s * 1e9))
        self.spin_ns = int(round(spin_s * 1e9))
        self.t0_ns = 0
        self.k = -1
        self._ts = _Timespec()
        self._ts_ref = ctypes.byref(self._ts)
        self._abs = _LIBC is not None
        self.extra_delay_ns = 0   # fault injection: one extra stall before the next wake-up

    def start(self, t0_ns: Optional[int] = None) -> None:
        """Deadline 0 is one period from now (or at ``t0_ns``)."""
        if t0_ns is None:
            t0_ns = self.period_ns if self.simulated else time.monotonic_ns() + self.period_ns
        self.t0_ns = t0_ns
        self.k = -1

    def sleep_until(self, t_ns: int) -> None:
        if self._abs:
            ts = self._ts
            ts.tv_sec, ts.tv_nsec = divmod(t_ns, 1_000_000_000)
            while _LIBC.clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, self._ts_ref, None) == EINTR:
                pass
        else:  # pragma: no cover - no libc
            dt = (t_ns - time.monotonic_ns()) * 1e-9
            if dt > 0:
                time.sleep(dt)

    def wait(self, tick: Tick) -> None:
        k = self.k + 1
        period = self.period_ns
        deadline = self.t0_ns + k * period
        if self.simulated:   # simulated time: every tick on its deadline, an injected stall skips ticks
            skipped = 0
            if self.extra_delay_ns:
                skipped, self.extra_delay_ns = -(-self.extra_delay_ns // period), 0
                k += skipped
            tick.index, tick.late_ns, tick.skipped, tick.daq_late = k, 0, skipped, False
            tick.wake_ns = tick.deadline_ns = self.t0_ns + k * period
            self.k = k
            return
        if self.extra_delay_ns:
            d, self.extra_delay_ns = self.extra_delay_ns, 0
            self.sleep_until(time.monotonic_ns() + d)
        now = time.monotonic_ns()
        if now < deadline:
            wake = deadline - self.spin_ns
            if now < wake:
                self.sleep_until(wake)
            mono = time.monotonic_ns
            now = mono()
            while now < deadline:
                now = mono()
        late = now - deadline
        skipped = 0
        if late >= period:
            skipped = late // period
            k += skipped
        tick.index = k
        tick.late_ns = late
        tick.skipped = skipped
        tick.daq_late = False
        tick.wake_ns = now
        tick.deadline_ns = self.t0_ns + k * period
        self.k = k


# ------------------------------------------------------------------ the OS
def realtime_setup(priority: int = 80, lock_memory: bool = True, cpu: int = -1) -> Dict[str, str]:
    """Ask for SCHED_FIFO, mlockall and CPU pinning; report what was granted and what was refused."""
    report: Dict[str, str] = {}
    if priority > 0 and hasattr(os, "SCHED_FIFO"):
        try:
            flag = getattr(os, "SCHED_RESET_ON_FORK", 0)
            os.sched_setscheduler(0, os.SCHED_FIFO | flag, os.sched_param(priority))
            report["sched_fifo"] = f"granted (priority {priority}, reset on fork)"
        except (OSError, PermissionError) as exc:
            report["sched_fifo"] = f"not permitted ({exc.strerror or exc}); running SCHED_OTHER. " \
                                   f"Grant CAP_SYS_NICE or an rtprio limit (ulimit -r) for real-time priority"
    else:
        report["sched_fifo"] = "not requested" if priority <= 0 else "not available on this OS"
    if lock_memory:
        if _LIBC is not None and hasattr(_LIBC, "mlockall"):
            if _LIBC.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
                report["mlockall"] = "granted (current and future pages)"
            else:
                err = ctypes.get_errno()
                report["mlockall"] = f"not permitted ({os.strerror(err)}); pages may be swapped or faulted in. " \
                                     f"Raise the memlock limit (ulimit -l) or grant CAP_IPC_LOCK"
        else:
            report["mlockall"] = "not available"
    else:
        report["mlockall"] = "not requested"
    if cpu >= 0:
        try:
            os.sched_setaffinity(0, {cpu})
            report["cpu_affinity"] = f"pinned to CPU {cpu}"
        except (OSError, AttributeError, ValueError) as exc:
            report["cpu_affinity"] = f"not permitted ({exc})"
    return report


def realtime_teardown(report: Dict[str, str]) -> None:
    """Back to SCHED_OTHER and unlocked memory (the process lives on after the loop)."""
    try:
        if report.get("sched_fifo", "").startswith("granted"):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        pass
    try:
        if report.get("mlockall", "").startswith("granted"):
            _LIBC.munlockall()
    except Exception:
        pass


class GcFrozen:
    """``with GcFrozen(): loop`` collects once, then freezes and disables the collector."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.was_enabled = gc.isenabled()

    def __enter__(self):
        if self.enabled:
            gc.collect()
            gc.freeze()
            gc.disable()
        return self

    def __exit__(self, *exc):
        if self.enabled:
            gc.unfreeze()
            if self.was_enabled:
                gc.enable()
        return False


# ------------------------------------------------------------------ statistics
LOCKSTEP_NOTE = "lockstep: no wall-clock timing measured"


class LatencyStats:
    """Per-tick lateness (ns) and execution time, preallocated; cyclictest-style summary."""

    BIN_US = 10
    N_BINS = 200   # 0 .. 2 ms in 10 us bins, then one overflow bin

    def __init__(self, n_max: int):
        self.late = np.zeros(max(1, n_max), dtype=np.int64)
        self.exec_ns = np.zeros(max(1, n_max), dtype=np.int64)
        # each record's tick index (its deadline's place on the grid; a skipped tick has no record):
        # the warm-up is the ticks of the first ``warmup`` seconds, as the safety rules count it
        self.index = np.arange(max(1, n_max), dtype=np.int64)
        self.n = 0
        self.skipped = 0
        self.overruns = 0
        self.daq_late = 0
        self.max_gap_ns = 0
        self.last_wake = 0

    def summary(self, period_s: float, warmup_ticks: int = 0, lockstep: bool = False) -> dict:
        """Statistics of the ticks after the first ``warmup_ticks`` of the grid (the records of ticks
        with a lower index, those of the first ``warmup`` seconds, are reported apart: the ticks the
        safety rules do not trip on; ticks skipped at the start shorten the warm-up's records, they do
        not push it later).

        ``lockstep``: the clock was the tick count, no wall clock: the counts only, and a note saying
        no timing was measured (lateness, execution time and gaps would be zeros or meaningless)."""
        n = self.n
        if lockstep:
            return {"clock": "lockstep", "note": LOCKSTEP_NOTE, "ticks": int(n), "period_us": period_s * 1e6,
                    "skipped_ticks": int(self.skipped), "daq_late_reports": int(self.daq_late)}
        w = int(np.searchsorted(self.index[:n], max(0, warmup_ticks)))  # records of ticks before the warm-up's end
        late = self.late[w:n] / 1e3
        ex = self.exec_ns[w:n] / 1e3
        out = {"ticks": int(n), "period_us": period_s * 1e6, "skipped_ticks": int(self.skipped),
               "overruns": int(self.overruns), "daq_late_reports": int(self.daq_late),
               "max_gap_us": self.max_gap_ns / 1e3, "warmup_ticks_excluded": int(w),
               "warmup_s": max(0, warmup_ticks) * period_s}
        if w:
            wl = self.late[:w] / 1e3
            out["warmup_lateness_us"] = {"max": float(wl.max()), "mean": float(wl.mean())}
        n = n - w
        if n == 0:
            return out
        p = np.percentile(late, [50, 99, 99.9])
        out["lateness_us"] = {"p50": float(p[0]), "p99": float(p[1]), "p99.9": float(p[2]),
                              "max": float(late.max()), "mean": float(late.mean()), "min": float(late.min())}
        pe = np.percentile(ex, [50, 99, 99.9])
        out["exec_us"] = {"p50": float(pe[0]), "p99": float(pe[1]), "p99.9": float(pe[2]), "max": float(ex.max())}
        edges = np.arange(0, (self.N_BINS + 1) * self.BIN_US, self.BIN_US)
        counts, _ = np.histogram(np.clip(late, 0, None), bins=edges)
        over = int(np.sum(late >= edges[-1]))
        out["histogram"] = {"bin_us": self.BIN_US, "counts": counts.tolist(), "overflow": over,
                            "overflow_from_us": float(edges[-1])}
        return out


def timing_headline(tm: dict) -> str:
    """The one-line form of :meth:`LatencyStats.summary` that ``worm-cosim hil`` prints: the lateness
    percentiles of the ticks after the warm-up, the warm-up's own maximum lateness (its ticks are left
    out of the percentiles), the longest gap between two wake-ups and the counts; in lock-step, the note
    and the skips. Every figure that is in the summary is said, with its unit."""
    if tm.get("clock") == "lockstep":   # no wall clock: nothing measured to print
        return f"{tm['note']}, {tm['skipped_ticks']} skipped"
    nan = float("nan")
    late = tm.get("lateness_us", {})
    parts = [f"lateness p50 {late.get('p50', nan):.0f} us, p99 {late.get('p99', nan):.0f} us, "
             f"p99.9 {late.get('p99.9', nan):.0f} us, max {late.get('max', nan):.0f} us"]
    if "warmup_lateness_us" in tm:
        during = f"first {tm['warmup_s']:g} s, " if "warmup_s" in tm else "first "
        parts.append(f"warm-up ({during}{tm.get('warmup_ticks_excluded', 0)} ticks, not in the above) "
                     f"lateness max {tm['warmup_lateness_us']['max']:.0f} us")
    if "max_gap_us" in tm:
        parts.append(f"max gap between ticks {tm['max_gap_us']:.0f} us")
    parts.append(f"{tm['skipped_ticks']} skipped, {tm['overruns']} overruns")
    return ", ".join(parts)


def plot_timing(stats: LatencyStats, period_s: float, path, title: str = "", lockstep: bool = False) -> Optional[str]:
    """Lateness histogram (log counts) and lateness over the run, as one PNG (in lockstep, a note
    that no timing was measured instead)."""
    import matplotlib.pyplot as plt

    fig = timing_figure(stats, period_s, title, lockstep)
    if fig is None:
        return None
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def timing_figure(stats: LatencyStats, period_s: float, title: str = "", lockstep: bool = False):
    """The figure of ``hil_timing.png`` (None without ticks)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = stats.n
    if n == 0:
        return None
    if lockstep:   # the clock was the tick count: no lateness to show, not a plot of zeros
        fig, ax = plt.subplots(figsize=(11, 3.8))
        ax.set_axis_off()
        ax.text(0.5, 0.6, LOCKSTEP_NOTE, ha="center", va="center", fontsize=14, transform=ax.transAxes)
        ax.text(0.5, 0.4, f"{n} ticks of {period_s * 1e3:g} ms served one per rig step, {stats.skipped} skipped; "
                f"real timing: bench/bench_hil_timing.py", ha="center", va="center", fontsize=9,
                transform=ax.transAxes)
        ax.set_title(title, fontsize=9)
        return fig
    late = stats.late[:n] / 1e3
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 3.8))
    hi = max(10.0, float(np.percentile(late, 99.99)) * 1.2)
    a1.hist(np.clip(late, 0, hi), bins=200, range=(0, hi), log=True, color="tab:blue")
    p = np.percentile(late, [50, 99, 99.9])
    for val, lab, col in ((p[0], "p50", "g"), (p[1], "p99", "orange"), (p[2], "p99.9", "r")):
        a1.axvline(val, color=col, ls="--", lw=1, label=f"{lab} {val:.0f} us")
    a1.set_xlabel("wake-up lateness (us)")
    a1.set_ylabel("ticks")
    a1.legend(fontsize=8)
    a1.set_title(f"lateness, max {late.max():.0f} us, {stats.skipped} skipped, {stats.overruns} overruns",
                 fontsize=9)
    a2.plot(np.arange(n) * period_s, late, lw=0.5)
    a2.set_yscale("symlog", linthresh=100)
    a2.set_xlabel("time (s)")
    a2.set_ylabel("lateness (us)")
    a2.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig
