"""The two-mass body's coulomb step with its stick-slip events, in the subset ``fmus.common.c_form``
translates: the batch engine's event steps in C.

A coulomb step of the body (``fmus.worm_dynamics.model.WormDynamics._step_coulomb``) is one ZOH map
where no mass starts or stops sliding inside it (``_coulomb_pair``: the batch engine's C form, every
point every step); where one does (a stick-slip event), the FMU finds the event's time by root
finding on the exact solution (its Taylor series), changes the friction mode and goes on with the
rest of the step.  The batch engine redid those steps point by point with that scalar code (~200 us
each; with the resolved PWM carrier's ripple, the largest part of a 32-point batch step).
``pair_events`` is the same algorithm for two masses, written with the elementwise primitives on
named floats instead of the FMU's lists and closures, so that its C form runs the event steps of
all the points that have one in one call.  The FMU keeps its own code (general in n, fast in Python);
this is a second spelling of that algorithm, not of the physics (the equations come from the
model's duals: ``_slide``, ``_event``, ``_contact``, ``_link_forces``, ``_friction_limit``), and it is
used only where it gives ``_step_coulomb``'s bits.

Operation for operation in ``_step_coulomb``'s order:
  * the friction limits at the step's start (``friction_limits``); each segment's modes by ``_slide``
    (a mass held after a Zeno stop, a released one's direction); the pattern's mode matrices
    (``matrices`` with a stuck mass's rows zero: ``_mode_matrices``); the first segment's end from
    the ZOH map (given: ``_coulomb_pair``'s ``y0 .. y3``), a later segment's from ``_solution``'s
    Taylor series (``norm1(A) horizon < 8``), whose terms ``A^(n-1) (A x + B u)`` are recomputed at
    each evaluation instead of kept in a list (the same products, so the same values), every sum as
    Python's ``sum`` makes it (``0.0 + p0 + p1 + ...``, left to right);
  * the event flags (``_event``); ``_first_event``'s candidates in its order (the flagged masses,
    then the others that could have an event) with its three ``g``; ``_root``'s bracket scan (its 8
    points: ``max(8, ceil(remaining omega / _DENSE))`` is 8 whenever ``h omega <= _DENSE``) and its
    Illinois regula falsi; the stop (velocity zero, the Zeno hold) or the breakaway (the release
    direction); the remaining time;
  * the contact outputs (``_contact_outputs``), ``x_cm`` and ``elongation`` (``_outputs``).

Where ``_step_coulomb`` would take a branch this does not spell out it says so (``fallback``) and the
batch engine gives that point's step to the scalar code, as before: a step with ``h omega > _DENSE``
(the FMU then also looks for events inside a segment), a segment with ``norm1(A) horizon >= 8`` (the
FMU's node-based series), a later segment as long as the whole step, more than ``_MAX_EVENTS``
events (the FMU raises).  ``orchestrator/batch_kernels.py: body_events()`` compiles it and checks it
against ``_step_coulomb`` itself on the event steps of a stick-slip run before the batch engine
uses it (so a Python whose float ``sum`` rounds otherwise, e.g. 3.12's compensated sum, is refused
there, and the batch keeps the scalar code); ``tests/test_pair_events.py`` compares the two on
thousands of event steps.
"""
from __future__ import annotations

from fmus.common.elementwise import dual, select, sign
from fmus.worm_dynamics.model import (_DENSE, _MAX_EVENTS, _ZENO, _add_mass, _contact, _event, _friction_limit,
                                      _link_forces, _slide)

_N_SCAN = 8       # _root's bracket scan (its minimum: the count whenever h omega <= _DENSE)
_SERIES_R = 8.0   # norm1(A) horizon below which _solution sums its series from the segment's start
_TERMS_MAX = 60   # its Taylor terms at most


@dual
def _mode(st1, st2, k, c, m1, m2):
    """The pattern's A (4 x 4) and B (4 x 3), row by row: ``WormDynamics.matrices()`` for two masses
    with a stuck mass's two rows zero (``_mode_matrices``)."""
    return (0.0, select(st1, 0.0, 1.0), 0.0, 0.0,
            select(st1, 0.0, -k / m1), select(st1, 0.0, -c / m1), select(st1, 0.0, k / m1), select(st1, 0.0, c / m1),
            0.0, 0.0, 0.0, select(st2, 0.0, 1.0),
            select(st2, 0.0, k / m2), select(st2, 0.0, c / m2), select(st2, 0.0, -k / m2), select(st2, 0.0, -c / m2),
            0.0, 0.0, 0.0,
            select(st1, 0.0, -1.0 / m1), select(st1, 0.0, -1.0 / m1), 0.0,
            0.0, 0.0, 0.0,
            select(st2, 0.0, 1.0 / m2), 0.0, select(st2, 0.0, -1.0 / m2))


