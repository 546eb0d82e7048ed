"""Gait controller: feedforward friction gait or four-phase gait with PID on pressure.

Feedforward (Section III-B)::

    f_a(t) = ff_bias + ff_amplitude sin(2 pi ff_frequency t + ff_phase)
    mu1(t) = mu_high if frac(friction_frequency t + friction_phase/2pi) < friction_duty else mu_low
    mu2(t) = mu1 shifted later by phi / (2 pi friction_frequency)

PID-plus-gait (Sections V-VI).  The stride of period T = protrusion_time +
stance_time runs phases 1, 2, 3, 4 with durations
``stance*(1 - f3 - f4)``, ``protrusion``, ``stance*f3``, ``stance*f4``; each
phase sets the reference pressures of Table I.  Each actuator j has a discrete
PID at the communication step h on the measured gauge pressure y::

    e[n]  = r[n] - y[n]
    D[n]  = tf/(tf+h) D[n-1] - kd/(tf+h) (y[n] - y[n-1])     derivative on measurement, filtered
    v[n]  = kp e[n] + I[n] + D[n]
    u[n]  = clip(v[n], duty_min, duty_max)                   the valve duty cycle
    I[n+1] = I[n] + ki h e[n] + (1 - exp(-h/tt)) (u[n] - v[n])   back-calculation anti-windup (ki > 0)

The anti-windup term is the exact discretisation of ``dI/dt = (u - v)/tt`` over
one step with u - v held: it pulls v towards u by the factor exp(-h/tt) per
step, so it is stable for any step h (the forward-Euler form ``h/tt (u - v)``
overshoots and diverges once h > 2 tt, e.g. an FMI host choosing 0.5 s steps,
or pid_tt = 1e-6 s at 1 ms).  For h << tt both forms agree to first order.

Travelling wave (``wave_role``, N-segment worm, docs/nseg.md): a ``source`` runs the stride
clock above; a ``follower`` has no clock of its own, its stride phase is its neighbour's
``cycle_phase`` input minus ``wave_lag`` (mod 1), so a chain of followers behind one source makes a
wave with a lag of ``wave_lag`` strides per segment.  Every controller outputs its ``cycle_phase``.

A change of kp between steps moves I by (kp_old - kp_new) e so that v does not
jump (bumpless).  The output after ``step(t, h)`` is the value computed from
the inputs sampled at t and held over [t, t+h] (zero-order hold).

Plain Python, standard library only: this module ships inside the FMU.
"""
from __future__ import annotations

import math
from operator import attrgetter

from fmus.common.elementwise import any_, dual, expm1, floor, key_of, round9, select, sin
from fmus.controller.variables import ACTUATORS, TABLE

FEEDFORWARD, PID_GAIT = 0, 1
SOURCE, FOLLOWER = 0, 1
TWO_PI = 2.0 * math.pi


@dual
def pid_law(e, y, i, d, y_prev, kp_prev, kp, ki, kd, tf, lo, hi, h, aw):
    """One step of the PID law of the module's docstring at the error ``e = r - y`` and the measurement
    ``y``, from the state (i, d, y_prev, kp_prev): the state (i, d) after it, v and the duty u.

    ``kp_prev != kp``: the bumpless change of kp (I moves by (kp_prev - kp) e; kp_prev = kp on the
    first step, and y_prev = y).  ``aw`` is the anti-windup gain 1 - exp(-h/tt), read only where
    ki != 0 (P or PD: nothing to wind up, and nothing to unwind).  The FMU runs its float form
    (``PID.update``); the batch engine its C form for the three actuators at once (``_pid_gait``)."""
    i = select(kp != kp_prev, i + (kp_prev - kp) * e, i)  # bumpless (rare)
    d = (tf * d - kd * (y - y_prev)) / (tf + h)
    v = kp * e + i + d
    u = select(v < lo, lo, select(v > hi, hi, v))
    i = select(ki != 0.0, i + (ki * h * e + aw * (u - v)), i)
    return i, d, v, u


_pid_law_float = pid_law.float_form


