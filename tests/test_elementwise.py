"""``fmus.common.elementwise.float_form``: the FMU's float path made from the elementwise source.

Checked against the elementwise function itself on arrays (element by element, bit for bit), for
laziness (only the branch taken is evaluated, as a hand-written ``if`` would), for tracebacks that
point at the source's own lines, and for what it refuses.
"""
import math
import subprocess
import sys
import textwrap
import traceback
from pathlib import Path

import numpy as np
import pytest

from fmus.common import elementwise as ew
from fmus.common.elementwise import (any_, cos, errors_ignored, exp, expm1, float_form, floor, log, logical_and,
                                     logical_not, logical_or, power, select, sin, sqrt)

ROOT = Path(__file__).resolve().parents[1]


def _law(x, y):
    """A branchy law written with the primitives: every rewrite rule appears once."""
    with errors_ignored():
        r = select(x > 0.0, sqrt(y / x), select(x < -1.0, -y, 0.5 * y))
    inside = logical_and(x > -2.0, logical_not(logical_or(y > 3.0, x == 0.25)))
    if any_(inside):
        r = select(inside, r + 1.0, r)
    return r, inside


_law_float = float_form(_law)


def test_float_form_equals_the_elementwise_function_element_by_element():
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(-3, 3, 400), [0.0, -0.0, 0.25, -1.0, -2.0, 1e-300]])
    y = np.concatenate([rng.uniform(0, 4, 400), [1.0, 1.0, 1.0, 2.0, 2.0, 1e-300]])
    with ew.quiet_numpy():
        r_arr, in_arr = _law(x, y)
    for j in range(len(x)):
        r, inside = _law_float(float(x[j]), float(y[j]))
        assert type(r) is float and type(inside) is bool
        assert r.hex() == float(r_arr[j]).hex(), (x[j], y[j])
        assert inside == bool(in_arr[j])


def test_float_form_is_lazy_where_the_elementwise_one_is_not():
    # x = 0: the elementwise form computes y / x for every element (a masked-out lane); the float
    # form must not evaluate the branch it does not take, so no ZeroDivisionError
    assert _law_float(0.0, 1.0) == (1.5, True)
    with pytest.raises(ZeroDivisionError):
        _law(0.0, 1.0)  # the elementwise form on plain floats: select's arguments are evaluated first


def test_float_form_has_no_primitive_calls_left():
    names = set(_law_float.__code__.co_names)
    assert not names & {"select", "logical_and", "logical_or", "logical_not", "any_", "errors_ignored", "sqrt"}, names
    assert _law_float.__code__.co_freevars == ("_ff_math_sqrt",)  # math.sqrt itself, from a closure cell
    assert _law_float.__closure__[0].cell_contents is math.sqrt


def _transcendental(x, y):
    return power(x, y) + exp(-x) + log(x) + expm1(y) + sin(x) + cos(y) + floor(y * 10.0)


def test_math_primitives_become_math_calls_and_pow():
    f = float_form(_transcendental)
    assert not set(f.__code__.co_names) & {"power", "exp", "log", "expm1", "sin", "cos", "floor"}, f.__code__.co_names
    rng = np.random.default_rng(5)
    for x, y in zip(rng.uniform(0.1, 5.0, 200).tolist(), rng.uniform(-2.0, 2.0, 200).tolist()):
        assert f(x, y).hex() == _transcendental(x, y).hex()


@ew.dual
def _dual_inner(x, k):
    return select(x > 0.0, k * sqrt(x), -x)


def _calls_dual(x):
    return _dual_inner(x, 2.0) + 1.0


def test_a_dual_dispatches_and_float_forms_call_its_float_form_directly():
    assert _dual_inner(4.0, 2.0) == 4.0 and _dual_inner(-1.0, 2.0) == 1.0  # the float form: lazy sqrt
    with ew.quiet_numpy():
        arr = _dual_inner(np.array([4.0, -1.0]), 2.0)
    assert arr.tolist() == [4.0, 1.0]
    f = float_form(_calls_dual)
    assert f.__code__.co_freevars == ("_ff_dual__dual_inner",)
    assert f.__closure__[0].cell_contents is _dual_inner.float_form
    assert f(4.0) == 5.0 and f(-3.0) == 4.0


def _raises(x):
    a = x * 2.0
    return select(x > 0.0, math.log(a - 10.0), 0.0)  # the line a traceback must name


