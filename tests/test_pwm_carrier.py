"""The resolved PWM carrier as fixed slots (``fmus/pneumatics/model.py: _carrier``, ``_resolved_substeps``)
against the list-based carrier it replaced, kept here as the oracle: the open fractions of every
substep bit for bit, the plant's outputs bit for bit, the C form and the numpy path of the batch engine
too, and the one case the two slots cannot hold (a query longer than a period) refused."""
from __future__ import annotations

import math
import random

import numpy as np
import pytest

from fmus.common import c_form, native
from fmus.common.elementwise import float_form
from fmus.pneumatics import model as M
from fmus.pneumatics.model import RESOLVED, Pneumatics, carrier_start
from fmus.pneumatics.variables import TABLE

H = 1e-3


# ------------------------------------------------------------------ the oracle: the old list-based carrier
def old_coil_period(i0: float, d: float, period: float, tau: float, i_th: float):
    """``coil_period`` as it was (``None`` for a valve that stays shut)."""
    ton_cmd = d * period
    if tau <= 0.0:  # ideal valve
        return (0.0, ton_cmd, 1.0 if d >= 1.0 else 0.0) if d > 0.0 else (0.0, 0.0, 0.0)
    if d > 0.0:
        i1 = 1.0 - (1.0 - i0) * math.exp(-ton_cmd / tau)
        if i0 >= i_th:
            t_open = 0.0
        elif i1 > i_th:
            t_open = tau * math.log((1.0 - i0) / (1.0 - i_th))
        else:
            t_open = None
    else:
        i1 = i0
        t_open = 0.0 if i0 > i_th else None
    toff_cmd = period - ton_cmd
    i_end = i1 * math.exp(-toff_cmd / tau)
    if t_open is None:
        return 0.0, 0.0, i_end
    if i_end >= i_th:
        return t_open, period, i_end
    t_close = ton_cmd + (tau * math.log(i1 / i_th) if i1 > i_th else 0.0)
    return t_open, t_close, i_end


class OldCarrier:
    """``Pneumatics._latch`` and ``_open_fractions`` as they were: every open interval in a list."""

    def __init__(self, period, tau, ith):
        self._period, self._tau, self._ith = period, tau, ith
        self._next_k = 0
        self._intervals = [[], [], []]
        self._coil = [0.0, 0.0, 0.0]
        self.duties = (0.0, 0.0, 0.0)

    def _latch(self, t1):
        period = self._period
        tau, ith = self._tau, self._ith
        duties = self.duties
        while self._next_k * period < t1 - 1e-9:
            tp = self._next_k * period
            for j in range(3):
                t_open, t_close, self._coil[j] = old_coil_period(self._coil[j], duties[j], period, tau, ith)
                if t_close <= t_open:
                    continue
                ivs = self._intervals[j]
                start, end = tp + t_open, tp + t_close
                if ivs and start <= ivs[-1][1] + 1e-12:
                    ivs[-1][1] = end
                else:
                    ivs.append([start, end])
            self._next_k += 1

    def open_fractions(self, t0, t1):
        self._latch(t1)
        span = t1 - t0
        out = []
        for ivs in self._intervals:
            while ivs and ivs[0][1] <= t0:
                ivs.pop(0)
            acc = 0.0
            for s, e in ivs:
                if s >= t1:
                    break
                acc += (e if e < t1 else t1) - (s if s > t0 else t0)
            out.append(acc / span)
        return out


def test_coil_period_is_the_old_one_bit_for_bit_on_its_edges():
    """Currents at rest, at the threshold, full; duties 0, 1, tiny, near 1; an ideal valve and real coils."""
    rng = random.Random(1)
    period = 0.01
    for tau, ith in ((0.0, 0.5), M.coil_threshold(3e-3, 2e-3), M.coil_threshold(0.02, 0.03), (1e-4, 0.3)):
        currents = [0.0, ith, math.nextafter(ith, 0.0), math.nextafter(ith, 1.0), 1.0]
        currents += [rng.random() for _ in range(20)]
        duties = [0.0, 1.0, 1e-12, 1e-6, 1.0 - 1e-9, 0.5] + [rng.random() for _ in range(20)]
        for i0 in currents:
            for d in duties:
                got, want = M.coil_period(i0, d, period, tau, ith), old_coil_period(i0, d, period, tau, ith)
                assert [float(v).hex() for v in got] == [float(v).hex() for v in want], (tau, ith, i0, d)