@dual
def _stride(elapsed, period, e1, e2, e3):
    """(phase 1..4, stride index, fraction of the stride done) of a source ``elapsed`` s after its start,
    its stride of ``period`` s with phases 1-3 ending at e1-e3 (``Controller.gait_schedule``): rounded
    to 1e-9 as ``Controller._gait`` does, so that boundaries that fall on a step are hit exactly (the
    gait of the batch engine, whose points may differ in their timings)."""
    k = floor(round9(elapsed / period))
    tau = round9(elapsed - k * period)
    return select(tau < e1, 1, select(tau < e2, 2, select(tau < e3, 3, 4))), k, tau / period


@dual
def _reference(phase, r1, r2, r3, r4):
    """The reference r1..r4 of phase 1..4 (``Controller.references``, elementwise)."""
    return select(phase == 1, r1, select(phase == 2, r2, select(phase == 3, r3, r4)))


@dual
def _pid_gait(elapsed, period, e1, e2, e3, rr1, rr2, rr3, rr4, rc1, rc2, rc3, rc4, rf1, rf2, rf3, rf4, y0, y1, y2,
              i0, d0, yp0, kpp0, kp0, ki0, kd0, aw0, i1, d1, yp1, kpp1, kp1, ki1, kd1, aw1,
              i2, d2, yp2, kpp2, kp2, ki2, kd2, aw2, tf, lo, hi, h):
    """One pid_gait step of a source: ``_stride``, the rear, central and front references of the phase
    (``_reference`` of rr1-rr4, rc1-rc4, rf1-rf4) and the three PIDs' ``pid_law`` at the measurements
    y0-y2 (each PID's state i, d, y_prev, kp_prev, gains kp, ki, kd and anti-windup gain aw):
    (phase, stride, cycle, r_rear, r_central, r_front, then i, d, v, u of each PID).  What
    ``Controller._compute`` does for a batch of points; the batch engine runs its C form, one call a
    step for the K points (``orchestrator/batch_kernels.py``)."""
    phase, k, cycle = _stride(elapsed, period, e1, e2, e3)
    r0 = _reference(phase, rr1, rr2, rr3, rr4)
    r1 = _reference(phase, rc1, rc2, rc3, rc4)
    r2 = _reference(phase, rf1, rf2, rf3, rf4)
    i0, d0, v0, u0 = pid_law(r0 - y0, y0, i0, d0, yp0, kpp0, kp0, ki0, kd0, tf, lo, hi, h, aw0)
    i1, d1, v1, u1 = pid_law(r1 - y1, y1, i1, d1, yp1, kpp1, kp1, ki1, kd1, tf, lo, hi, h, aw1)
    i2, d2, v2, u2 = pid_law(r2 - y2, y2, i2, d2, yp2, kpp2, kp2, ki2, kd2, tf, lo, hi, h, aw2)
    return phase, k, cycle, r0, r1, r2, i0, d0, v0, u0, i1, d1, v1, u1, i2, d2, v2, u2


# the references p_ref_<actuator>_<phase> in the order of _pid_gait's arguments
_REFERENCES = attrgetter(*(f"p_ref_{a}_{p}" for a in ACTUATORS for p in (1, 2, 3, 4)))
# the rear, central and front references of phase 1..4 (index 0: none), and each PID's (kp, ki, kd)
_PHASE_REFERENCES = (None, *(attrgetter(*(f"p_ref_{a}_{p}" for a in ACTUATORS)) for p in (1, 2, 3, 4)))
_GAINS = tuple(attrgetter(f"kp_{a}", f"ki_{a}", f"kd_{a}") for a in ACTUATORS)


