"""Pneumatic plant of the crawler (paper Section IV): pumps, manifold, PWM valves, chambers, sensors.

Nodes (absolute pressures inside, gauge at the outputs)::

    air pump --> supply side S --valve j ON (P->A)--> chamber j --valve j OFF (A->R)--> vacuum side V --> vacuum pump

State ``y = [p_S, p_V, m_rear, m_central, m_front]``: absolute pressures (Pa) of the
supply and vacuum sides, air masses (kg) of the chambers.

Pumps (straight pressure-flow curves through free flow and stall; the vacuum pump is a
displacement pump and moves inlet volume, so its mass flow scales with p_V / p_atm)::

    q_S = q_free_S * max(0, 1 - (p_S - p_atm) / p_stall_S)                          into S
    q_V = q_free_V * (p_V / p_atm) * max(0, 1 - (p_atm - p_V) / |p_stall_V|)        out of V

The vacuum side starts at ``p_start_vacuum`` (atmosphere: the pump is switched on with the run),
the supply side at its stall pressure.  The pumps' flows are integrated with the RK4 weights of the
state (``m_pumped_in``, ``m_pumped_out``) for an independent air inventory.

Valves: ISO 6358 mass flow from the upstream node u to the downstream node d,
``r = p_d / p_u``, ``k = C rho0 sqrt(T0 / T_u)`` with T_u the upstream air's temperature
(ambient for the supply and vacuum sides, ``T_a (p/p_atm)^(1 - 1/n)`` for a chamber)::

    q = k p_u                                   r <= b            (choked)
    q = k p_u sqrt(1 - ((r - b)/(1 - b))^2)     b < r <= r_lam    (subsonic)
    q = k p_u phi(r_lam) (1 - r)/(1 - r_lam)    r_lam < r <= 1    (laminar, ISO 6358-1:2013)

reverse flow is ``-q(p_d, p_u)``.  Valve j is open (ON, supply path) for the fraction ``f_j`` of
the time and closed (OFF, exhaust path) otherwise.  The valve is a first-order coil (time constant
tau) with one threshold i_th, both from the two switching delays; ``f_j`` is the open fraction of
its periodic steady state at the current duty (``pwm_mode = averaged``) or the exact open fraction
of each substep with the carrier and the coil run period by period (``resolved``).  Pulses too
short for the coil to cross its threshold merge with their neighbours.

Chambers are polytropic, ``m = rho_atm (p / p_atm)^(1/n) V(p)``, with
``V = Vb + compliance * (p - p_atm)`` above atmosphere and, below it, a soft wall that collapses
linearly to ``collapsed_volume_fraction * Vb`` at ``collapse_pressure`` of vacuum (the central
chamber's Vb adds ``area_central * elongation``).  The chamber state is its air mass,
``dm/dt = q_net``; the pressure follows from the mass (closed form or safeguarded Newton).
The supply and vacuum sides are isothermal volumes, ``dp/dt = R T q_net / V``.
A change of the ``elongation`` input between steps changes the central volume
at constant air mass.  The ODE is integrated with classical RK4 at a fixed
substep chosen from a bound on the stiffness (Gershgorin bound of the
linearised network), the PWM carrier and ``max_substep``; the result is
deterministic.

Outputs to the body: ``f_a = area_central * p_central`` (gauge; below zero
gauge the collapsing wall transmits only ``area_central_vacuum * p_central``) and the
friction coefficients ``mu = mu_low + (mu_high - mu_low) z`` of the extremal
actuators, where ``z`` follows the load share ``smoothstep((p - p_contact) /
(p_firm - p_contact))`` through a first-order lag ``contact_time_constant``.

Sensors (Honeywell ASDX, analog, ratiometric): sample-and-hold at ``sensor_rate``; the datasheet
transfer function ``V/V_s = 0.8 (p - p_min)/(p_max - p_min) + 0.1`` (differential part: p_min =
-range; gauge part: p_min = 0), limited to the rails, read by a ``sensor_adc_bits`` ADC and
inverted; noise from ``random.Random(sensor_seed)`` is added to the pressure first.

Plain Python, standard library only: this module ships inside the FMU.  The equations are written
once with the elementwise primitives (``fmus/common/elementwise.py``): the FMU steps their float
form (``float_form``, ``@dual``), the batch engine the same functions on numpy arrays.
"""
from __future__ import annotations

import math
import random

from fmus.common.elementwise import (any_, all_, dual, errors_ignored, exp, float_form, floor, is_scalar, log,
                                     logical_and, logical_not, logical_or, power, select, sqrt)
from fmus.common.elementwise import array_only
from fmus.pneumatics.variables import ACTUATORS, TABLE

AVERAGED, RESOLVED = 0, 1
R_AIR = 287.05        # J/(kg K), dry air
RHO0 = 1.185          # kg/m3, ISO 8778 standard reference atmosphere (ANR): 20 degC, 100 kPa, 65 % RH
T0 = 293.15           # K, temperature of the ISO 8778 reference atmosphere
RK4_LIMIT = 2.7       # |h lambda| kept below the real-axis stability limit of RK4 (2.785)
PWM_SUBSTEPS = 20     # substeps per carrier period at least, in resolved mode
V_FLOOR = 0.2         # the central volume never drops below this fraction of V0_central


def laminar_coefficients(b: float, r_lam: float):
    """(a, c) of the laminar branch phi = a x + c x^2, x = 1 - r: the ISO 6358-1:2013 straight line.

    ISO 6358-1:2013 continues the subsonic law below ``x_l = 1 - r_lam`` by the straight line through
    0 matched in value at ``r_lam``: ``phi = phi(r_lam) x / x_l``, so ``a = phi(r_lam) / x_l``, ``c = 0``.
    """
    x_l = 1.0 - r_lam
    if b >= r_lam:
        phi_l = 1.0
    else:
        z = (r_lam - b) / (1.0 - b)
        phi_l = math.sqrt(1.0 - z * z)
    return phi_l / x_l, 0.0


@dual
def flow_function(r, b, r_lam, a, c):
    """ISO 6358 flow ratio phi(r) in [0, 1] for 0 <= r <= 1 (choked, subsonic, laminar); floats or
    arrays (the branch chosen per element).  Subsonic: z = (r - b)/(1 - b), sqrt(1 - z^2); laminar:
    x = 1 - r, x (a + c x)."""
    return select(r <= b, 1.0, select(r <= r_lam, sqrt(1.0 - (z := (r - b) / (1.0 - b)) * z),
                                      (x := 1.0 - r) * (a + c * x)))


def flow_coefficient(C: float, T_upstream: float) -> float:
    """ISO 6358 k = C rho0 sqrt(T0 / T1) (kg/(s Pa)) of a path with sonic conductance C (m3/(s Pa)) whose
    upstream air is at T_upstream."""
    return C * RHO0 * math.sqrt(T0 / T_upstream)


def chamber_temperature(p: float, p_atm: float, T_ambient: float, n: float) -> float:
    """Temperature the polytropic chamber law implies: T = T_a (p / p_atm)^(1 - 1/n)."""
    return T_ambient * (p / p_atm) ** (1.0 - 1.0 / n)


