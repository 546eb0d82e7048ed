"""Friction dynamics of the crawler's body (paper Section III, Fig. 2 and Fig. 3), for n masses.

The paper's body (``n = 2``): state ``x = [x1, v1, x2, v2]``, inputs ``u = [f_a, f1, f2]``::

    m1 v1' = -k (x1 - x2) - c (v1 - v2) - f_a - f1
    m2 v2' =  k (x1 - x2) + c (v1 - v2) + f_a - f2

i.e. ``x' = A x + B1 u`` with the paper's ``A`` and ``B1`` (eq. (2), (6)).  With ``n`` masses
(``WormDynamics(n)``, the ``worm_dynamics_n<N>`` FMUs) link ``j`` (spring ``k``, damper ``c``,
actuator force ``f_a<j>``) joins masses ``j`` and ``j + 1`` and acts on them with
``s_j - f_aj`` and ``-s_j + f_aj``, ``s_j = -k (x_j - x_j+1) - c (v_j - v_j+1)``; state
``[x1, v1, .., xn, vn]``, inputs ``[f_a1 .. f_a(n-1), f1 .. fn]``.  For ``n = 2`` every operation is
the two-mass model's, in the same order (bit-identical results, ``tests/test_nseg_identity.py``).
Friction follows eq. (5), ``f_i = sign(v_i) mu_i m_i g``, with the signs of
``B1`` so that it opposes motion (the Fig. 2 caption's sign remark says the
opposite; ``B1`` is what the equations use, and so does this model).

Two friction laws (parameter ``friction_model``):

``paper`` (1)
    the literal loop of Fig. 3: the friction of each step comes from the sign
    of the velocity at the start of the step (sign(0) = 0), then the exact ZOH
    map ``x[n+1] = Ad x[n] + Bd u[n]`` advances the state.  At 1 kHz a mass that
    should stick chatters around v = 0.
``coulomb`` (0)
    true stick-slip, solved inside the step: a mass at rest stays exactly at
    rest while the force needed to hold it is within ``mu m g``; a sliding mass
    that comes to rest inside the step stops there (the stop time is found by
    root finding on the exact solution, then the rest of the step continues
    in the new mode), and a stuck mass breaks away when the holding force
    exceeds ``mu m g``.  Each mode's linear dynamics is integrated exactly
    (ZOH), so with constant inputs the result does not depend on the step.
    Events are looked for at the end of each step and, where ``omega h`` of
    the body exceeds 0.2 (steps above ~4.5 ms for Section III's body), also
    inside it at points ``omega dt <= 0.2`` apart; only a grazing contact that
    crosses zero and returns between two such points is not seen.  Checked
    step-independent to ~1e-14 m from 1 ms to 50 ms (omega h ~ 2) in the tests;
    far beyond (omega h ~ 4) simultaneous stops of a symmetric body can still
    be resolved in the wrong order.

Plain Python, standard library only: this module ships inside the FMU.
"""
from __future__ import annotations

import math
from itertools import accumulate, repeat
from operator import attrgetter, mul, truediv

from fmus.common.elementwise import (as_int, dual, float_form, logical_and, logical_not, logical_or, select,
                                     sign, take)
from fmus.common.linalg import norm1, zoh
from fmus.worm_dynamics.variables import link_name, table

COULOMB, PAPER = 0, 1
_MAX_EVENTS = 256  # stick/slip events per step; more raises (fmi2Error) instead of dropping the rest
_ZENO = 1e-3  # a mass that starts from rest and stops within this fraction of the step: it sticks
_DENSE = 0.2  # omega h above which a coulomb step also checks for events inside the step


_sign = sign  # float or array (the batch engine steps many sweep points at once in paper mode)


@dual
def _slide(v, applied, limit, release):
    """(direction, stuck, friction) of one mass at the start of a segment (elementwise): a moving mass
    keeps its direction, a released one takes the release direction, one at rest sticks while the
    applied force is within the limit and else starts in the direction of the force; its friction
    input is 0 while stuck, else ``direction * limit``.  Floats go to its float form (``dual``: the
    masks as plain branches), arrays (a batch) to this source."""
    moving, released = v != 0.0, release != 0.0
    stuck = logical_and(logical_not(logical_or(moving, released)), abs(applied) <= limit)
    direction = select(moving, _sign(v), select(released, release, select(stuck, 0.0, _sign(applied))))
    return direction, stuck, select(stuck, 0.0, direction * limit)


@dual
def _friction_limit(mu, m, g, position, boundary, scale_0, scale_1):
    """mu m g of one mass times the surface factor under it (``scale_0`` before ``boundary``)."""
    return mu * m * g * select(position < boundary, scale_0, scale_1)