class PID:
    """One discrete PID with filtered derivative, saturation and anti-windup (the law: ``pid_law``)."""

    __slots__ = ("i", "d", "y_prev", "kp_prev", "v", "u", "_aw_key", "_aw")

    def __init__(self):
        self.i = 0.0
        self.d = 0.0
        self.y_prev = None
        self.kp_prev = None
        self.v = 0.0
        self.u = 0.0
        self._aw_key = None  # (h, tt) of the cached anti-windup gain 1 - exp(-h/tt)
        self._aw = 0.0

    def update(self, r, y, kp, ki, kd, tf, tt, lo, hi, h):
        """One step; every argument but h may be a float or an array (a batch of points, elementwise)."""
        e = r - y
        if self.y_prev is None:  # the first step
            self.y_prev, self.kp_prev = y, kp
        if (type(e) is type(self.i) is type(self.d) is type(kp) is type(ki) is type(kd) is type(tf) is type(tt)
                is type(lo) is type(hi) is float):  # one point (the FMU): the law's float form
            if ki != 0.0 and self._aw_key != (h, tt):  # a float is its own key
                self._aw_key, self._aw = (h, tt), -math.expm1(-h / tt)
            self.i, self.d, self.v, self.u = _pid_law_float(e, y, self.i, self.d, self.y_prev, self.kp_prev, kp, ki,
                                                            kd, tf, lo, hi, h, self._aw)
        else:
            self.i, self.d, self.v, self.u = pid_law(e, y, self.i, self.d, self.y_prev, self.kp_prev, kp, ki, kd, tf,
                                                     lo, hi, h, self.anti_windup(ki, tt, h))
        self.kp_prev, self.y_prev = kp, y
        return self.u

    def anti_windup(self, ki, tt, h):
        """The gain 1 - exp(-h/tt) of ``pid_law`` (cached on (h, tt); for floats or arrays), made only
        where some ki != 0."""
        if any_(ki != 0.0):
            key = (h, key_of(tt))
            if self._aw_key != key:
                self._aw_key, self._aw = key, -expm1(-h / tt)
        return self._aw