def valve_flow(p1: float, p2: float, k: float, b: float, r_lam: float, a: float, c: float) -> float:
    """Signed mass flow (kg/s) from node 1 to node 2 through an ISO 6358 restriction, k = C rho0 sqrt(T0/T)."""
    return valve_flow_2(p1, p2, k, k, b, r_lam, a, c)


@dual
def valve_flow_2(p1, p2, k1, k2, b, r_lam, a, c):
    """``valve_flow`` with k1 for flow out of node 1 and k2 for flow out of node 2 (each its
    upstream air's temperature); floats or arrays (elementwise).  No flow out of an empty node."""
    fwd = logical_not(p1 < p2)
    with errors_ignored():
        if not all_(fwd) and any_(fwd):  # an array with both directions: each element from its upstream node
            q = valve_flow_2(select(fwd, p1, p2), select(fwd, p2, p1), select(fwd, k1, k2), 0.0, b, r_lam, a, c)
            return select(fwd, q, -q)
        if all_(fwd):
            return select(p1 > 0.0, k1 * p1 * flow_function(p2 / p1, b, r_lam, a, c), 0.0)
        return -k2 * p2 * flow_function(p1 / p2, b, r_lam, a, c)


def chamber_volume(p, vb, c, pa, phi, pc):
    """Volume of a chamber of base volume vb at absolute pressure p.

    Above ``pa`` the wall stretches (compliance c); below it the soft wall collapses linearly to the
    residual fraction ``phi`` of vb at ``pc`` Pa of vacuum (``pc <= 0`` or ``phi >= 1``: rigid).
    """
    if p >= pa:
        return vb + c * (p - pa)
    if pc <= 0.0 or phi >= 1.0:
        return vb
    dv = pa - p
    return vb * phi if dv >= pc else vb * (1.0 - (1.0 - phi) * dv / pc)


@dual
def _pressure_of_mass(m, vb, c, pa, rho_a, n, inv_n, guess, phi=1.0, pc=0.0):
    """p with rho_a (p/pa)^(1/n) V(p) = m, V of ``chamber_volume`` (polytropic chamber); floats or
    arrays (m, vb, guess).

    Each Newton loop is written once, masked: on arrays every element iterates until its own step
    is below 1e-11 p and then keeps its value, which is where the scalar loop (the float form:
    ``active`` a bool, ``if not active: break``) stops.  An array whose elements take different
    branches is split (``_pressure_of_mass_split``), each part solved by this same function."""
    m_a = rho_a * vb  # mass at p = pa
    high = m > m_a
    if all_(high):  # above atmosphere: the stretching wall, V = vb + c (p - pa)
        # (c may be an array, the stacked chambers of ``_chamber_pressures``: c <= 0 elements rigid)
        if all_(c <= 0.0):  # rigid
            return pa * power(m / m_a, n)
        with errors_ignored():
            if n == 1.0:  # isothermal: c p^2 + (vb - c pa) p - m pa / rho_a = 0
                bq = vb - c * pa
                return select(c > 0.0, (-bq + sqrt(bq * bq + 4.0 * c * m * pa / rho_a)) / (2.0 * c),
                              pa * power(m / m_a, n))
            p = select(guess > pa, guess, pa * power(m / m_a, n))
            active = c > 0.0
            for _ in range(50):
                rho = rho_a * power(p / pa, inv_n)
                v = vb + c * (p - pa)
                dp = (m - rho * v) / (rho * (v * inv_n / p + c))
                q = p + dp
                p = select(active, select(q < pa, pa, q), p)
                active = logical_and(active, abs(dp) >= 1e-11 * p)  # p > 0: not -1e-11 p < dp < 1e-11 p
                if not any_(active):
                    break
            return select(c > 0.0, p, pa * power(m / m_a, n))
    if all_(logical_and(m > 0.0, logical_not(high))):  # at or below atmosphere
        if pc <= 0.0 or phi >= 1.0:  # rigid
            return pa * power(m / m_a, n)
        p_c = pa - pc
        if p_c <= 0.0:
            return pa * power(m / (m_a * phi), n)
        m_col = rho_a * (p_c / pa) ** inv_n * vb * phi  # the mass where the wall is fully collapsed
        wall = logical_not(m <= m_col)
        if not any_(wall):
            return pa * power(m / (m_a * phi), n)
        # the collapsing wall, V = vb (1 - beta (pa - p)) on [p_c, pa] (the mass increases with p)
        beta = (1.0 - phi) / pc
        with errors_ignored():
            p = select(logical_and(p_c < guess, guess < pa), guess, pa - pc * (m_a - m) / (m_a - m_col))
            active = wall
            for _ in range(60):
                rho = rho_a * power(p / pa, inv_n)
                w = 1.0 - beta * (pa - p)
                dp = (m - rho * vb * w) / (rho * vb * (w * inv_n / p + beta))
                q = p + dp
                p = select(active, select(q < p_c, p_c, select(q > pa, pa, q)), p)
                active = logical_and(active, abs(dp) >= 1e-11 * p)  # p > 0: not -1e-11 p < dp < 1e-11 p
                if not any_(active):
                    break
            return select(wall, p, pa * power(m / (m_a * phi), n))
    if not any_(logical_or(high, m > 0.0)):
        return select(m <= 0.0, 0.0, m)  # no air: 0 (m nan: nan)
    return _pressure_of_mass_split(m, vb, c, pa, rho_a, n, inv_n, guess, phi, pc, high)


@array_only
def _pressure_of_mass_split(m, vb, c, pa, rho_a, n, inv_n, guess, phi, pc, high):
    """An array whose elements take different branches of ``_pressure_of_mass``: the elements of
    each branch gathered and solved by it (m <= 0: 0, m nan: nan)."""
    import numpy as np

    solve = _pressure_of_mass.elementwise
    m = np.asarray(m, dtype=float)
    if np.shape(vb) != m.shape:
        vb = np.broadcast_to(np.asarray(vb, dtype=float), m.shape)
    if np.shape(guess) != m.shape:
        guess = np.broadcast_to(np.asarray(guess, dtype=float), m.shape)
    out = np.where(m <= 0.0, 0.0, m)
    for part in (high, (m > 0.0) & ~high):
        if part.any():
            i = np.flatnonzero(part)
            out[i] = solve(m[i], vb[i], c if is_scalar(c) else c[i], pa, rho_a, n, inv_n, guess[i], phi, pc)
    return out


def _chamber_pressures(m0, m1, m2, vb0, vb1, vb2, c0, c1, c2, pa, rho_a, n_poly, inv_n, g0, g1, g2, phi, pcol):
    """``_three_pressures`` for a batch (arrays of K points): with one compliance per chamber (floats)
    one solve on the stacked 3 K elements, a third of the numpy calls.  Each element's iterations are
    its own, so every element ends where its own solve does."""
    import numpy as np

    if not (is_scalar(c0) and is_scalar(c1) and is_scalar(c2)):
        return _three_pressures.elementwise(m0, m1, m2, vb0, vb1, vb2, c0, c1, c2, pa, rho_a, n_poly, inv_n,
                                            g0, g1, g2, phi, pcol)
    ms, vbs, gs = (m0, m1, m2), (vb0, vb1, vb2), (g0, g1, g2)
    k = max(np.size(v) for v in ms + vbs + gs)
    col = lambda vs: np.concatenate([np.broadcast_to(v, (k,)) for v in vs])  # noqa: E731
    c = c0 if c0 == c1 == c2 else np.repeat(np.asarray((c0, c1, c2), dtype=float), k)
    p = _pressure_of_mass.elementwise(col(ms), col(vbs), c, pa, rho_a, n_poly, inv_n, col(gs), phi, pcol)
    return p[:k], p[k:2 * k], p[2 * k:]