@dual
def _link_forces(xa, va, xb, vb, fa, k, c):
    """The forces of one link (spring k, damper c, actuator fa) on the masses it joins, (back on the
    first, forward on the second).  Arithmetic only: its float form takes arrays too."""
    s = -k * (xa - xb) - c * (va - vb)
    return s - fa, -s + fa


@dual
def _event(stuck, direction, applied, limit, v):
    """Has one mass an event by the end of a segment: a stuck one breaks away, a sliding one reverses?"""
    return select(stuck, abs(applied) > limit, direction * v < 0.0)


@dual
def _contact(v, applied, limit):
    """(f, stuck) of one mass at rest or sliding: the holding force of a stuck mass, the friction of a sliding one."""
    _, stuck, friction = _slide(v, applied, limit, 0.0)
    return select(stuck, applied, friction), stuck


@dual
def _add_mass(num, den, m, x):
    """One more mass in the centre of mass's sums: (num + m x, den + m)."""
    return num + m * x, den + m


@dual
def _pair_modes(x1, v1, x2, v2, f_a, mu1, mu2, m1, m2, k, c, g, body_length, boundary, scale_0, scale_1):
    """Two masses at the start of a coulomb step: their friction limits, then each one's (direction,
    stuck, friction) (``WormDynamics.friction_limits``, ``_applied``, ``_slide``)."""
    l1 = _friction_limit(mu1, m1, g, x1, boundary, scale_0, scale_1)
    l2 = _friction_limit(mu2, m2, g, body_length + x2, boundary, scale_0, scale_1)
    p1, p2 = _link_forces(x1, v1, x2, v2, f_a, k, c)
    s1, st1, u1 = _slide(v1, p1, l1, 0.0)
    s2, st2, u2 = _slide(v2, p2, l2, 0.0)
    return l1, l2, s1, st1, u1, s2, st2, u2


@dual
def _pair_segment(x1, v1, x2, v2, f_a, k, c, m1, m2, h, omega, l1, l2, s1, st1, u1, s2, st2, u2,
                  a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23, a30, a31, a32, a33, b00, b01, b02,
                  b10, b11, b12, b20, b21, b22, b30, b31, b32):
    """The two-mass coulomb step as one segment in the modes at its start, with the ZOH map ``(a, b)``
    of their friction pattern: the state ``x+ = a x + b u`` (every row summed left to right, as
    ``_advance_function`` writes it out for the FMU), whether an event falls inside the step (or the
    step is long enough to look inside it: then only ``_step_coulomb`` gives the step), the contact
    outputs at the end (``_contact_outputs``) and x_cm, elongation (``_outputs``)."""
    y0 = a00 * x1 + a01 * v1 + a02 * x2 + a03 * v2 + b00 * f_a + b01 * u1 + b02 * u2
    y1 = a10 * x1 + a11 * v1 + a12 * x2 + a13 * v2 + b10 * f_a + b11 * u1 + b12 * u2
    y2 = a20 * x1 + a21 * v1 + a22 * x2 + a23 * v2 + b20 * f_a + b21 * u1 + b22 * u2
    y3 = a30 * x1 + a31 * v1 + a32 * x2 + a33 * v2 + b30 * f_a + b31 * u1 + b32 * u2
    q1, q2 = _link_forces(y0, y1, y2, y3, f_a, k, c)
    e1 = _event(st1, s1, q1, l1, y1)
    e2 = _event(st2, s2, q2, l2, y3)
    f1, stuck1 = _contact(y1, q1, l1)
    f2, stuck2 = _contact(y3, q2, l2)
    num, den = _add_mass(m1 * y0, m1, m2, y2)
    needs = select(e1, True, select(e2, True, h * omega > _DENSE))  # e1 or e2 or a long step
    return y0, y1, y2, y3, needs, f1, f2, stuck1, stuck2, num / den, y2 - y0


@dual
def _of_pattern(stuck1, stuck2, p0, p1, p2, p3):
    """The value of the friction pattern (bit 0: mass 1 stuck, bit 1: mass 2) among p0 .. p3."""
    return select(stuck1, select(stuck2, p3, p1), select(stuck2, p2, p0))


def _coulomb_pair_arrays(*args):
    """``_coulomb_pair`` on arrays (its numpy form): each element's pattern's coefficients by ``take``
    (one array operation instead of the 28 ``_of_pattern``), then the same two functions."""
    (x1, v1, x2, v2, f_a, mu1, mu2, m1, m2, k, c, g, body_length, boundary, scale_0, scale_1, h, omega) = args[:18]
    coefficients = args[18:]
    l1, l2, s1, st1, u1, s2, st2, u2 = _pair_modes(x1, v1, x2, v2, f_a, mu1, mu2, m1, m2, k, c, g, body_length,
                                                   boundary, scale_0, scale_1)
    pattern = select(st1, 1, 0) + select(st2, 2, 0)
    chosen = take(pattern, [coefficients[28 * p:28 * p + 28] for p in range(4)])
    return _pair_segment(x1, v1, x2, v2, f_a, k, c, m1, m2, h, omega, l1, l2, s1, st1, u1, s2, st2, u2, *chosen)