class Controller:
    """The controller model. Attributes are the variables of ``TABLE``."""

    def __init__(self):
        for v in TABLE:
            setattr(self, v.name, v.start if v.start is not None else 0)
        self._pids = {a: PID() for a in ACTUATORS}
        self._schedule = None
        self._pid_gait_c = None  # the batch engine's C form of _pid_gait (orchestrator/batch_kernels.py)

    def initialize(self, start_time: float = 0.0) -> None:
        TABLE.check({v.name: getattr(self, v.name) for v in TABLE if v.causality in ("parameter", "input")})
        self.mode = int(self.mode)
        self._t0 = float(start_time)
        self._pids = {a: PID() for a in ACTUATORS}
        self.wave_role = int(self.wave_role)
        self._follower_strides, self._follower_cycle = 0, None
        self.duty_rear = self.duty_central = self.duty_front = 0.0
        self.f_a = self.mu1 = self.mu2 = 0.0
        self._compute(start_time, None)

    # ---------------------------------------------------------- feedforward
    def feedforward(self, t: float):
        """(f_a, mu1, mu2) at t; the parameters may be floats or numpy arrays (a batch of points)."""
        f = self.ff_bias + self.ff_amplitude * sin(TWO_PI * self.ff_frequency * t + self.ff_phase)
        ff = self.friction_frequency
        # rounded to 1e-9 periods so that an edge that falls on a communication point switches in
        # the same step whatever rounding the host's time carries (e.g. time accumulated by addition)
        c1 = round9(ff * t + self.friction_phase / TWO_PI)
        c2 = round9(c1 - self.phi / TWO_PI)
        hi, lo, duty = self.mu_high, self.mu_low, self.friction_duty
        mu1 = select(c1 - floor(c1) < duty, hi, lo)
        mu2 = select(c2 - floor(c2) < duty, hi, lo)
        return f, mu1, mu2

    # ---------------------------------------------------------------- gait
    def phase_durations(self):
        s, p = self.stance_time, self.protrusion_time
        f3, f4 = self.phase3_fraction, self.phase4_fraction
        if f3 + f4 > 1.0 + 1e-12:
            raise ValueError(f"phase3_fraction + phase4_fraction = {f3 + f4:g} must not exceed 1")
        return (s * (1.0 - f3 - f4), p, s * f3, s * f4)

    def gait_schedule(self):
        """(period, ends of phases 1..3 rounded to the nanosecond) of the stride."""
        durations = self.phase_durations()
        period = sum(durations)
        acc, ends = 0.0, []
        for d in durations[:3]:
            acc += d
            ends.append(round(acc, 9))
        return period, tuple(ends)

    def gait_at(self, t: float):
        """(phase 1..4, stride index) at time t (phase boundaries belong to the later phase)."""
        phase, k, _ = self._gait(t)
        return phase, k

    def _gait(self, t: float):
        """(phase 1..4, stride index, fraction of the stride done) at t, of a source or a follower.

        For a batch of points (arrays of timings, sources only: ``orchestrator/batch.py``) ``_schedule``
        holds the stacked schedules and the same rounding is done elementwise."""
        if self._schedule is not None:
            period, (e1, e2, e3) = self._schedule
            return _stride(t - self._t0, period, e1, e2, e3)
        durations = self.phase_durations()
        period = sum(durations)
        if self.wave_role == FOLLOWER:
            cycle = self.neighbour_phase - self.wave_lag
            cycle -= math.floor(cycle)
            if self._follower_cycle is not None and cycle < self._follower_cycle - 0.5:
                self._follower_strides += 1  # the phase wrapped: a new stride
            self._follower_cycle = cycle
            k, tau = self._follower_strides, round(cycle * period, 9)
        else:
            elapsed = t - self._t0
            # round to the nanosecond so that boundaries that fall on a step are hit exactly
            k = math.floor(round(elapsed / period, 9))
            tau = round(elapsed - k * period, 9)
            cycle = tau / period
        acc = 0.0
        for phase, d in enumerate(durations, start=1):
            acc += d
            if tau < round(acc, 9):
                return phase, k, cycle
        return 4, k, cycle

    def references(self, phase: int):
        if type(phase) is int:
            return _PHASE_REFERENCES[phase](self)
        return tuple(_reference(phase, *(getattr(self, f"p_ref_{a}_{p}") for p in (1, 2, 3, 4))) for a in ACTUATORS)

    # ---------------------------------------------------------------- step
    def _compute(self, t: float, h):
        if self.mode == FEEDFORWARD:
            self.f_a, self.mu1, self.mu2 = self.feedforward(t)
            self.gait_phase, self.stride_count = 0, 0
            self.p_ref_rear = self.p_ref_central = self.p_ref_front = 0.0
            self.cycle_phase = 0.0
            return
        if self._pid_gait_c is not None and h is not None:  # a batch of points: the step in one call in C
            self._step_batch(self._pid_gait_c, t, h)
            return
        phase, stride, self.cycle_phase = self._gait(t)
        self.gait_phase, self.stride_count = phase, stride
        refs = self.references(phase)
        self.p_ref_rear, self.p_ref_central, self.p_ref_front = refs
        if h is None:
            return
        meas = (self.p_rear_meas, self.p_central_meas, self.p_front_meas)
        tf, tt, lo, hi = self.pid_tf, self.pid_tt, self.duty_min, self.duty_max
        duties = []
        for a, r, y, gains in zip(ACTUATORS, refs, meas, _GAINS):
            kp, ki, kd = gains(self)
            duties.append(self._pids[a].update(r, y, kp, ki, kd, tf, tt, lo, hi, h))
        self.duty_rear, self.duty_central, self.duty_front = duties

    def _step_batch(self, kernel, t, h):
        """The pid_gait step of a batch of sources (``_schedule`` set) through ``kernel``: ``_pid_gait``
        or its C form (``orchestrator/batch_kernels.py``); the first step's and the anti-windup gain's
        bookkeeping of ``PID.update`` around it."""
        period, (e1, e2, e3) = self._schedule
        meas = (self.p_rear_meas, self.p_central_meas, self.p_front_meas)
        tt = self.pid_tt
        args = [t - self._t0, period, e1, e2, e3, *_REFERENCES(self), *meas]
        pids = []
        for a, y, gains in zip(ACTUATORS, meas, _GAINS):
            pid = self._pids[a]
            kp, ki, kd = gains(self)
            if pid.y_prev is None:  # the first step
                pid.y_prev, pid.kp_prev = y, kp
            args += (pid.i, pid.d, pid.y_prev, pid.kp_prev, kp, ki, kd, pid.anti_windup(ki, tt, h))
            pids.append((pid, kp, y))
        out = kernel(*args, self.pid_tf, self.duty_min, self.duty_max, h)
        self.gait_phase, self.stride_count, self.cycle_phase = out[0], out[1], out[2]
        self.p_ref_rear, self.p_ref_central, self.p_ref_front = out[3], out[4], out[5]
        j = 6
        for pid, kp, y in pids:
            pid.i, pid.d, pid.v, pid.u = out[j], out[j + 1], out[j + 2], out[j + 3]
            pid.kp_prev, pid.y_prev = kp, y
            j += 4
        self.duty_rear, self.duty_central, self.duty_front = out[9], out[13], out[17]

    def step(self, t: float, h: float) -> None:
        self._compute(t, h)