@dual(arrays=_chamber_pressures)
def _three_pressures(m0, m1, m2, vb0, vb1, vb2, c0, c1, c2, pa, rho_a, n_poly, inv_n, g0, g1, g2, phi, pcol):
    """The three chambers' pressures from their masses (``_pressure_of_mass``, g0-g2 the guesses);
    arrays go to ``_chamber_pressures`` (one stacked solve)."""
    return (_pressure_of_mass(m0, vb0, c0, pa, rho_a, n_poly, inv_n, g0, phi, pcol),
            _pressure_of_mass(m1, vb1, c1, pa, rho_a, n_poly, inv_n, g1, phi, pcol),
            _pressure_of_mass(m2, vb2, c2, pa, rho_a, n_poly, inv_n, g2, phi, pcol))


@dual
def _network(ps, pv, m0, m1, m2, f0, f1, f2, g0, g1, g2, vb0, vb1, vb2, c0, c1, c2, pa, rho_a, n_poly, inv_n, texp,
             phi, pcol, ks, ke, bs, rls, as_, cs, be, rle, ae, ce, ps_stall, pv_stall, qfs, qfv, rt_s, rt_v):
    """The network's right-hand side at state (p_S, p_V, m_rear, m_central, m_front) with the valves
    open for the fractions f0-f2: (dp_S/dt, dp_V/dt, dm_rear/dt, dm_central/dt, dm_front/dt, q_S,
    q_V, p_rear, p_central, p_front), the last three the chambers' pressures (the next guesses)."""
    p0, p1, p2 = _three_pressures(m0, m1, m2, vb0, vb1, vb2, c0, c1, c2, pa, rho_a, n_poly, inv_n, g0, g1, g2,
                                  phi, pcol)
    with errors_ignored():
        # upstream temperature: polytropic chambers T = T_a (p/p_atm)^(1 - 1/n), k ~ sqrt(T0/T)
        t0_ = select(p0 > 0.0, power(pa / p0, texp), 1.0)
        t1_ = select(p1 > 0.0, power(pa / p1, texp), 1.0)
        t2_ = select(p2 > 0.0, power(pa / p2, texp), 1.0)
        # pumps: the air pump draws from the atmosphere; the vacuum pump moves inlet volume (p_V)
        x = 1.0 - (ps - pa) / ps_stall
        qs = select(x > 0.0, qfs * x, 0.0)
        x = 1.0 - (pa - pv) / pv_stall
        qv = select(x > 0.0, qfv * pv * x, 0.0)
        # valves: supply path (ON) and exhaust path (OFF), ISO 6358 with k of the upstream node; a
        # path open in no element of a batch is not computed
        s0 = select(f0 > 0.0, f0 * valve_flow_2(ps, p0, ks, ks * t0_, bs, rls, as_, cs), 0.0) if any_(f0 > 0.0) else 0.0
        s1 = select(f1 > 0.0, f1 * valve_flow_2(ps, p1, ks, ks * t1_, bs, rls, as_, cs), 0.0) if any_(f1 > 0.0) else 0.0
        s2 = select(f2 > 0.0, f2 * valve_flow_2(ps, p2, ks, ks * t2_, bs, rls, as_, cs), 0.0) if any_(f2 > 0.0) else 0.0
        e0 = select(f0 < 1.0, (1.0 - f0) * valve_flow_2(p0, pv, ke * t0_, ke, be, rle, ae, ce), 0.0) if any_(f0 < 1.0) else 0.0
        e1 = select(f1 < 1.0, (1.0 - f1) * valve_flow_2(p1, pv, ke * t1_, ke, be, rle, ae, ce), 0.0) if any_(f1 < 1.0) else 0.0
        e2 = select(f2 < 1.0, (1.0 - f2) * valve_flow_2(p2, pv, ke * t2_, ke, be, rle, ae, ce), 0.0) if any_(f2 < 1.0) else 0.0
    return ((qs - s0 - s1 - s2) * rt_s, (e0 + e1 + e2 - qv) * rt_v, s0 - e0, s1 - e1, s2 - e2, qs, qv, p0, p1, p2)


@dual
def _rk4(n, hs, ps, pv, m0, m1, m2, f0, f1, f2, g0, g1, g2, q_in, q_out, vb0, vb1, vb2, c0, c1, c2, pa, rho_a,
         n_poly, inv_n, texp, phi, pcol, ks, ke, bs, rls, as_, cs, be, rle, ae, ce, ps_stall, pv_stall, qfs, qfv,
         rt_s, rt_v):
    """n classical RK4 substeps of length hs of ``_network`` with the open fractions f0-f2 held; the
    pumps' flows integrated with the same weights onto q_in and q_out (the air inventory's two ends).
    Returns the state, the pressure guesses and q_in, q_out after them."""
    h2, h6 = 0.5 * hs, hs / 6.0
    for _ in range(n):
        a0, a1, a2, a3, a4, a5, a6, g0, g1, g2 = _network(
            ps, pv, m0, m1, m2, f0, f1, f2, g0, g1, g2, vb0, vb1, vb2, c0, c1, c2, pa, rho_a, n_poly, inv_n, texp,
            phi, pcol, ks, ke, bs, rls, as_, cs, be, rle, ae, ce, ps_stall, pv_stall, qfs, qfv, rt_s, rt_v)
        b0, b1, b2, b3, b4, b5, b6, g0, g1, g2 = _network(
            ps + h2 * a0, pv + h2 * a1, m0 + h2 * a2, m1 + h2 * a3, m2 + h2 * a4, f0, f1, f2, g0, g1, g2,
            vb0, vb1, vb2, c0, c1, c2, pa, rho_a, n_poly, inv_n, texp,
            phi, pcol, ks, ke, bs, rls, as_, cs, be, rle, ae, ce, ps_stall, pv_stall, qfs, qfv, rt_s, rt_v)
        d0, d1, d2, d3, d4, d5, d6, g0, g1, g2 = _network(
            ps + h2 * b0, pv + h2 * b1, m0 + h2 * b2, m1 + h2 * b3, m2 + h2 * b4, f0, f1, f2, g0, g1, g2,
            vb0, vb1, vb2, c0, c1, c2, pa, rho_a, n_poly, inv_n, texp,
            phi, pcol, ks, ke, bs, rls, as_, cs, be, rle, ae, ce, ps_stall, pv_stall, qfs, qfv, rt_s, rt_v)
        e0, e1, e2, e3, e4, e5, e6, g0, g1, g2 = _network(
            ps + hs * d0, pv + hs * d1, m0 + hs * d2, m1 + hs * d3, m2 + hs * d4, f0, f1, f2, g0, g1, g2,
            vb0, vb1, vb2, c0, c1, c2, pa, rho_a, n_poly, inv_n, texp,
            phi, pcol, ks, ke, bs, rls, as_, cs, be, rle, ae, ce, ps_stall, pv_stall, qfs, qfv, rt_s, rt_v)
        ps = ps + h6 * (a0 + 2.0 * (b0 + d0) + e0)
        pv = pv + h6 * (a1 + 2.0 * (b1 + d1) + e1)
        m0 = m0 + h6 * (a2 + 2.0 * (b2 + d2) + e2)
        m1 = m1 + h6 * (a3 + 2.0 * (b3 + d3) + e3)
        m2 = m2 + h6 * (a4 + 2.0 * (b4 + d4) + e4)
        q_in += h6 * (a5 + 2.0 * (b5 + d5) + e5)
        q_out += h6 * (a6 + 2.0 * (b6 + d6) + e6)
    return ps, pv, m0, m1, m2, g0, g1, g2, q_in, q_out