@dual(arrays=_coulomb_pair_arrays)
def _coulomb_pair(x1, v1, x2, v2, f_a, mu1, mu2, m1, m2, k, c, g, body_length, boundary, scale_0, scale_1, h, omega,
                  a0_00, a0_01, a0_02, a0_03, a0_10, a0_11, a0_12, a0_13, a0_20, a0_21, a0_22, a0_23, a0_30,
                  a0_31, a0_32, a0_33, b0_00, b0_01, b0_02, b0_10, b0_11, b0_12, b0_20, b0_21, b0_22, b0_30,
                  b0_31, b0_32, a1_00, a1_01, a1_02, a1_03, a1_10, a1_11, a1_12, a1_13, a1_20, a1_21, a1_22,
                  a1_23, a1_30, a1_31, a1_32, a1_33, b1_00, b1_01, b1_02, b1_10, b1_11, b1_12, b1_20, b1_21,
                  b1_22, b1_30, b1_31, b1_32, a2_00, a2_01, a2_02, a2_03, a2_10, a2_11, a2_12, a2_13, a2_20,
                  a2_21, a2_22, a2_23, a2_30, a2_31, a2_32, a2_33, b2_00, b2_01, b2_02, b2_10, b2_11, b2_12,
                  b2_20, b2_21, b2_22, b2_30, b2_31, b2_32, a3_00, a3_01, a3_02, a3_03, a3_10, a3_11, a3_12,
                  a3_13, a3_20, a3_21, a3_22, a3_23, a3_30, a3_31, a3_32, a3_33, b3_00, b3_01, b3_02, b3_10,
                  b3_11, b3_12, b3_20, b3_21, b3_22, b3_30, b3_31, b3_32):
    """One coulomb step of the two-mass body without its events, elementwise: ``(x1, v1, x2, v2,
    needs_events, f1, f2, stuck1, stuck2, x_cm, elongation)``.  Where ``needs_events`` holds, an event
    falls inside the step (or it is long enough to look inside it) and only ``_step_coulomb`` gives the
    step; elsewhere these are what ``_step_coulomb``, ``_contact_outputs`` and ``_outputs`` give.
    ``a<p>_<r><j>``, ``b<p>_<r><j>``: the ZOH map ``(Ad, Bd)`` of friction pattern p for the step h
    (``WormDynamics._discrete``), chosen per element by the pattern at the start.  The batch engine
    calls its C form (``orchestrator/batch_kernels.py``)."""
    l1, l2, s1, st1, u1, s2, st2, u2 = _pair_modes(x1, v1, x2, v2, f_a, mu1, mu2, m1, m2, k, c, g, body_length,
                                                   boundary, scale_0, scale_1)
    return _pair_segment(
        x1, v1, x2, v2, f_a, k, c, m1, m2, h, omega, l1, l2, s1, st1, u1, s2, st2, u2,
        _of_pattern(st1, st2, a0_00, a1_00, a2_00, a3_00),
        _of_pattern(st1, st2, a0_01, a1_01, a2_01, a3_01),
        _of_pattern(st1, st2, a0_02, a1_02, a2_02, a3_02),
        _of_pattern(st1, st2, a0_03, a1_03, a2_03, a3_03),
        _of_pattern(st1, st2, a0_10, a1_10, a2_10, a3_10),
        _of_pattern(st1, st2, a0_11, a1_11, a2_11, a3_11),
        _of_pattern(st1, st2, a0_12, a1_12, a2_12, a3_12),
        _of_pattern(st1, st2, a0_13, a1_13, a2_13, a3_13),
        _of_pattern(st1, st2, a0_20, a1_20, a2_20, a3_20),
        _of_pattern(st1, st2, a0_21, a1_21, a2_21, a3_21),
        _of_pattern(st1, st2, a0_22, a1_22, a2_22, a3_22),
        _of_pattern(st1, st2, a0_23, a1_23, a2_23, a3_23),
        _of_pattern(st1, st2, a0_30, a1_30, a2_30, a3_30),
        _of_pattern(st1, st2, a0_31, a1_31, a2_31, a3_31),
        _of_pattern(st1, st2, a0_32, a1_32, a2_32, a3_32),
        _of_pattern(st1, st2, a0_33, a1_33, a2_33, a3_33),
        _of_pattern(st1, st2, b0_00, b1_00, b2_00, b3_00),
        _of_pattern(st1, st2, b0_01, b1_01, b2_01, b3_01),
        _of_pattern(st1, st2, b0_02, b1_02, b2_02, b3_02),
        _of_pattern(st1, st2, b0_10, b1_10, b2_10, b3_10),
        _of_pattern(st1, st2, b0_11, b1_11, b2_11, b3_11),
        _of_pattern(st1, st2, b0_12, b1_12, b2_12, b3_12),
        _of_pattern(st1, st2, b0_20, b1_20, b2_20, b3_20),
        _of_pattern(st1, st2, b0_21, b1_21, b2_21, b3_21),
        _of_pattern(st1, st2, b0_22, b1_22, b2_22, b3_22),
        _of_pattern(st1, st2, b0_30, b1_30, b2_30, b3_30),
        _of_pattern(st1, st2, b0_31, b1_31, b2_31, b3_31),
        _of_pattern(st1, st2, b0_32, b1_32, b2_32, b3_32))


