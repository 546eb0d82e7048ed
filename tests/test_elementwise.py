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
from fmus.common.elementwise import (any_, errors_ignored, float_form, logical_and, logical_not, logical_or,
                                     select, sqrt)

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
    assert not names & {"select", "logical_and", "logical_or", "logical_not", "any_", "errors_ignored"}, names
    assert "sqrt" in names  # other primitives stay calls (they have their own float paths)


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