def coil_threshold(delay_on: float, delay_off: float):
    """(tau, i_th) of a first-order coil (current i -> command, time constant tau) whose valve is open
    while i > i_th, such that opening from rest takes ``delay_on`` and closing from full current
    ``delay_off``: ``delay_on = tau ln(1/(1 - i_th))``, ``delay_off = tau ln(1/i_th)``.
    (0, 0.5) for an ideal valve (both delays 0)."""
    if delay_on <= 0.0 and delay_off <= 0.0:
        return 0.0, 0.5
    ratio = delay_on / delay_off
    lo, hi = 1e-12, 1.0 - 1e-12
    for _ in range(200):  # ln(1 - x) / ln(x) grows from 0 to inf on (0, 1)
        x = 0.5 * (lo + hi)
        if math.log(1.0 - x) / math.log(x) < ratio:
            lo = x
        else:
            hi = x
    x = 0.5 * (lo + hi)
    return delay_off / -math.log(x), x


@dual
def coil_period(i0, d, period, tau, i_th):
    """One carrier period of the coil from current i0 with duty d.

    Returns ``(t_open, t_close, i_end)``: the valve is open on ``[t_open, t_close)`` (times from the
    period start; ``t_open = t_close`` if it stays shut, ``t_close = period`` if it is still open at
    the end) and the current at the end of the period.  Pulses shorter than the coil needs to cross
    its threshold merge with their neighbours instead of switching the valve.  Floats (its float
    form, and its C form inside ``_resolved_substeps``).
    """
    ton_cmd = d * period
    if tau <= 0.0:  # ideal valve
        if d > 0.0:
            return 0.0, ton_cmd, 1.0 if d >= 1.0 else 0.0
        return 0.0, 0.0, 0.0
    # ON phase [0, ton_cmd): i rises towards 1
    opens = True
    t_open = 0.0
    if d > 0.0:
        i1 = 1.0 - (1.0 - i0) * exp(-ton_cmd / tau)
        if i0 >= i_th:
            t_open = 0.0
        elif i1 > i_th:
            t_open = tau * log((1.0 - i0) / (1.0 - i_th))
        else:
            opens = False
    else:
        i1 = i0
        opens = i0 > i_th
    # OFF phase [ton_cmd, period): i decays towards 0
    toff_cmd = period - ton_cmd
    i_end = i1 * exp(-toff_cmd / tau)
    if not opens:
        return 0.0, 0.0, i_end
    if i_end >= i_th:
        return t_open, period, i_end
    t_close = ton_cmd + (tau * log(i1 / i_th) if i1 > i_th else 0.0)
    return t_open, t_close, i_end


# ---- the resolved carrier: per valve its coil current and its two latest open intervals
NO_INTERVAL = -1e300  # start and end of an empty interval slot: far below any time
LATCH_LIMIT = 1 << 62  # bound of the latch loop (it ends at the first period that starts at t1 or later)
CARRIER_SLOTS = 16     # the carrier state: next_k, then per valve (coil current, s0, e0, s1, e1)


def carrier_start():
    """The carrier state before the first period: no period latched, coils at rest, no intervals."""
    return [0] + [0.0, NO_INTERVAL, NO_INTERVAL, NO_INTERVAL, NO_INTERVAL] * 3


@dual
def _latch_interval(tp, t_open, t_close, s0, e0, s1, e1, t0):
    """A valve's open interval ``[tp + t_open, tp + t_close)`` of the period starting at tp latched into
    its two slots (s0, e0) older, (s1, e1) newer: nothing if it stays shut; merged with slot 1 if it
    starts within 1e-12 s of slot 1's end (the valve stays open across the period start: no edge);
    else slot 1 moves to slot 0 and the new interval takes slot 1.  Returns the slots and 1.0 if the
    interval shifted out was still live for the query from t0 (``e0 > t0``: it would be lost), else 0.0."""
    if t_close <= t_open:
        return s0, e0, s1, e1, 0.0
    start = tp + t_open
    end = tp + t_close
    if start <= e1 + 1e-12:
        return s0, e0, s1, end, 0.0  # still open from the last period: no edge
    return s1, e1, start, end, 1.0 if e0 > t0 else 0.0


@dual
def _open_fraction(s0, e0, s1, e1, t0, t1, span):
    """The fraction of [t0, t1) (length span) a valve with the open intervals of its two slots is open:
    each slot that overlaps it (``e > t0`` and ``s < t1``), the older first."""
    acc = 0.0
    if e0 > t0 and s0 < t1:
        acc += (e0 if e0 < t1 else t1) - (s0 if s0 > t0 else t0)
    if e1 > t0 and s1 < t1:
        acc += (e1 if e1 < t1 else t1) - (s1 if s1 > t0 else t0)
    return acc / span


def _carrier_points(*args):
    """``_carrier`` on arrays: its float form point by point (the latch loop ends at each point's own
    period), the results as arrays over the points (the numpy path of the batch engine)."""
    import numpy as np

    k = max(np.size(a) for a in args)
    cols = [[a] * k if is_scalar(a) else np.broadcast_to(np.asarray(a, dtype=float), (k,)).tolist() for a in args]
    rows = [_carrier.float_form(*r) for r in zip(*cols)]
    return tuple(np.array(c, dtype=float) for c in zip(*rows))