_ADVANCE = {}
_KITS = {}


class _Kit:
    """Getters and the unrolled ZOH map of an n-mass body, shared by its instances.  Not kept in an
    instance: the FMU's state (fmi2GetFMUstate, fmi2SerializeFMUstate) is a deep copy and a pickle of
    the instance's attributes, and a generated function does not pickle."""

    def __init__(self, n: int):
        masses = range(1, n + 1)
        self.state = attrgetter(*[name for i in masses for name in (f"x{i}", f"v{i}")])
        self.x = attrgetter(*[f"x{i}" for i in masses])
        self.m = attrgetter(*[f"m{i}" for i in masses])
        self.mu = attrgetter(*[f"mu{i}" for i in masses])
        self.forces = attrgetter(*[link_name("f_a", j, n) for j in range(1, n)]) if n > 2 else None
        self.advance = _advance_function(2 * n, 2 * n, 2 * n - 1)


def _kit(n: int) -> _Kit:
    k = _KITS.get(n)
    if k is None:
        k = _KITS[n] = _Kit(n)
    return k


def _advance_function(rows: int, n_x: int, n_u: int):
    """``x[n+1] = Ad x + Bd u`` for these sizes, unrolled: every row one expression summed left to right,
    ``Ad[r][0] x[0] + .. + Bd[r][-1] u[-1]``, as the two-mass model wrote it out (so N = 2 rounds the same)."""
    f = _ADVANCE.get((rows, n_x, n_u))
    if f is None:
        terms = lambda r: " + ".join([f"ad[{r}][{j}] * x[{j}]" for j in range(n_x)]  # noqa: E731
                                     + [f"bd[{r}][{j}] * u[{j}]" for j in range(n_u)])
        src = "def advance(d, x, u):\n    ad, bd = d\n    return [\n" + \
              "".join(f"        {terms(r)},\n" for r in range(rows)) + "    ]\n"
        scope = {}
        exec(compile(src, f"<worm_dynamics advance {rows}x{n_x}+{n_u}>", "exec"), scope)  # noqa: S102
        f = _ADVANCE[(rows, n_x, n_u)] = scope["advance"]
    return f