def test_traceback_names_the_source_line():
    f = float_form(_raises)
    with pytest.raises(ValueError) as info:
        f(1.0)
    frame = traceback.extract_tb(info.tb)[-1]
    assert frame.filename == __file__
    assert frame.lineno == _raises.__code__.co_firstlineno + 2
    assert "math.log(a - 10.0)" in frame.line


def test_methods_and_nested_defs():
    class Model:
        def step(self, x):
            def inner(v, s):
                return select(v > 0.0, s * v, -v)
            return inner(x, self.scale)

        step_float = float_form(step)
        scale = 3.0

    m = Model()
    assert m.step_float(2.0) == 6.0 and m.step_float(-2.0) == 2.0
    assert Model.step_float.__qualname__.endswith("step.float_form")


def test_refusals_are_clear():
    k = 2.0

    def closes(x):
        return select(x > 0.0, k, 0.0)

    with pytest.raises(TypeError, match="closes over k"):
        float_form(closes)
    namespace = {}
    exec("def f(x):\n    return x\n", {"select": select}, namespace)
    with pytest.raises(OSError, match="no source for f"):
        float_form(namespace["f"])


def test_a_different_select_is_left_alone(tmp_path):
    # only the names bound to this module's primitives are rewritten: a module's own ``select``
    # keeps its meaning (here it swaps its branches)
    mod = tmp_path / "other_select.py"
    mod.write_text(textwrap.dedent('''
        def select(c, a, b):
            return b if c else a
        def f(x):
            return select(x > 0.0, 1.0, 2.0)
    '''))
    sys.path.insert(0, str(tmp_path))
    try:
        import other_select
        assert float_form(other_select.f)(1.0) == 2.0
    finally:
        sys.path.remove(str(tmp_path))


# a Controller in pid_gait mode and a WormDynamics on the coulomb law, 3000 steps of 1 ms on floats,
# with stick-slip events, saturating PIDs, one PID without integrator and a bumpless change of kp;
# prints their final values (run with numpy blocked, and here)
_STEP_MODELS = textwrap.dedent('''
    from fmus.controller.model import PID_GAIT, Controller
    from fmus.worm_dynamics.model import COULOMB, WormDynamics

    c = Controller()
    c.mode = PID_GAIT
    c.kp_central, c.ki_central = 0.1, 0.0  # no integrator: the ki = 0 branch
    c.initialize(0.0)
    w = WormDynamics()
    w.friction_model = COULOMB
    w.initialize(0.0)
    duties = set()
    for i in range(3000):
        t = i * 1e-3
        c.p_rear_meas, c.p_central_meas, c.p_front_meas = 500.0 * (i % 40), 9000.0 + 3.0 * (i % 900), 15000.0
        c.step(t, 1e-3)
        duties.update((c.duty_rear, c.duty_central, c.duty_front))
        if i == 1500:
            c.kp_rear = 1e-3  # a bumpless change of kp
        w.f_a = 19.0 * (1.0 + (i % 1000) / 1000.0)
        w.mu1, w.mu2 = (1.0, 0.1) if (i // 500) % 2 else (0.1, 1.0)
        w.step(t, 1e-3)
    assert w.events > 10 and {0.0, 1.0} <= duties and len(duties) > 10, (w.events, sorted(duties)[:5])
    print(repr(([c.duty_rear, c.duty_central, c.duty_front, c.gait_phase, c._pids["rear"].i, c._pids["front"].i],
                [w.x1, w.v1, w.x2, w.v2, w.f1, w.f2, w.stuck1, w.stuck2, w.events])))
''')


def test_float_form_runs_without_numpy():
    # inside an FMU numpy may be missing: the float forms must neither import nor need it; the models
    # step on them (the PIDs' and the body's float paths are float forms) and end where they end with
    # numpy importable
    code = textwrap.dedent('''
        import sys
        sys.modules["numpy"] = None  # import numpy now fails
        import fmus.controller.model, fmus.pneumatics.model, fmus.worm_dynamics.model  # noqa: F401
        from fmus.common.elementwise import float_form, select, errors_ignored
    ''') + _STEP_MODELS
    runs = [subprocess.run([sys.executable, "-c", c], capture_output=True, text=True, cwd=ROOT)
            for c in (code, _STEP_MODELS)]
    for r in runs:
        assert r.returncode == 0, r.stderr
    blocked, free = (r.stdout.strip() for r in runs)
    assert blocked == free and blocked.startswith("([")