@dual
def _row(a0, a1, a2, a3, d0, d1, d2, d3):
    """``sum(map(mul, row, d))``: Python's float sum, from 0."""
    return 0.0 + a0 * d0 + a1 * d1 + a2 * d2 + a3 * d3


@dual
def _first_term(x0, x1, x2, x3, u0, u1, u2, st1, st2, k, c, m1, m2):
    """``A x + B u`` as ``_solution`` sums it: ``sum(A[r] x) + sum(B[r] u)``."""
    (a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23, a30, a31, a32, a33,
     b00, b01, b02, b10, b11, b12, b20, b21, b22, b30, b31, b32) = _mode(st1, st2, k, c, m1, m2)
    return (_row(a00, a01, a02, a03, x0, x1, x2, x3) + (0.0 + b00 * u0 + b01 * u1 + b02 * u2),
            _row(a10, a11, a12, a13, x0, x1, x2, x3) + (0.0 + b10 * u0 + b11 * u1 + b12 * u2),
            _row(a20, a21, a22, a23, x0, x1, x2, x3) + (0.0 + b20 * u0 + b21 * u1 + b22 * u2),
            _row(a30, a31, a32, a33, x0, x1, x2, x3) + (0.0 + b30 * u0 + b31 * u1 + b32 * u2))


@dual
def _series_length(st1, st2, k, c, m1, m2, horizon):
    """(``_solution``'s number of Taylor terms, whether it sums the series from the start: ``r < 8``)
    for ``r = norm1(A) horizon``; ``norm1`` the largest column sum of |A| (``linalg.norm1``)."""
    (a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23, a30, a31, a32, a33,
     b00, b01, b02, b10, b11, b12, b20, b21, b22, b30, b31, b32) = _mode(st1, st2, k, c, m1, m2)
    col = 0.0 + abs(a00) + abs(a10) + abs(a20) + abs(a30)
    norm = col
    col = 0.0 + abs(a01) + abs(a11) + abs(a21) + abs(a31)
    if col > norm:
        norm = col
    col = 0.0 + abs(a02) + abs(a12) + abs(a22) + abs(a32)
    if col > norm:
        norm = col
    col = 0.0 + abs(a03) + abs(a13) + abs(a23) + abs(a33)
    if col > norm:
        norm = col
    r = norm * horizon
    if not r < _SERIES_R:
        return 0, False
    n_terms = 1
    term = r
    for _ in range(_TERMS_MAX - 1):  # while term > 1e-18 and n_terms < 60
        if not term > 1e-18:
            break
        n_terms += 1
        term *= r / n_terms
    return n_terms, True


@dual
def _series(tau, n_terms, x0, x1, x2, x3, d0, d1, d2, d3, st1, st2, k, c, m1, m2):
    """x(tau) of the segment from x with first term d: ``x + sum_n tau^n/n! d_n``, ``d_(n+1) = A d_n``,
    the coefficients ``c_n = c_(n-1) (tau / n)`` (``_coefficients``), each row summed in n's order
    (``_series_row``)."""
    (a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23, a30, a31, a32, a33,
     b00, b01, b02, b10, b11, b12, b20, b21, b22, b30, b31, b32) = _mode(st1, st2, k, c, m1, m2)
    r0 = x0
    r1 = x1
    r2 = x2
    r3 = x3
    cn = tau / 1
    for j in range(_TERMS_MAX):  # n_terms of them (a float in the C form: range() takes ints only)
        if j >= n_terms:
            break
        if j > 0:
            cn = cn * (tau / (j + 1))
        r0 += cn * d0
        r1 += cn * d1
        r2 += cn * d2
        r3 += cn * d3
        d0, d1, d2, d3 = (_row(a00, a01, a02, a03, d0, d1, d2, d3), _row(a10, a11, a12, a13, d0, d1, d2, d3),
                          _row(a20, a21, a22, a23, d0, d1, d2, d3), _row(a30, a31, a32, a33, d0, d1, d2, d3))
    return r0, r1, r2, r3