@dual(arrays=_carrier_points)
def _carrier(t0, t1, d0, d1, d2, period, tau, ith, next_k, i0, s00, e00, s01, e01, i1, s10, e10, s11, e11,
             i2, s20, e20, s21, e21):
    """The resolved carrier over [t0, t1): every period that starts before t1 (``next_k period < t1 -
    1e-9``) latched with the valves' duties d0-d2 (``coil_period``, ``_latch_interval``), then each
    valve's open fraction of [t0, t1) (``_open_fraction``).  The state: ``next_k`` (the next period to
    latch), per valve j its coil current ij and its two latest open intervals (sj0, ej0) older, (sj1,
    ej1) newer.  Returns (f0, f1, f2, the state, lost): lost > 0 if an interval still live at t0 was
    shifted out (impossible for t1 - t0 <= period, see below; the caller raises).

    Why two slots suffice when t1 - t0 <= period (the resolved mode's substep is at most period /
    PWM_SUBSTEPS): a valve is open at most once per period, and an interval that lasts to its period's
    end is merged with the next period's if that one opens at its start; so two intervals in the slots
    lie in different periods, and an interval shifted out when period k's is latched ended by the
    start of slot 1's period, at most (k - 1) period (up to the rounding of tp + t_close, far inside
    the 1e-9 below).  Period k is latched only if k period < t1 - 1e-9, so that end is below t1 -
    period - 1e-9 <= t0: the interval no longer overlaps [t0, t1) nor any later query.  The two slots
    are then what the list of all intervals would count: the older slot first, each counted only if it
    overlaps, added in that order.  (The list dropped the intervals that ended by a query's t0 and
    merged a new one only with a kept one; a merge with such a dropped slot 1 here starts the merged
    interval before the last t0 + 1e-12, so before the next query's t0, where both count from t0.)"""
    lost = 0.0
    for _ in range(LATCH_LIMIT):
        if not next_k * period < t1 - 1e-9:
            break
        tp = next_k * period
        a, b, i0 = coil_period(i0, d0, period, tau, ith)
        s00, e00, s01, e01, x = _latch_interval(tp, a, b, s00, e00, s01, e01, t0)
        lost += x
        a, b, i1 = coil_period(i1, d1, period, tau, ith)
        s10, e10, s11, e11, x = _latch_interval(tp, a, b, s10, e10, s11, e11, t0)
        lost += x
        a, b, i2 = coil_period(i2, d2, period, tau, ith)
        s20, e20, s21, e21, x = _latch_interval(tp, a, b, s20, e20, s21, e21, t0)
        lost += x
        next_k += 1
    span = t1 - t0
    return (_open_fraction(s00, e00, s01, e01, t0, t1, span), _open_fraction(s10, e10, s11, e11, t0, t1, span),
            _open_fraction(s20, e20, s21, e21, t0, t1, span), next_k, i0, s00, e00, s01, e01, i1, s10, e10, s11,
            e11, i2, s20, e20, s21, e21, lost)


@dual
def _resolved_substeps(n, t, hs, ps, pv, m0, m1, m2, g0, g1, g2, q_in, q_out, next_k, i0, s00, e00, s01, e01,
                       i1, s10, e10, s11, e11, i2, s20, e20, s21, e21, d0, d1, d2, period, tau, ith, vb0, vb1, vb2,
                       c0, c1, c2, pa, rho_a, n_poly, inv_n, texp, phi, pcol, ks, ke, bs, rls, as_, cs, be, rle, ae,
                       ce, ps_stall, pv_stall, qfs, qfv, rt_s, rt_v):
    """The n substeps of length hs of a step from t with the carrier resolved: for substep i the open
    fractions of [t + i hs, t + (i + 1) hs] (``_carrier``), summed into fs0-fs2, and one RK4 substep
    (``_rk4``) with them held.  Returns the state, the guesses, q_in, q_out (as ``_rk4``), fs0-fs2, the
    carrier state (as ``_carrier``) and lost (> 0: an interval was lost; the caller raises)."""
    fs0 = 0.0
    fs1 = 0.0
    fs2 = 0.0
    lost = 0.0
    for i in range(n):
        (f0, f1, f2, next_k, i0, s00, e00, s01, e01, i1, s10, e10, s11, e11, i2, s20, e20, s21, e21,
         x) = _carrier(t + i * hs, t + (i + 1) * hs, d0, d1, d2, period, tau, ith, next_k, i0, s00, e00, s01, e01,
                       i1, s10, e10, s11, e11, i2, s20, e20, s21, e21)
        lost += x
        fs0 += f0
        fs1 += f1
        fs2 += f2
        ps, pv, m0, m1, m2, g0, g1, g2, q_in, q_out = _rk4(
            1, hs, ps, pv, m0, m1, m2, f0, f1, f2, g0, g1, g2, q_in, q_out, vb0, vb1, vb2, c0, c1, c2, pa, rho_a,
            n_poly, inv_n, texp, phi, pcol, ks, ke, bs, rls, as_, cs, be, rle, ae, ce, ps_stall, pv_stall, qfs, qfv,
            rt_s, rt_v)
    return (ps, pv, m0, m1, m2, g0, g1, g2, q_in, q_out, fs0, fs1, fs2, next_k, i0, s00, e00, s01, e01, i1, s10, e10,
            s11, e11, i2, s20, e20, s21, e21, lost)


@dual
def sensor_counts(p_gauge: float, p_min: float, p_max: float, bits: int) -> float:
    """ASDX analog transfer function, V_out / V_supply = 0.8 (p - p_min) / (p_max - p_min) + 0.1,
    limited to the rails [0, 1] and read by a ``bits``-bit ratiometric ADC (0: no quantisation);
    returns the output as a fraction of the supply."""
    f = 0.8 * (p_gauge - p_min) / (p_max - p_min) + 0.1
    if bits > 0:
        full = 2.0 ** bits  # 2^bits exactly (pow of 2 to an integer)
        f = floor(f * full + 0.5) / full
        top = (full - 1.0) / full
        return select(f < 0.0, 0.0, select(f > top, top, f))
    return select(f < 0.0, 0.0, select(f > 1.0, 1.0, f))


@dual
def sensor_pressure(fraction: float, p_min: float, p_max: float) -> float:
    """The pressure the controller computes from the output fraction (inverse of the 10-90 % line)."""
    return p_min + (fraction - 0.1) * (p_max - p_min) / 0.8


@dual
def smoothstep(x: float) -> float:
    return select(x <= 0.0, 0.0, select(x >= 1.0, 1.0, x * x * (3.0 - 2.0 * x)))


# ---- the laws that couple the chambers to the body (also used by the HIL master's body twin)
@dual
def actuator_force(p_central_gauge: float, area: float, area_vacuum: float) -> float:
    """f_a [N] from the central gauge pressure: the full area pushes, a collapsing wall pulls weakly."""
    return select(p_central_gauge >= 0.0, area, area_vacuum) * p_central_gauge


@dual
def load_share(p_gauge: float, p_contact: float, p_firm: float) -> float:
    """Share of the weight an extremal actuator carries at gauge pressure p (0 below contact, 1 when firm)."""
    return smoothstep((p_gauge - p_contact) / (p_firm - p_contact))


@dual
def contact_lag(z: float, share: float, h: float, tau: float) -> float:
    """The contact state after a step h: first-order lag tau, exact for a share held over the step."""
    w = 1.0 if tau <= 0.0 else 1.0 - exp(-h / tau)
    return z + w * (share - z)


@dual
def friction_coefficient(z: float, mu_low: float, mu_high: float) -> float:
    """mu between the casing's (z = 0) and the silicone's (z = 1)."""
    return mu_low + (mu_high - mu_low) * z


@dual
def effective_duty(d, tau, ith, period):
    """Mean open fraction of a valve driven at constant duty d: its coil's (time constant tau, threshold
    ith) periodic steady state over the carrier period (``Pneumatics.effective_duty``)."""
    inner = d  # an ideal valve (tau = 0) follows the duty
    if tau > 0.0 and any_(logical_and(d > 0.0, d < 1.0)):
        with errors_ignored():
            a = exp(-d * period / tau)
            b = exp(-(1.0 - d) * period / tau)
            i1 = (1.0 - a) / (1.0 - a * b)
            i0 = b * i1
            inner = select(i1 <= ith, 0.0, select(
                i0 >= ith, 1.0, (d * period + tau * log(i1 / ith) - tau * log((1.0 - i0) / (1.0 - ith))) / period))
    return select(d <= 0.0, 0.0, select(d >= 1.0, 1.0, inner))