def test_pneumatics_steps_without_numpy():
    # inside an FMU numpy may be missing: the float forms must neither import nor need it
    # and a Pneumatics steps on floats (averaged and resolved PWM, real coils) without it
    code = textwrap.dedent('''
        import sys
        sys.modules["numpy"] = None  # import numpy now fails
        import fmus.controller.model, fmus.pneumatics.model, fmus.worm_dynamics.model  # noqa: F401
        from fmus.common.elementwise import float_form, select, errors_ignored
        from fmus.pneumatics.model import Pneumatics
        for mode in (0, 1):
            m = Pneumatics()
            m.pwm_mode, m.valve_delay_on, m.valve_delay_off = mode, 3e-3, 2e-3
            m.initialize(0.0)
            for i in range(60):
                m.duty_rear, m.duty_central, m.duty_front = (i % 7) / 6.0, 0.4, 1.0 if i < 30 else 0.0
                m.elongation = 1e-3 * (i % 5)
                m.step(0.01 * i, 0.01)
            assert all(type(v) is float and abs(v) < 1e6 for v in (m.p_rear, m.p_central, m.p_front, m.f_a))
            assert m.substeps >= 1 and 0.0 < m.duty_eff_central < 1.0
        assert "numpy" not in sys.modules or sys.modules["numpy"] is None
        print("ok")
    ''')
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_pneumatics_one_source_arrays_equal_the_float_forms_element_by_element():
    # the plant's dual functions on arrays whose elements take every branch (mixed within an array,
    # so the split of _pressure_of_mass too), against their float forms one element at a time
    from fmus.pneumatics import model as pm

    m = pm.Pneumatics()
    m.valve_delay_on, m.valve_delay_off = 3e-3, 2e-3
    m.initialize(0.0)
    pa, rho_a, n, inv_n, phi, pcol = m._pa, m._rho_a, m.n_poly, m._inv_n, m._phi, m._pcol
    vb, c = m._vbase[0], m._compl[0]
    rng = np.random.default_rng(11)
    pressures = np.concatenate([rng.uniform(pa - 3 * pcol, pa + 4e4, 300), [pa, pa - pcol, pa - 1.0, pa + 1.0]])
    masses = np.array([m.chamber_mass(0, float(p)) for p in pressures] + [0.0, -1e-9])
    guesses = np.concatenate([pressures * (1.0 + rng.uniform(-0.01, 0.01, len(pressures))), [pa, pa]])

    def same(arr, one, *cols):
        for j in range(len(arr)):
            want = one(*(float(v[j]) if isinstance(v, np.ndarray) else v for v in cols))
            assert float(arr[j]).hex() == float(want).hex(), (j, [v[j] if isinstance(v, np.ndarray) else v for v in cols])

    with ew.quiet_numpy():
        for rigid in (False, True):
            args = (vb, c, pa, rho_a, n, inv_n, guesses, 1.0 if rigid else phi, 0.0 if rigid else pcol)
            same(pm._pressure_of_mass(masses, *args), pm._pressure_of_mass.float_form, masses, *args)
        # the batch's stacked chambers: a compliance per element, rigid (0) and stretching mixed;
        # polytropic and isothermal
        cmix = np.where(rng.random(len(masses)) < 0.5, 0.0, c)
        for n_ in (n, 1.0):
            inv = 1.0 / n_
            ms = np.array([rho_a * (float(p) / pa) ** inv * vb for p in pressures] + [0.0, -1e-9])
            args = (vb, cmix, pa, rho_a, n_, inv, guesses, phi, pcol)
            same(pm._pressure_of_mass(ms, *args), pm._pressure_of_mass.float_form, ms, *args)
        b, rl, a, cc = m._lam_exh
        r = np.concatenate([rng.uniform(0.0, 1.0, 300), [0.0, b, rl, 1.0]])
        same(pm.flow_function(r, b, rl, a, cc), pm.flow_function.float_form, r, b, rl, a, cc)
        p1 = np.concatenate([rng.uniform(0.0, 3e5, 300), [0.0, 0.0, 1e5, 2e5]])
        p2 = np.concatenate([rng.uniform(0.0, 3e5, 300), [0.0, 1e5, 1e5, 0.0]])
        k2 = rng.uniform(1e-9, 1e-8, len(p1))
        same(pm.valve_flow_2(p1, p2, 5e-9, k2, b, rl, a, cc), pm.valve_flow_2.float_form, p1, p2, 5e-9, k2, b, rl, a, cc)
        d = np.concatenate([rng.uniform(0.0, 1.0, 300), [0.0, 1.0, 0.05, 0.99, -0.5, 1.5]])
        same(m.effective_duty(d), m.effective_duty, d)