class WormDynamics:
    """The body model for ``n`` masses (default 2, the paper's). Attributes are the variables of ``table(n)``."""

    def __init__(self, n: int = 2):
        self.n = n
        self.table = table(n)
        for v in self.table:
            setattr(self, v.name, v.start if v.start is not None else 0)
        self._disc = {}
        self.events = 0  # number of stick/slip events handled (diagnostics)
        masses, links = range(1, n + 1), range(1, n)
        self._x_names = [f"x{i}" for i in masses]
        self._v_names = [f"v{i}" for i in masses]
        self._state_names = [name for i in masses for name in (f"x{i}", f"v{i}")]
        self._fa_names = [link_name("f_a", j, n) for j in links]
        self._el_names = [link_name("elongation", j, n) for j in links]
        self._f_names = [f"f{i}" for i in masses]
        self._stuck_names = [f"stuck{i}" for i in masses]
        self._zero_stuck = dict.fromkeys(self._stuck_names, 0)

    def _advance(self, d, x, u):
        """``x[n+1] = Ad x + Bd u`` (``d = (Ad, Bd)``), the unrolled map of the n-mass kit (the batch
        engine's body, ``orchestrator/batch.py``, brings its own on stacked rows)."""
        return _kit(self.n).advance(d, x, u)

    # ------------------------------------------------------------ set-up
    def matrices(self):
        """Continuous-time A (2n x 2n) and B1 (2n x (2n - 1)); for n = 2 the paper's A (4x4) and B1 (4x3)."""
        n, k, c = self.n, self.k, self.c
        m = [getattr(self, f"m{i}") for i in range(1, n + 1)]
        a = [[0.0] * (2 * n) for _ in range(2 * n)]
        b = [[0.0] * (2 * n - 1) for _ in range(2 * n)]
        for i in range(n):
            a[2 * i][2 * i + 1] = 1.0
            links = (i > 0) + (i < n - 1)  # links joined to mass i: 1 at the ends, 2 inside
            a[2 * i + 1][2 * i] = -k / m[i] if links == 1 else -links * k / m[i]
            a[2 * i + 1][2 * i + 1] = -c / m[i] if links == 1 else -links * c / m[i]
            for j in (i - 1, i + 1):  # neighbours
                if 0 <= j < n:
                    a[2 * i + 1][2 * j] = k / m[i]
                    a[2 * i + 1][2 * j + 1] = c / m[i]
            if i < n - 1:  # link i pushes mass i back
                b[2 * i + 1][i] = -1.0 / m[i]
            if i > 0:  # link i - 1 pushes mass i forward
                b[2 * i + 1][i - 1] = 1.0 / m[i]
            b[2 * i + 1][n - 1 + i] = -1.0 / m[i]  # friction on mass i
        return a, b

    def _mode_matrices(self, pattern: int):
        """A, B with the rows of stuck masses zeroed (bit i: mass i + 1 stuck)."""
        a, b = self.matrices()
        width = 2 * self.n - 1
        for i in range(self.n):
            if pattern >> i & 1:
                for r in (2 * i, 2 * i + 1):
                    a[r] = [0.0] * (2 * self.n)
                    b[r] = [0.0] * width
        return a, b

    def _mode(self, pattern: int):
        """The mode matrices of a friction pattern, computed when first needed (2^n patterns)."""
        mats = self._modes.get(pattern)
        if mats is None:
            mats = self._modes[pattern] = self._mode_matrices(pattern)
        return mats

    def initialize(self, start_time: float = 0.0) -> None:
        tbl = self.table
        tbl.check({v.name: getattr(self, v.name) for v in tbl if v.causality in ("parameter", "input")})
        self.friction_model = int(self.friction_model)
        for i in range(1, self.n + 1):
            setattr(self, f"x{i}", float(getattr(self, f"x{i}_start")))
            setattr(self, f"v{i}", float(getattr(self, f"v{i}_start")))
        self._modes = {}
        self._disc = {}
        # the fastest oscillation of the body: with omega h above this, events are also looked for
        # inside a step (a velocity may cross zero and come back within it).  Two masses: exact,
        # k (1/m1 + 1/m2); a chain: at most twice the largest k (1/m_j + 1/m_j+1) (Gershgorin on the
        # links' Gram matrix), and the same bound for the damping term
        m = [getattr(self, f"m{i}") for i in range(1, self.n + 1)]
        w = max(1.0 / m[j] + 1.0 / m[j + 1] for j in range(self.n - 1))
        if self.n > 2:
            w = 2.0 * w
        self._omega = math.sqrt(self.k * w + (self.c * w) ** 2)
        x = self._state()
        if self.friction_model == PAPER:
            for name, v, lim in zip(self._f_names, self._v_names, self.friction_limits()):
                setattr(self, name, _sign(getattr(self, v)) * lim)
            for name in self._stuck_names:
                setattr(self, name, 0)
        else:
            self._contact_outputs(x, self._forces(), self.friction_limits())
        self._outputs()

    def _discrete(self, pattern: int, h: float):
        key = (pattern, h)
        d = self._disc.get(key)
        if d is None:
            if len(self._disc) > 64:
                self._disc.clear()
            a, b = self._mode(pattern)
            ad, bd = zoh(a, b, h)
            d = (tuple(map(tuple, ad)), tuple(map(tuple, bd)))
            self._disc[key] = d
        return d

    def coulomb_pair_arguments(self, h: float):
        """The arguments of ``_coulomb_pair`` for a coulomb step of h of this two-mass body (floats, or
        arrays over the points of a batch): its state, inputs, parameters and the ZOH maps of its four
        friction patterns (``_discrete``, each ``Ad`` then ``Bd`` row by row)."""
        key = ("pair", h)
        coefficients = self._disc.get(key)
        if coefficients is None:
            coefficients = tuple(v for p in range(4) for d in self._discrete(p, h) for row in d for v in row)
            self._disc[key] = coefficients
        return (self.x1, self.v1, self.x2, self.v2, self.f_a, self.mu1, self.mu2, self.m1, self.m2, self.k, self.c,
                self.g, self.body_length, self.surface_boundary, self.surface_scale_0, self.surface_scale_1, h,
                self._omega) + coefficients

    # ------------------------------------------------------------- helpers
    def _state(self):
        return list(_kit(self.n).state(self))

    def _set_state(self, x) -> None:
        self.__dict__.update(zip(self._state_names, x))

    def _forces(self):
        """The actuator forces, link by link."""
        get = _kit(self.n).forces
        return [self.f_a] if get is None else list(get(self))

    def friction_limits(self):
        """mu_i m_i g times the surface factor under each mass, at the current state."""
        g, bl = self.g, self.body_length
        bound, s0, s1 = self.surface_boundary, self.surface_scale_0, self.surface_scale_1
        kit = _kit(self.n)
        mu, m, x = kit.mu(self), kit.m(self), kit.x(self)
        # the float form (no dispatch per mass) wherever the surface choice is one branch: positions
        # and boundary floats (the FMU; the rest may be arrays, the float form's arithmetic takes them)
        floats = type(bound) is float and all(type(v) is float for v in x)
        limit = _friction_limit.float_form if floats else _friction_limit
        out = [limit(mu[0], m[0], g, x[0], bound, s0, s1)]
        for i in range(1, self.n):
            at = bl if i == 1 else i * bl
            out.append(limit(mu[i], m[i], g, at + x[i], bound, s0, s1))
        return out

    def _applied(self, x, fa):
        """Non-friction forces on each mass (springs, dampers, actuators)."""
        n, k, c = self.n, self.k, self.c
        out = [None] * n
        link = _link_forces.float_form  # arithmetic only: floats or arrays
        for j in range(n - 1):
            back, fwd = link(x[2 * j], x[2 * j + 1], x[2 * j + 2], x[2 * j + 3], fa[j], k, c)
            out[j] = back if out[j] is None else out[j] + back
            out[j + 1] = fwd
        return out

    def _outputs(self):
        kit = _kit(self.n)
        m, x = kit.m(self), kit.x(self)
        num, den = m[0] * x[0], m[0]
        add = _add_mass.float_form  # arithmetic only: floats or arrays
        for i in range(1, self.n):
            num, den = add(num, den, m[i], x[i])
        self.x_cm = num / den
        self.__dict__.update(zip(self._el_names, [x[j + 1] - x[j] for j in range(self.n - 1)]))

    # --------------------------------------------------------------- step
    def step(self, t: float, h: float) -> None:
        if self.friction_model == PAPER:
            self._step_paper(h)
        else:
            self._step_coulomb(h)
        self._outputs()

    def _step_paper(self, h: float) -> None:
        x = self._state()
        limits = self.friction_limits()
        f = [_sign(x[2 * i + 1]) * limits[i] for i in range(self.n)]
        y = self._advance(self._discrete(0, h), x, self._forces() + f)
        self._set_state(y)
        self.__dict__.update(zip(self._f_names, f))
        self.__dict__.update(self._zero_stuck)

    def _step_coulomb(self, h: float) -> None:
        n = self.n
        x = self._state()
        fa = self._forces()
        limits = self.friction_limits()
        remaining = h
        release = [0.0] * n
        hold = [False] * n
        slide = _slide.float_form
        app_x = None  # the applied forces at x, when known (for the contact outputs)
        for _ in range(_MAX_EVENTS):
            app = self._applied(x, fa)
            # a mass that stopped at once after starting to slide sits at the edge of its friction
            # cone with the applied force turning back inside: it sticks (else it would start and stop
            # again and again, a Zeno chatter; a real breakaway is still found by the stuck segment)
            dirs, stuck, friction = [0.0] * n, [True] * n, [0.0] * n
            pattern = 0
            for i in range(n):
                if not hold[i]:
                    dirs[i], stuck[i], friction[i] = slide(x[2 * i + 1], app[i], limits[i], release[i])
                if stuck[i]:
                    pattern |= 1 << i
            release = [0.0] * n
            hold = [False] * n
            u = tuple(fa) + tuple(friction)
            evaluate = None
            if remaining == h:
                y = self._advance(self._discrete(pattern, h), x, u)
            else:
                evaluate = self._solution(*self._mode(pattern), x, u, remaining, pattern)
                y = evaluate(remaining)
            flags, app_y = self._event_flags_float(y, fa, dirs, stuck, limits)
            events = self._events(flags, app_y, dirs, stuck) if True in flags else None
            if not events and remaining * self._omega > _DENSE:
                # long segment: a velocity may cross zero and come back inside it; look inside,
                # at points no further apart than omega dt = _DENSE
                evaluate = evaluate or self._solution(*self._mode(pattern), x, u, remaining, pattern)
                n_look = math.ceil(remaining * self._omega / _DENSE)
                for j in range(1, n_look):
                    flags, app_j = self._event_flags_float(evaluate(remaining * j / n_look), fa, dirs, stuck, limits)
                    if True in flags:
                        events = self._events(flags, app_j, dirs, stuck)
                        break
            if not events:
                x, app_x = y, app_y
                break
            if evaluate is None:
                evaluate = self._solution(*self._mode(pattern), x, u, remaining, pattern)
            tau, which = self._first_event(evaluate, fa, dirs, stuck, limits, remaining, events)
            started_at_rest = [x[2 * i + 1] == 0.0 for i in range(n)]
            x = evaluate(tau)
            self.events += 1
            i, kind = which
            if kind == "stop":
                x[2 * i + 1] = 0.0
                hold[i] = started_at_rest[i] and tau <= _ZENO * h
            else:  # breakaway: slide in the direction of the applied force
                release[i] = _sign(self._applied(x, fa)[i]) or dirs[i] or 1.0
            remaining -= tau
            if remaining <= 1e-12 * h:
                break
        else:  # never drop the rest of a step silently
            raise ValueError(f"more than {_MAX_EVENTS} stick/slip events inside one step of {h:g} s (the "
                             f"masses chatter); take a smaller communication step")
        self._set_state(x)
        self._contact_outputs(x, fa, limits, app_x)

    def _contact_outputs(self, x, fa, limits, app=None) -> None:
        """f_i, stuck_i for state x (``app``: the applied forces at x, if known): the holding force of a
        stuck mass, mu m g of a sliding one."""
        if app is None:
            app = self._applied(x, fa)
        for i, (name_f, name_s) in enumerate(zip(self._f_names, self._stuck_names)):
            f, st = _contact(x[2 * i + 1], app[i], limits[i])  # floats (the FMU) or arrays
            setattr(self, name_f, f)
            setattr(self, name_s, as_int(st))

    def _event_flags(self, y, fa, dirs, stuck, limits):
        """Per mass: has it an event by state y (a stuck mass breaks away, a sliding one reverses)?
        Elementwise; also returns the applied forces at y.  For one point ``_event_flags_float``."""
        app = self._applied(y, fa)
        flags = []
        for i in range(self.n):  # a loop, not a comprehension: the float form then makes no closure
            flags.append(_event(stuck[i], dirs[i], app[i], limits[i], y[2 * i + 1]))
        return flags, app

    _event_flags_float = float_form(_event_flags)

    @staticmethod
    def _events(flags, app, dirs, stuck):
        """The events that ``_event_flags`` found (one point), as a list of (mass, kind, direction)."""
        return [(i, "breakaway", _sign(app[i])) if stuck[i] else (i, "stop", dirs[i])
                for i, flag in enumerate(flags) if flag]

    def _first_event(self, evaluate, fa, dirs, stuck, limits, remaining, events):
        """Earliest event time in (0, remaining] by bracketing and Illinois regula falsi."""
        best = (remaining, (events[0][0], events[0][1]))
        # every event any mass could have, not only those seen at the end of the segment: over a
        # long segment (a coarse step) another one may come first and be undone by the end
        found = {i for i, _, _ in events}
        candidates = list(events) + [(i, "breakaway" if stuck[i] else "stop", 0.0 if stuck[i] else dirs[i])
                                     for i in range(self.n) if i not in found and (stuck[i] or dirs[i])]
        for i, kind, sgn in candidates:
            if kind == "stop":  # only the mass's velocity: its row of the solution alone
                def g(tau, r=2 * i + 1, s=sgn):
                    return s * evaluate.row(tau, r)
            elif sgn:
                def g(tau, i=i, s=sgn):
                    return limits[i] - s * self._applied(evaluate(tau), fa)[i]
            else:
                def g(tau, i=i):
                    return limits[i] - abs(self._applied(evaluate(tau), fa)[i])
            tau = _root(g, 0.0, remaining, max(8, math.ceil(remaining * self._omega / _DENSE)))
            if tau < best[0]:
                best = (tau, (i, kind))
        return best

    def _solution(self, a, b, x, u, horizon, pattern=None):
        """x(tau), 0 <= tau <= horizon, for constant u: the exact solution.

        Summed as its Taylor series x + sum tau^n/n! A^(n-1) (A x + B u) with
        enough terms for round-off accuracy (rows of stuck masses stay exactly
        constant), or by the ZOH exponential where the series would need too many.
        """
        bu = [sum(bij * uj for bij, uj in zip(row, u)) for row in b]
        r = norm1(a) * horizon
        if r < 8.0:
            n_terms, term = 1, r
            while term > 1e-18 and n_terms < 60:
                n_terms += 1
                term *= r / n_terms
            terms = []
            d = [sum(aij * xj for aij, xj in zip(row, x)) + bu[r_] for r_, row in enumerate(a)]
            for _ in range(n_terms):
                terms.append(d)
                d = [sum(map(mul, row, d)) for row in a]

            cols = list(zip(*terms))  # row r of every term
            counts = range(1, len(terms) + 1)

            def evaluate(tau):
                return _series(x, cols, counts, tau)

            def row(tau, r):
                return _series_row(x[r], cols[r], _coefficients(counts, tau))
        else:
            # a long horizon (a coarse step): exact states at nodes dt apart (one ZOH exponential for
            # all of them), and the same Taylor series from the node below tau; one matrix exponential
            # per segment instead of one per evaluation (root finding evaluates dozens of times)
            # nodes a fixed dt apart (dt norm1(A) = 4), so that their exponential is computed once per
            # friction pattern and reused by every later segment
            dt = 4.0 / norm1(a)
            k_nodes = max(1, int(horizon / dt))
            key = (pattern, "nodes")
            ad, bd = self._disc.get(key) or self._disc.setdefault(key, zoh(a, b, dt)) if pattern is not None \
                else zoh(a, b, dt)
            nodes = [list(x)]
            for _ in range(k_nodes):
                xn = nodes[-1]
                nodes.append([sum(p * q for p, q in zip(ad[i], xn)) + sum(p * q for p, q in zip(bd[i], u))
                              for i in range(len(xn))])
            rl = norm1(a) * dt
            n_terms, term = 1, rl
            while term > 1e-18 and n_terms < 60:
                n_terms += 1
                term *= rl / n_terms
            cache = {}

            def node_terms(k):
                t = cache.get(k)
                if t is None:
                    xk = nodes[k]
                    d = [sum(aij * xj for aij, xj in zip(row, xk)) + bu[i] for i, row in enumerate(a)]
                    t = []
                    for _ in range(n_terms):
                        t.append(d)
                        d = [sum(map(mul, row, d)) for row in a]
                    t = cache[k] = list(zip(*t))  # row r of every term
                return t

            counts = range(1, n_terms + 1)

            def evaluate(tau):
                k = min(k_nodes, max(0, int(tau / dt)))
                s_ = tau - k * dt
                if s_ == 0.0:
                    return list(nodes[k])
                return _series(nodes[k], node_terms(k), counts, s_)

            def row(tau, r):
                k = min(k_nodes, max(0, int(tau / dt)))
                s_ = tau - k * dt
                if s_ == 0.0:
                    return nodes[k][r]
                return _series_row(nodes[k][r], node_terms(k)[r], _coefficients(counts, s_))
        evaluate.row = row  # one component of x(tau): what evaluate(tau)[r] is, computed alone
        return evaluate