# ------------------------------------------------------------------ cases
def _duty(rng):
    """0, 1, tiny, near 1, or anything in between."""
    kind = rng.random()
    if kind < 0.15:
        return 0.0
    if kind < 0.3:
        return 1.0
    if kind < 0.4:
        return rng.choice((1e-9, 1e-6, 1e-3, 0.02))
    if kind < 0.5:
        return 1.0 - rng.choice((1e-9, 1e-6, 1e-3, 0.02))
    return rng.random()


def _duties(rng, steps):
    """Three valves' duties, held a random number of steps each (as a PID's are, roughly)."""
    out, cur = [], [0.0, 0.0, 0.0]
    for _ in range(steps):
        for j in range(3):
            if rng.random() < 0.3:
                cur[j] = _duty(rng)
        out.append(tuple(cur))
    return out


# (pwm frequency, valve delays on/off: a real coil, a slow one, an ideal valve)
CASES = [(100.0, (3e-3, 2e-3)), (100.0, (0.0, 0.0)), (37.0, (3e-3, 2e-3)), (1000.0, (3e-3, 2e-3)),
         (1000.0, (2e-4, 1e-4)), (10000.0, (3e-5, 2e-5)), (10000.0, (0.0, 0.0)), (250.0, (0.02, 0.03))]


def _plant(freq, delays, start=0.0, **params):
    m = Pneumatics()
    m.pwm_mode = RESOLVED
    m.pwm_frequency = freq
    m.valve_delay_on, m.valve_delay_off = delays
    for k, v in params.items():
        setattr(m, k, v)
    m.initialize(start)
    return m