@dual
def _three_duties(d0, d1, d2, tau, ith, period):
    """``effective_duty`` of the three valves."""
    return effective_duty(d0, tau, ith, period), effective_duty(d1, tau, ith, period), effective_duty(d2, tau, ith, period)


@dual
def _output_values(ps, pv, p0, p1, p2, z0, z1, pa, cap_s, cap_v, area, area_vacuum, mu_low, mu_high):
    """(p_supply, p_vacuum, p_rear, p_central, p_front, m_air_supply, m_air_vacuum, f_a, mu1, mu2) of the
    state: gauge pressures, the sides' air masses, the force on the body and the feet's friction."""
    pc = p1 - pa
    return (ps - pa, pv - pa, p0 - pa, pc, p2 - pa, ps * cap_s, pv * cap_v, actuator_force(pc, area, area_vacuum),
            friction_coefficient(z0, mu_low, mu_high), friction_coefficient(z1, mu_low, mu_high))


@dual
def _step_end(ps, pv, m0, m1, m2, p0, p1, p2, z0, z1, ms0, ms1, ms2, h, pa, tau, p_contact, p_firm, cap_s, cap_v,
              area, area_vacuum, mu_low, mu_high):
    """The end of a step from the state it reached (masses from ms0-ms2 at its start): (mdot_rear,
    mdot_central, mdot_front, z_rear, z_front) and ``_output_values``.  The contact states follow
    the load shares by their lag (exact for a share held over the step)."""
    z0 = contact_lag(z0, load_share(p0 - pa, p_contact, p_firm), h, tau)
    z1 = contact_lag(z1, load_share(p2 - pa, p_contact, p_firm), h, tau)
    o0, o1, o2, o3, o4, o5, o6, o7, o8, o9 = _output_values(ps, pv, p0, p1, p2, z0, z1, pa, cap_s, cap_v, area,
                                                            area_vacuum, mu_low, mu_high)
    return (m0 - ms0) / h, (m1 - ms1) / h, (m2 - ms2) / h, z0, z1, o0, o1, o2, o3, o4, o5, o6, o7, o8, o9


@dual
def _reading(p_gauge, p_min, p_max, bits):
    """The pressure the controller reads from a sensor at p_gauge (noise already added)."""
    return sensor_pressure(sensor_counts(p_gauge, p_min, p_max, bits), p_min, p_max)


@dual
def _three_readings(p0, p1, p2, p_min, p_max, bits):
    """``_reading`` of the three sensors."""
    return _reading(p0, p_min, p_max, bits), _reading(p1, p_min, p_max, bits), _reading(p2, p_min, p_max, bits)