@dual
def _g(tau, breakaway, first, s, limit, n_terms, x0, x1, x2, x3, d0, d1, d2, d3, st1, st2, f_a, k, c, m1, m2):
    """``_first_event``'s ``g`` of a candidate (mass 1 if ``first``, else mass 2) at tau: a stop's
    ``s v(tau)``, a breakaway's ``limit - s applied(tau)`` (``s`` not zero) or ``limit - |applied(tau)|``."""
    y0, y1, y2, y3 = _series(tau, n_terms, x0, x1, x2, x3, d0, d1, d2, d3, st1, st2, k, c, m1, m2)
    if not breakaway:
        return s * select(first, y1, y3)
    back, fwd = _link_forces(y0, y1, y2, y3, f_a, k, c)
    applied = select(first, back, fwd)
    if s != 0.0:
        return limit - s * applied
    return limit - abs(applied)


@dual
def _root(hi, breakaway, first, s, limit, n_terms, x0, x1, x2, x3, d0, d1, d2, d3, st1, st2, f_a, k, c, m1, m2):
    """``_root(g, 0.0, hi, 8)``: the first time in (0, hi] where ``_g`` goes from >= 0 to < 0."""
    lo = 0.0
    prev_t = lo
    prev_g = _g(lo, breakaway, first, s, limit, n_terms, x0, x1, x2, x3, d0, d1, d2, d3, st1, st2, f_a, k, c, m1, m2)
    found = False
    a = 0.0
    ga = 0.0
    b = 0.0
    gb = 0.0
    for j in range(1, _N_SCAN + 1):
        t = lo + (hi - lo) * j / _N_SCAN
        gt = _g(t, breakaway, first, s, limit, n_terms, x0, x1, x2, x3, d0, d1, d2, d3, st1, st2, f_a, k, c, m1, m2)
        if gt < 0.0:
            a, ga, b, gb = prev_t, prev_g, t, gt
            found = True
            break
        prev_t, prev_g = t, gt
    if not found:
        return hi
    if ga <= 0.0:  # touched zero at the bracket's start
        return a if a > lo else a + 1e-3 * (b - a)
    side = 0
    for _ in range(100):
        cc = (a * gb - b * ga) / (gb - ga)
        gc = _g(cc, breakaway, first, s, limit, n_terms, x0, x1, x2, x3, d0, d1, d2, d3, st1, st2, f_a, k, c, m1, m2)
        if gc >= 0.0:
            a, ga = cc, gc
            if side == 1:
                gb *= 0.5
            side = 1
        else:
            b, gb = cc, gc
            if side == -1:
                ga *= 0.5
            side = -1
        if gc == 0.0:
            return cc
        if b - a <= 1e-15 * (hi if hi > 1.0 else 1.0):  # max(1.0, hi)
            break
    return b