@pytest.mark.parametrize("freq,delays", CASES)
@pytest.mark.parametrize("start", [0.0, 0.3141])
def test_the_open_fractions_are_the_list_based_carriers_bit_for_bit(freq, delays, start):
    """Every substep (h / n, n as ``_n_for`` gives it) of random duty sequences, from t = 0 and from a
    later start (the first call latches many periods at once): the fractions and the coil currents."""
    m = _plant(freq, delays, start)
    n = m._n_substeps(H)
    hs = H / n
    rng = random.Random(hash((freq, delays, start)) & 0xffff)
    old = OldCarrier(m._period, m._tau, m._ith)
    state = carrier_start()
    steps = max(40, min(1500, 40000 // n))
    opened = 0
    for s, d in enumerate(_duties(rng, steps)):
        t = start + s * H
        old.duties = d
        for i in range(n):
            t0, t1 = t + i * hs, t + (i + 1) * hs
            want = old.open_fractions(t0, t1)
            out = M._carrier(t0, t1, *d, m._period, m._tau, m._ith, *state)
            got, state = out[:3], list(out[3:19])
            assert out[19] == 0.0, (t0, t1)
            assert [f.hex() for f in got] == [f.hex() for f in want], (s, i, t0, t1, d)
            opened += sum(0.0 < f < 1.0 for f in got)
        assert [c.hex() for c in state[1::5]] == [c.hex() for c in old._coil]
        assert state[0] == old._next_k and type(state[0]) is int
    assert opened > 0  # some substeps saw an edge


def _oracle_plant(freq, delays, start, monkeypatch, **params):
    """A scalar plant stepping the old carrier: ``_resolved_substeps`` replaced (as a plain function the
    float form of ``_step`` calls by name) by the old loop, the list-based fractions and one ``_rk4`` per
    substep."""
    m = _plant(freq, delays, start, **params)
    old = OldCarrier(m._period, m._tau, m._ith)

    def substeps(n, t, hs, ps, pv, m0, m1, m2, g0, g1, g2, q_in, q_out, *rest):
        carrier, duties, args = rest[:16], rest[16:19], rest[22:]
        old.duties = duties
        fsum = [0.0, 0.0, 0.0]
        for i in range(n):
            f0, f1, f2 = old.open_fractions(t + i * hs, t + (i + 1) * hs)
            fsum[0] += f0
            fsum[1] += f1
            fsum[2] += f2
            ps, pv, m0, m1, m2, g0, g1, g2, q_in, q_out = M._rk4(1, hs, ps, pv, m0, m1, m2, f0, f1, f2, g0, g1, g2,
                                                                q_in, q_out, *args)
        return (ps, pv, m0, m1, m2, g0, g1, g2, q_in, q_out, *fsum, *carrier, 0.0)

    # for the rest of the test (the other plants' float forms hold the dual's float form itself)
    monkeypatch.setattr(M, "_resolved_substeps", substeps)
    step = float_form(Pneumatics._step)  # made now: it calls the oracle by its global name
    m._step_float = lambda t, h: step(m, t, h)
    return m


OUTPUTS = [v.name for v in TABLE if v.causality == "output"]


@pytest.mark.parametrize("freq,delays,start", [(100.0, (3e-3, 2e-3), 0.0), (100.0, (0.0, 0.0), 0.5),
                                               (1000.0, (3e-3, 2e-3), 0.25)])
def test_the_plant_equals_the_old_carriers_plant_bit_for_bit(freq, delays, start, monkeypatch):
    """A few seconds of random duties and elongations: every output of every step."""
    new = _plant(freq, delays, start)
    old = _oracle_plant(freq, delays, start, monkeypatch)
    rng = random.Random(7)
    seconds = 2.0 if freq == 100.0 else 0.6
    edges = 0
    for s, d in enumerate(_duties(rng, int(round(seconds / H)))):
        t = start + s * H
        e = 0.01 * math.sin(3.0 * t)
        for m in (new, old):
            m.duty_rear, m.duty_central, m.duty_front = d
            m.elongation = e
            m.step(t, H)
        assert [float(getattr(new, v)).hex() for v in OUTPUTS] == [float(getattr(old, v)).hex() for v in OUTPUTS], t
        assert new.duty_eff_front.hex() == old.duty_eff_front.hex() and new._y[4].hex() == old._y[4].hex()
        edges += 0.0 < new.duty_eff_front < 1.0
    assert edges > 50  # steps in which the front valve switched


def _points(k, freq, delays, start, seed):
    """K independent duty sequences and, per point, its oracle's fractions of every substep."""
    m = _plant(freq, delays, start)
    n = m._n_substeps(H)
    rng = random.Random(seed)
    seqs = [_duties(rng, 60) for _ in range(k)]
    return m, n, seqs


def _check_arrays(fn, m, n, seqs, start):
    k = len(seqs)
    hs = H / n
    olds = [OldCarrier(m._period, m._tau, m._ith) for _ in range(k)]
    state = [np.full(k, float(v)) for v in carrier_start()]
    for s in range(len(seqs[0])):
        t = start + s * H
        d = [np.array([seq[s][j] for seq in seqs]) for j in range(3)]
        for o, seq in zip(olds, seqs):
            o.duties = seq[s]
        for i in range(n):
            t0, t1 = t + i * hs, t + (i + 1) * hs
            out = fn(t0, t1, *d, m._period, m._tau, m._ith, *state)
            state = list(out[3:19])
            assert not np.any(out[19])
            for p, o in enumerate(olds):
                want = o.open_fractions(t0, t1)
                assert [float(out[j][p]).hex() for j in range(3)] == [f.hex() for f in want], (p, t0)


@pytest.mark.parametrize("freq,delays,start", [(100.0, (3e-3, 2e-3), 0.0), (1000.0, (0.0, 0.0), 0.2),
                                               (250.0, (0.02, 0.03), 0.05)])
def test_on_arrays_the_numpy_path_is_the_oracles_point_by_point(freq, delays, start):
    m, n, seqs = _points(6, freq, delays, start, 3)
    _check_arrays(M._carrier, m, n, seqs, start)  # arrays: the float form point by point (_carrier_points)


@pytest.mark.skipif(native.find_compiler() is None, reason="no C compiler")
@pytest.mark.parametrize("freq,delays,start", [(100.0, (3e-3, 2e-3), 0.0), (1000.0, (0.0, 0.0), 0.2),
                                               (250.0, (0.02, 0.03), 0.05), (10000.0, (3e-5, 2e-5), 0.0)])
def test_the_c_form_of_the_carrier_is_the_oracles_point_by_point(freq, delays, start):
    m, n, seqs = _points(6, freq, delays, start, 5)
    probe = [(start, start + H / n, 0.3, 0.0, 1.0, m._period, m._tau, m._ith, *carrier_start())]
    kernel = c_form.compile(M._carrier, probes=probe)
    assert kernel is not None, c_form.reason()
    _check_arrays(kernel, m, n, seqs, start)


# ------------------------------------------------------------------ the impossible case, refused
def test_a_query_longer_than_a_period_loses_an_interval_and_says_so():
    period = 0.01
    out = M._carrier(0.0, 0.05, 0.5, 0.5, 0.5, period, 0.0, 0.5, *carrier_start())
    assert out[19] > 0.0  # period 0's interval [0, 5 ms) shifted out while live
    out = M._carrier(0.0, 0.05, 0.0, 0.0, 0.0, period, 0.0, 0.5, *carrier_start())
    assert out[19] == 0.0  # nothing open: nothing lost
    out = M._carrier(0.0, 0.0099, 0.5, 0.5, 0.5, period, 0.0, 0.5, *carrier_start())
    assert out[19] == 0.0 and out[0] == (0.5 * period) / 0.0099  # [0, 5 ms) of [0, 9.9 ms)


def test_the_plant_refuses_a_substep_longer_than_the_carrier_period_naming_the_time():
    m = _plant(100.0, (0.0, 0.0), 0.2, duty_rear=0.5)
    m._n_substeps = lambda h: 1  # 50 ms substeps, 5 carrier periods each
    with pytest.raises(RuntimeError, match=r"pneumatics: resolved PWM at t = 0\.2 s: a valve's open interval"):
        m.step(0.2, 0.05)


# ------------------------------------------------------------------ the batch engine's stacked plant
@pytest.mark.parametrize("c_forms", ["1", "0"])
def test_the_stacked_plant_and_its_switch_to_per_point_plants_keep_each_points_carrier(monkeypatch, c_forms):
    """Four points stepped as one stacked plant (the C forms, or ``WORM_BATCH_C=0``: numpy and the carrier's
    float form point by point), then, mid-period, by per-point scalar plants (``PneumaticsPerPoint``, as
    when the points come to need different substep counts): every step's outputs equal each point's own
    scalar plant's, so the carrier state moves across exactly."""
    from orchestrator.batch import stacked_plant
    from orchestrator.batch_events import PneumaticsPerPoint

    monkeypatch.setenv("WORM_BATCH_C", c_forms)
    k, switch, steps = 4, 123, 260
    refs = [_plant(100.0, (3e-3, 2e-3), 0.0, sensor_seed=j) for j in range(k)]
    scalars = [_plant(100.0, (3e-3, 2e-3), 0.0, sensor_seed=j) for j in range(k)]
    P = stacked_plant(scalars)  # their sensor noise generators are the stacked plant's (as in the batch)
    rng = random.Random(11)
    seqs = [_duties(rng, steps) for _ in range(k)]
    per_point = None
    for s in range(steps):
        t = s * H
        for j, r in enumerate(refs):
            r.duty_rear, r.duty_central, r.duty_front = seqs[j][s]
            r.elongation = 0.002 * math.sin(5.0 * t + j)
            r.step(t, H)
        for name, col in zip(("duty_rear", "duty_central", "duty_front"), zip(*(seq[s] for seq in seqs))):
            setattr(P, name, np.array(col))
        P.elongation = np.array([r.elongation for r in refs])
        if s == switch:
            per_point = PneumaticsPerPoint(P, scalars, H, s)
        if per_point is None:
            assert P.step(t, H) is not False
        else:
            per_point.step(t, H)
        for v in OUTPUTS:
            got = np.broadcast_to(np.asarray(getattr(P, v), dtype=float), (k,))
            assert [float(x).hex() for x in got] == [float(getattr(r, v)).hex() for r in refs], (t, v)


@pytest.mark.parametrize("c_forms", ["1", "0"])
def test_the_stacked_plant_refuses_it_too(monkeypatch, c_forms):
    from orchestrator.batch import stacked_plant

    monkeypatch.setenv("WORM_BATCH_C", c_forms)
    P = stacked_plant([_plant(100.0, (3e-3, 2e-3), 0.2, duty_rear=d) for d in (0.0, 0.5)])
    P.duty_rear = np.array([0.0, 0.5])
    P._n_for = lambda h, lam: 1
    with pytest.raises(RuntimeError, match=r"pneumatics: resolved PWM at t = 0\.2 s: a valve's open interval"):
        P.step(0.2, 0.05)