class Pneumatics:
    """The pneumatic plant. Attributes are the variables of ``TABLE``."""

    def __init__(self):
        for v in TABLE:
            setattr(self, v.name, v.start if v.start is not None else 0)
        self._y = None

    # ------------------------------------------------------------ set-up
    def _check(self):
        TABLE.check({v.name: getattr(self, v.name) for v in TABLE if v.causality in ("parameter", "input")})
        pa = self.p_atm
        for name in ("vacuum_stall_pressure", "p_start_vacuum") + tuple(f"p_start_{a}" for a in ACTUATORS):
            if getattr(self, name) <= -pa:
                raise ValueError(f"pneumatics.{name} = {getattr(self, name)!r} must be above -p_atm = {-pa:g} Pa")
        if self.p_start_vacuum < self.vacuum_stall_pressure:
            raise ValueError(f"pneumatics.p_start_vacuum = {self.p_start_vacuum!r} Pa is below the pump's stall "
                             f"pressure vacuum_stall_pressure = {self.vacuum_stall_pressure!r} Pa")
        if self.p_firm <= self.p_contact:
            raise ValueError(f"pneumatics.p_firm = {self.p_firm!r} must be above p_contact = {self.p_contact!r} Pa")
        for side in ("supply", "exhaust"):
            b = getattr(self, f"valve_b_{side}")
            if b >= self.valve_r_laminar:
                raise ValueError(f"pneumatics.valve_b_{side} = {b!r} must be below valve_r_laminar = "
                                 f"{self.valve_r_laminar!r}: the laminar line starts above the critical ratio "
                                 f"(ISO 6358-1:2013), otherwise the flow function jumps")
        if (self.valve_delay_on > 0.0) != (self.valve_delay_off > 0.0):
            raise ValueError(f"pneumatics.valve_delay_on = {self.valve_delay_on!r} s and valve_delay_off = "
                             f"{self.valve_delay_off!r} s: give both delays (a real coil) or neither (an ideal valve)")

    def initialize(self, start_time: float = 0.0) -> None:
        self._check()
        self.pwm_mode = int(self.pwm_mode)
        self.sensor_seed = int(self.sensor_seed)
        self.sensor_variant = int(self.sensor_variant)
        self.sensor_adc_bits = int(self.sensor_adc_bits)
        pa, ta = float(self.p_atm), float(self.T_ambient)
        self._pa = pa
        self._rho_a = pa / (R_AIR * ta)
        self._inv_n = 1.0 / self.n_poly
        self._texp = 0.5 * (1.0 - self._inv_n)  # sqrt(T_a / T_chamber) = (p_atm / p)^texp
        tfac = RHO0 * math.sqrt(T0 / ta)
        self._k_sup = self.valve_C_supply * tfac
        self._k_exh = self.valve_C_exhaust * tfac
        rl = self.valve_r_laminar
        self._lam_sup = (self.valve_b_supply, rl) + laminar_coefficients(self.valve_b_supply, rl)
        self._lam_exh = (self.valve_b_exhaust, rl) + laminar_coefficients(self.valve_b_exhaust, rl)
        self._cap_s = self.supply_volume / (R_AIR * ta)
        self._cap_v = self.vacuum_volume / (R_AIR * ta)
        self._compl = (self.compliance_rear, self.compliance_central, self.compliance_front)
        self._phi, self._pcol = float(self.collapsed_volume_fraction), float(self.collapse_pressure)
        self._v0 = (self.V0_rear, self.V0_central, self.V0_front)
        self._e = float(self.elongation)
        self._vbase = [self.V0_rear, self._central_base(self._e), self.V0_front]
        ps = pa + self.supply_stall_pressure
        pv = pa + self.p_start_vacuum
        self._p = [pa + self.p_start_rear, pa + self.p_start_central, pa + self.p_start_front]
        self._y = [ps, pv] + [self.chamber_mass(j, self._p[j]) for j in range(3)]
        self._pumped = [0.0, 0.0]
        self._stiff = self._stiffness_bounds()
        self._nsub_cache = {}
        # the batch engine's C forms of _rk4, _three_pressures, _step_end (``orchestrator/batch_kernels.py``), if any
        self._rk4_arrays = self._three_arrays = self._end_arrays = self._duty_arrays = self._reading_arrays = None
        self._resolved_arrays = None  # and of _resolved_substeps
        # valves: first-order coil with one threshold (PWM state of resolved mode)
        self._tau, self._ith = coil_threshold(self.valve_delay_on, self.valve_delay_off)
        self._period = 1.0 / self.pwm_frequency
        self._carrier = carrier_start()  # next period, per valve its coil current and two latest open intervals
        # sensors: the part's range
        rng = float(self.sensor_range)
        self._sens = (-rng if self.sensor_variant == 0 else 0.0, rng)
        # contact lag and sensors
        self._z = [self._load_share(self._p[0] - pa), self._load_share(self._p[2] - pa)]
        self._rng = random.Random(self.sensor_seed)
        self._sample_count = math.floor(start_time * self.sensor_rate + 1e-9)
        self.mdot_rear = self.mdot_central = self.mdot_front = 0.0
        self.duty_eff_rear = self.duty_eff_central = self.duty_eff_front = 0.0
        self.substeps = 0
        self._outputs()
        self._sample()

    def _central_base(self, e: float) -> float:
        v0 = self.V0_central
        v = v0 + self.area_central * e
        return select(v > V_FLOOR * v0, v, V_FLOOR * v0)

    def _stiffness_bounds(self):
        """Largest |eigenvalue| factors: (static part, central gain) of the linearised network (Gershgorin)."""
        a_s = self._lam_sup[2]
        a_e = self._lam_exh[2]
        # the chambers' temperature (polytropic) raises k by at most (p_atm / p_V)^texp; p_V >= stall
        tmax = (self._pa / (self._pa + self.vacuum_stall_pressure)) ** self._texp
        g_sup = self._k_sup * (1.0 + a_s) * tmax
        g_exh = self._k_exh * (1.0 + a_e) * tmax
        g_ch = max(g_sup, g_exh)
        pmax = self._pa + max(self.supply_stall_pressure, self.p_start_rear, self.p_start_central,
                              self.p_start_front, 0.0)
        phi = min(1.0, self._phi) if self._pcol > 0.0 else 1.0
        rho_over_p = self._rho_a * (pmax / self._pa) ** self._inv_n / pmax * self._inv_n * phi
        lam_s = (self.supply_free_flow / self.supply_stall_pressure + 3.0 * g_sup) / self._cap_s
        lam_v = (self.vacuum_free_flow * (1.0 / -self.vacuum_stall_pressure + 1.0 / self._pa)
                 + 3.0 * g_exh) / self._cap_v
        lam_ext = g_ch / (rho_over_p * min(self.V0_rear, self.V0_front))
        return max(lam_s, lam_v, lam_ext), g_ch / rho_over_p

    def _n_substeps(self, h: float) -> int:
        lam_static, gain = self._stiff
        return self._n_for(h, max(lam_static, gain / self._vbase[1]))

    def _n_for(self, h: float, lam: float) -> int:
        key = (h, round(lam, 3))
        n = self._nsub_cache.get(key)
        if n is None:
            n = max(1, math.ceil(h / self.max_substep - 1e-9), math.ceil(2.0 * lam * h / RK4_LIMIT - 1e-9))
            if self.pwm_mode == RESOLVED:
                n = max(n, math.ceil(h * self.pwm_frequency * PWM_SUBSTEPS - 1e-9))
            if len(self._nsub_cache) > 256:
                self._nsub_cache.clear()
            self._nsub_cache[key] = n
        return n

    # ------------------------------------------------------------ physics helpers
    def _load_share(self, p_gauge: float) -> float:
        return load_share(p_gauge, self.p_contact, self.p_firm)

    def chamber_volume(self, j: int, p: float) -> float:
        """Volume (m3) of chamber j at absolute pressure p (stretching above p_atm, collapsing below)."""
        return chamber_volume(p, self._vbase[j], self._compl[j], self._pa, self._phi, self._pcol)

    def chamber_mass(self, j: int, p: float) -> float:
        """Air mass (kg) in chamber j at absolute pressure p, with the current volume."""
        return self._rho_a * (p / self._pa) ** self._inv_n * self.chamber_volume(j, p)

    def effective_duty(self, d):
        """Mean valve-open fraction for a constant duty d (a float or an array): the coil's periodic
        steady state.

        Over one period T the coil current rises as ``1 - (1 - i0) e^(-t/tau)`` for ``d T`` and decays
        as ``i1 e^(-t/tau)`` for ``(1 - d) T``; periodic: ``i1 = (1 - a) / (1 - a b)``, ``i0 = b i1``
        with ``a = e^(-d T/tau)``, ``b = e^(-(1-d) T/tau)``.  The valve is open while ``i > i_th``,
        from ``t_open = tau ln((1 - i0)/(1 - i_th))`` to ``t_close = d T + tau ln(i1/i_th)``.
        """
        return effective_duty(d, self._tau, self._ith, self._period)

    def chamber_pressure(self, j: int, m: float, guess: float = 0.0) -> float:
        """Absolute pressure of chamber j holding air mass m (inverse of ``chamber_mass``)."""
        return _pressure_of_mass(m, self._vbase[j], self._compl[j], self._pa, self._rho_a, self.n_poly,
                                 self._inv_n, guess, self._phi, self._pcol)

    def _rebalance_central(self, e_new: float) -> None:
        """Move the central volume to elongation e_new at constant air mass."""
        self._vbase[1] = self._central_base(e_new)
        self._e = e_new
        self._p[1] = self.chamber_pressure(1, self._y[3], self._p[1])

    # ------------------------------------------------------------ step
    def _batch_preamble(self, h: float):
        """For a batch of points (array states): the central volume moved to each point's elongation
        and the common substep count, or None where the points would need different substep counts
        (the batch engine then steps each point by itself, ``orchestrator/batch_events.py``)."""
        e_new = self.elongation
        changed = e_new != self._e
        vb1 = select(changed, self._central_base(e_new), self._vbase[1])
        lam_static, gain = self._stiff
        if any_(gain / vb1 > lam_static):
            return None
        if any_(changed):
            self._vbase[1] = vb1
            self._e = select(changed, e_new, self._e)
            self._p[1] = select(changed, self.chamber_pressure(1, self._y[3], self._p[1]), self._p[1])
        return self._n_for(h, lam_static)

    def _network_constants(self):
        """The arguments of ``_rk4`` after the state, the fractions and the guesses (the volumes,
        compliances, gas constants, valve and pump coefficients), in its order."""
        pa = self._pa
        bs, rls, as_, cs = self._lam_sup
        be, rle, ae, ce = self._lam_exh
        vb0, vb1, vb2 = self._vbase
        c0, c1, c2 = self._compl
        return (vb0, vb1, vb2, c0, c1, c2, pa, self._rho_a, self.n_poly, self._inv_n, self._texp, self._phi,
                self._pcol, self._k_sup, self._k_exh, bs, rls, as_, cs, be, rle, ae, ce, self.supply_stall_pressure,
                -self.vacuum_stall_pressure, self.supply_free_flow, self.vacuum_free_flow / pa, 1.0 / self._cap_s,
                1.0 / self._cap_v)

    def step(self, t: float, h: float):
        """One macro step; the float form of ``_step`` for one point (the FMU), ``_step`` itself for a
        batch of points held in arrays (``orchestrator/batch.py``; returns False where the points
        need different substep counts)."""
        if is_scalar(self._y[0]):
            return self._step_float(t, h)
        return self._step(t, h)

    def _step(self, t: float, h: float):
        """The plant's equations, written once: elementwise, so that the same code steps floats (as its
        float form, ``_step_float``) and arrays over a batch of points."""
        batch = not is_scalar(self._y[0])
        if batch:
            n = self._batch_preamble(h)
            if n is None:
                return False
        else:
            if self.elongation != self._e:
                self._rebalance_central(float(self.elongation))
            n = self._n_substeps(h)
        hs = h / n
        resolved = self.pwm_mode == RESOLVED
        if not resolved:
            duties = (self.duty_rear, self.duty_central, self.duty_front, self._tau, self._ith, self._period)
            if batch and self._duty_arrays is not None:
                fr = self._duty_arrays(*duties)
            else:
                fr = _three_duties(*duties)
        args = self._network_constants()
        vb0, vb1, vb2, c0, c1, c2, pa, rho_a, n_poly, inv_n = args[:10]
        phi, pcol = args[11:13]
        pg = self._p  # pressure guesses for the Newton solves (updated in place)
        rk4 = self._rk4_arrays if batch else None  # and its pressures, _three_arrays, and end, _end_arrays
        ps, pv, m0, m1, m2 = self._y
        g0, g1, g2 = pg
        m_start = (m0, m1, m2)
        if resolved:  # substep by substep, each with its open fractions from the carrier: one call
            carrier = (self.duty_rear, self.duty_central, self.duty_front, self._period, self._tau, self._ith)
            if rk4 is None:
                out = _resolved_substeps(n, t, hs, ps, pv, m0, m1, m2, g0, g1, g2, 0.0, 0.0, *self._carrier,
                                         *carrier, *args)
            else:  # its C form over the batch (``orchestrator/batch_kernels.py``)
                out = self._resolved_arrays(n, t, hs, ps, pv, m0, m1, m2, g0, g1, g2, 0.0, 0.0, *self._carrier,
                                            *carrier, *args)
            if any_(out[29] > 0.0):
                raise RuntimeError(f"pneumatics: resolved PWM at t = {t!r} s: a valve's open interval was "
                                   f"dropped from the carrier's two slots (substep {hs!r} s longer than the "
                                   f"carrier period {self._period!r} s?)")
            ps, pv, m0, m1, m2, g0, g1, g2, q_in, q_out = out[:10]
            fsum = out[10:13]
            self._carrier = list(out[13:29])
        else:  # all the substeps in one call: the open fractions hold over the step (averaged PWM)
            f0, f1, f2 = fr
            fsum = [0.0, 0.0, 0.0]
            for _ in range(n):
                fsum[0] += f0
                fsum[1] += f1
                fsum[2] += f2
            if rk4 is None:
                ps, pv, m0, m1, m2, g0, g1, g2, q_in, q_out = _rk4(
                    n, hs, ps, pv, m0, m1, m2, f0, f1, f2, g0, g1, g2, 0.0, 0.0, *args)
            else:  # the same function's C form over the batch (``orchestrator/batch.py``)
                ps, pv, m0, m1, m2, g0, g1, g2, q_in, q_out = rk4(
                    n, hs, ps, pv, m0, m1, m2, f0, f1, f2, g0, g1, g2, 0.0, 0.0, *args)
        self._y = [ps, pv, m0, m1, m2]
        self._pumped[0] = self._pumped[0] + q_in  # not in place: may be an array the outputs share
        self._pumped[1] = self._pumped[1] + q_out
        three = (m0, m1, m2, vb0, vb1, vb2, c0, c1, c2, pa, rho_a, n_poly, inv_n, g0, g1, g2, phi, pcol)
        if rk4 is None:
            pg[0], pg[1], pg[2] = _three_pressures(*three)
        else:
            pg[0], pg[1], pg[2] = self._three_arrays(*three)
        self.duty_eff_rear, self.duty_eff_central, self.duty_eff_front = (fsum[0] / n, fsum[1] / n, fsum[2] / n)
        self.substeps = n
        end = (ps, pv, m0, m1, m2, pg[0], pg[1], pg[2], self._z[0], self._z[1], m_start[0], m_start[1], m_start[2], h,
               pa, self.contact_time_constant, self.p_contact, self.p_firm, self._cap_s, self._cap_v,
               self.area_central, self.area_central_vacuum, self.mu_low, self.mu_high)
        if rk4 is None:
            out = _step_end(*end)
        else:
            out = self._end_arrays(*end)
        self.mdot_rear, self.mdot_central, self.mdot_front, self._z[0], self._z[1] = out[:5]
        self._set_outputs(out[5:])
        count = math.floor((t + h) * self.sensor_rate + 1e-9)
        if count > self._sample_count:
            self._sample_count = count
            self._sample()
        return None

    _step_float = float_form(_step)

    # ------------------------------------------------------------ outputs
    def _outputs(self) -> None:
        y, p = self._y, self._p
        self._set_outputs(_output_values(y[0], y[1], p[0], p[1], p[2], self._z[0], self._z[1], self._pa, self._cap_s,
                                         self._cap_v, self.area_central, self.area_central_vacuum, self.mu_low,
                                         self.mu_high))

    def _set_outputs(self, values) -> None:
        """The outputs from ``_output_values`` and the state (the masses, the pumped air)."""
        y = self._y
        (self.p_supply, self.p_vacuum, self.p_rear, self.p_central, self.p_front, self.m_air_supply, self.m_air_vacuum,
         self.f_a, self.mu1, self.mu2) = values
        self.m_air_rear, self.m_air_central, self.m_air_front = y[2], y[3], y[4]
        self.m_pumped_in, self.m_pumped_out = self._pumped

    def sensor_limits(self):
        """(lowest, highest) gauge pressure the sensor can report (its output at the rails)."""
        lo, hi = self._sens
        bits = self.sensor_adc_bits
        top = (1.0 - 1.0 / (1 << bits)) if bits > 0 else 1.0
        return sensor_pressure(0.0, lo, hi), sensor_pressure(top, lo, hi)

    def _noisy(self, p_gauge):
        """The gauge pressure the sensor sees: plus its noise (one draw from the generator)."""
        if self.sensor_noise > 0.0:
            return p_gauge + self._rng.gauss(0.0, self.sensor_noise)  # not in place: may be an array
        return p_gauge

    def read_sensor(self, p_gauge: float) -> float:
        """One ASDX reading of a gauge pressure (draws noise from the generator)."""
        lo, hi = self._sens
        return _reading(self._noisy(p_gauge), lo, hi, self.sensor_adc_bits)

    def _sample(self) -> None:
        """The three sensors read (their noise drawn in the order rear, central, front)."""
        p0, p1, p2 = self._noisy(self.p_rear), self._noisy(self.p_central), self._noisy(self.p_front)
        lo, hi = self._sens
        if self._reading_arrays is not None and not is_scalar(p0):  # a batch: the C form
            meas = self._reading_arrays(p0, p1, p2, lo, hi, self.sensor_adc_bits)
        else:
            meas = _three_readings(p0, p1, p2, lo, hi, self.sensor_adc_bits)
        self.p_rear_meas, self.p_central_meas, self.p_front_meas = meas