def pair_events(x1, v1, x2, v2, f_a, mu1, mu2, m1, m2, k, c, g, body_length, boundary, scale_0, scale_1, h, omega,
                y0, y1, y2, y3):
    """One coulomb step of the two-mass body with its events, from the state x at the step's start
    (``y0 .. y3``: the end of its first segment, the ZOH map of the modes at the start, as
    ``_coulomb_pair`` gives it): ``(x1, v1, x2, v2, f1, f2, stuck1, stuck2, x_cm, elongation, events,
    fallback)``, what ``_step_coulomb``, ``_contact_outputs`` and ``_outputs`` give, unless
    ``fallback`` (then only ``_step_coulomb`` gives the step; see the module's docstring)."""
    l1 = _friction_limit(mu1, m1, g, x1, boundary, scale_0, scale_1)
    l2 = _friction_limit(mu2, m2, g, body_length + x2, boundary, scale_0, scale_1)
    remaining = h
    release1 = 0.0
    release2 = 0.0
    hold1 = False
    hold2 = False
    events = 0
    fallback = h * omega > _DENSE
    done = False
    have_app = False
    q1 = 0.0
    q2 = 0.0
    for step in range(_MAX_EVENTS):
        if fallback:
            break
        p1, p2 = _link_forces(x1, v1, x2, v2, f_a, k, c)
        s1 = 0.0
        st1 = True
        u1 = 0.0
        if not hold1:
            s1, st1, u1 = _slide(v1, p1, l1, release1)
        s2 = 0.0
        st2 = True
        u2 = 0.0
        if not hold2:
            s2, st2, u2 = _slide(v2, p2, l2, release2)
        release1 = 0.0
        release2 = 0.0
        hold1 = False
        hold2 = False
        series = False
        n_terms = 0
        d0 = 0.0
        d1 = 0.0
        d2 = 0.0
        d3 = 0.0
        if remaining == h:
            if step > 0:  # a later segment as long as the step: the FMU takes that pattern's ZOH map
                fallback = True
                break
            z0, z1, z2, z3 = y0, y1, y2, y3
        else:
            n_terms, series = _series_length(st1, st2, k, c, m1, m2, remaining)
            if not series:
                fallback = True
                break
            d0, d1, d2, d3 = _first_term(x1, v1, x2, v2, f_a, u1, u2, st1, st2, k, c, m1, m2)
            z0, z1, z2, z3 = _series(remaining, n_terms, x1, v1, x2, v2, d0, d1, d2, d3, st1, st2, k, c, m1, m2)
        a1, a2 = _link_forces(z0, z1, z2, z3, f_a, k, c)
        e1 = _event(st1, s1, a1, l1, z1)
        e2 = _event(st2, s2, a2, l2, z3)
        if not (e1 != 0.0 or e2 != 0.0):  # (the duals' results are doubles in C: compared, not or-ed)
            x1, v1, x2, v2 = z0, z1, z2, z3
            q1, q2 = a1, a2
            have_app = True
            done = True
            break
        if not series:
            n_terms, series = _series_length(st1, st2, k, c, m1, m2, remaining)
            if not series:
                fallback = True
                break
            d0, d1, d2, d3 = _first_term(x1, v1, x2, v2, f_a, u1, u2, st1, st2, k, c, m1, m2)
        # _first_event: the flagged masses first, then the others that could have an event
        best = remaining
        best_first = e1
        best_breakaway = st1 if e1 else st2
        if e1:
            tau = _root(remaining, st1, True, sign(a1) if st1 else s1, l1, n_terms, x1, v1, x2, v2, d0, d1, d2, d3,
                        st1, st2, f_a, k, c, m1, m2)
            if tau < best:
                best, best_first, best_breakaway = tau, True, st1
        if e2:
            tau = _root(remaining, st2, False, sign(a2) if st2 else s2, l2, n_terms, x1, v1, x2, v2, d0, d1, d2, d3,
                        st1, st2, f_a, k, c, m1, m2)
            if tau < best:
                best, best_first, best_breakaway = tau, False, st2
        if not e1 and (st1 != 0.0 or s1 != 0.0):
            tau = _root(remaining, st1, True, 0.0 if st1 else s1, l1, n_terms, x1, v1, x2, v2, d0, d1, d2, d3,
                        st1, st2, f_a, k, c, m1, m2)
            if tau < best:
                best, best_first, best_breakaway = tau, True, st1
        if not e2 and (st2 != 0.0 or s2 != 0.0):
            tau = _root(remaining, st2, False, 0.0 if st2 else s2, l2, n_terms, x1, v1, x2, v2, d0, d1, d2, d3,
                        st1, st2, f_a, k, c, m1, m2)
            if tau < best:
                best, best_first, best_breakaway = tau, False, st2
        rest1 = v1 == 0.0
        rest2 = v2 == 0.0
        x1, v1, x2, v2 = _series(best, n_terms, x1, v1, x2, v2, d0, d1, d2, d3, st1, st2, k, c, m1, m2)
        events += 1
        if not best_breakaway:  # a stop
            if best_first:
                v1 = 0.0
                hold1 = rest1 and best <= _ZENO * h
            else:
                v2 = 0.0
                hold2 = rest2 and best <= _ZENO * h
        else:  # a breakaway: slide in the direction of the applied force (or the last, or forward)
            b1, b2 = _link_forces(x1, v1, x2, v2, f_a, k, c)
            if best_first:
                release1 = select(sign(b1) != 0.0, sign(b1), select(s1 != 0.0, s1, 1.0))
            else:
                release2 = select(sign(b2) != 0.0, sign(b2), select(s2 != 0.0, s2, 1.0))
        remaining -= best
        if remaining <= 1e-12 * h:
            done = True
            break
    if not done:
        fallback = True  # more than _MAX_EVENTS events: the FMU raises
    if not have_app:
        q1, q2 = _link_forces(x1, v1, x2, v2, f_a, k, c)
    f1, stuck1 = _contact(v1, q1, l1)
    f2, stuck2 = _contact(v2, q2, l2)
    num, den = _add_mass(m1 * x1, m1, m2, x2)
    return x1, v1, x2, v2, f1, f2, stuck1, stuck2, num / den, x2 - x1, events, fallback