def _coefficients(counts, tau):
    """The Taylor coefficients tau^n/n! for n in ``counts`` (1, 2, ...), as ``c_n = c_(n-1) (tau / n)``."""
    return list(accumulate(map(truediv, repeat(tau), counts), mul))  # c_1 = tau / 1, then c_(n-1) * (tau / n)


def _series_row(acc, col, cs):
    """One row of ``_series``: ``acc + c_1 d_1 + c_2 d_2 + ...`` summed in the order of n."""
    for cn, dn in zip(cs, col):
        acc += cn * dn
    return acc


def _series(x, cols, counts, tau):
    """``x + sum_n tau^n/n! d_n`` row by row (``cols[r]``: row r of d_1, d_2, ...)."""
    cs = _coefficients(counts, tau)
    return [_series_row(acc, col, cs) for acc, col in zip(x, cols)]


def _root(g, lo: float, hi: float, n: int = 8) -> float:
    """First time in (lo, hi] where g goes from >= 0 to < 0, scanning n points for the bracket."""
    prev_t, prev_g = lo, g(lo)
    for j in range(1, n + 1):
        t = lo + (hi - lo) * j / n
        gt = g(t)
        if gt < 0.0:
            a, ga, b_, gb = prev_t, prev_g, t, gt
            break
        prev_t, prev_g = t, gt
    else:
        return hi
    if ga <= 0.0:  # touched zero at the bracket start (e.g. a mass starting from rest)
        return a if a > lo else a + 1e-3 * (b_ - a)
    side = 0
    for _ in range(100):
        c = (a * gb - b_ * ga) / (gb - ga)
        gc = g(c)
        if gc >= 0.0:
            a, ga = c, gc
            if side == 1:
                gb *= 0.5
            side = 1
        else:
            b_, gb = c, gc
            if side == -1:
                ga *= 0.5
            side = -1
        if gc == 0.0:
            return c
        if b_ - a <= 1e-15 * max(1.0, hi):
            break
    return b_
