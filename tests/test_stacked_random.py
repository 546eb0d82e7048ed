"""``orchestrator.batch_stack.StackedRandom.gauss``: the batch engine's sensor noise over K generators.

Each element must be, bit for bit, what that point's own ``random.Random.gauss`` gives (the FMU's
noise), and every generator must be left in the very state its own calls would leave it (Mersenne
Twister state and ``gauss_next``: ``getstate()``), also when the generators are in different phases
(one drawn from alone, as a per-point fallback of ``orchestrator/batch_events.py`` does), for both
forms of the arithmetic (the C loop ``vector_libm.gauss_pairs`` and numpy through ``elementwise``)
and for the loop it falls back to.
"""
from __future__ import annotations

import random

import numpy as np
import pytest

from fmus.common import elementwise as ew
from fmus.common import vector_libm
from fmus.pneumatics.model import Pneumatics
from orchestrator import batch_stack
from orchestrator.batch_stack import MIN_K, StackedRandom, stack_values

FORMS = [batch_stack._pairs_c, batch_stack._pairs_elementwise]


def _pair(seeds, pairs=None):
    """(the reference generators, a StackedRandom over equal ones, its generators)."""
    ref = [random.Random(s) for s in seeds]
    mine = [random.Random(s) for s in seeds]
    stacked = StackedRandom(mine)
    if pairs is not None:
        assert stacked._pairs is not None, stacked.reason
        stacked._pairs, stacked.vectorised = pairs, True  # also below MIN_K
    return ref, stacked, mine


def _same_bits(got, want, what):
    assert isinstance(got, np.ndarray) and got.dtype == np.float64 and got.shape == (len(want),)
    assert [v.hex() for v in got.tolist()] == [v.hex() for v in want], what


def _mu_sigma(rng, k, n):
    """mu, sigma for call n: floats (also 0, negative, tiny, huge) or arrays of the K values."""
    kind = n % 5
    if kind == 0:
        return 0.0, 35.0
    if kind == 1:
        return rng.uniform(-1e5, 1e5), rng.choice([1.0, 1e-3, 0.0, -2.5, 1e12])
    if kind == 2:
        return 0.0, np.array([rng.uniform(0.0, 100.0) for _ in range(k)])
    if kind == 3:
        return np.array([rng.uniform(-3e5, 3e5) for _ in range(k)]), 7.0
    return 101325, 1  # ints, as Python promotes them


def _scalar(v, j):
    return float(v[j]) if isinstance(v, np.ndarray) else v


@pytest.mark.parametrize("pairs", FORMS, ids=lambda f: f.__name__)
@pytest.mark.parametrize("seeds", [range(1), range(5, 8), range(100, 100 + MIN_K), range(40)],
                         ids=lambda s: f"K{len(s)}")
def test_gauss_equals_each_generators_own_gauss_and_leaves_its_state(pairs, seeds):
    seeds = [s * 7919 + 13 for s in seeds]
    ref, stacked, mine = _pair(seeds, pairs)
    k = len(seeds)
    rng = random.Random(k)
    for n in range(400):
        if n % 37 == 11:  # one generator drawn alone (a per-point fallback): the phases differ
            j = rng.randrange(k)
            assert ref[j].gauss(1.0, 2.0) == mine[j].gauss(1.0, 2.0)
        if n % 53 == 20:  # a plain draw from one: its Mersenne Twister moves on, its gauss_next stays
            j = rng.randrange(k)
            assert ref[j].random() == mine[j].random()
        mu, sigma = _mu_sigma(rng, k, n)
        want = [g.gauss(_scalar(mu, j), _scalar(sigma, j)) for j, g in enumerate(ref)]
        _same_bits(stacked.gauss(mu, sigma), want, (n, mu, sigma))
        if n % 50 == 0 or n % 37 == 12:
            assert [g.getstate() for g in mine] == [g.getstate() for g in ref], n
            assert [g.gauss_next for g in mine] == [g.gauss_next for g in ref], n
    assert [g.getstate() for g in mine] == [g.getstate() for g in ref]
    assert all(a is b for a, b in zip(stacked.generators, mine))  # the very objects


@pytest.mark.parametrize("pairs", FORMS, ids=lambda f: f.__name__)
def test_gauss_in_every_mix_of_phases(pairs):
    """Every generator's phase chosen at random before each call (its gauss_next held or not), also
    all held and none held, and one generator drawn twice (in step again, but holding another normal
    than the one the stacked object wrote): the state each generator's own gauss would leave."""
    k = 24
    ref, stacked, mine = _pair(range(k), pairs)
    rng = random.Random(9)
    for n in range(300):
        mode = n % 5
        for j in range(k):
            draws = 1 if mode == 0 or (mode == 1 and rng.random() < 0.5) or (mode == 2 and j == n % k) else 0
            for _ in range(2 if mode == 3 and j == n % k else draws):
                ref[j].gauss()
                mine[j].gauss()
        want = [g.gauss(0.5, 3.0) for g in ref]
        _same_bits(stacked.gauss(0.5, 3.0), want, n)
        assert [g.getstate() for g in mine] == [g.getstate() for g in ref], n


def test_seeded_with_setstate_and_reseeded_generators():
    """A generator re-seeded or set to another's state between calls (its gauss_next cleared or
    replaced behind the stacked object's back): still each one's own gauss."""
    k = 20
    ref, stacked, mine = _pair(range(k))
    assert stacked.vectorised, stacked.reason
    for n in range(60):
        if n % 7 == 3:
            ref[2].seed(n)
            mine[2].seed(n)
        if n % 11 == 5:
            state = ref[4].getstate()
            ref[5].setstate(state)
            mine[5].setstate(state)
        want = [g.gauss(0.0, 1.0) for g in ref]
        _same_bits(stacked.gauss(0.0, 1.0), want, n)
    assert [g.getstate() for g in mine] == [g.getstate() for g in ref]


@pytest.mark.parametrize("pairs", FORMS, ids=lambda f: f.__name__)
def test_a_generator_drawn_twice_between_two_calls_holds_another_normal(pairs):
    """After a call in which all drew, one generator drawn twice alone (its held normal returned,
    a new pair drawn): all hold a normal again, but that one holds another than the one written."""
    k = 20
    ref, stacked, mine = _pair(range(k), pairs)
    for n in range(40):
        _same_bits(stacked.gauss(0.0, 1.0), [g.gauss(0.0, 1.0) for g in ref], n)
        if n % 2 == 0:  # all hold a normal now
            j = n % k
            for g in (ref[j], mine[j], ref[j], mine[j]):
                g.gauss()
    assert [g.getstate() for g in mine] == [g.getstate() for g in ref]


def test_the_plants_sensor_noise_through_stack():
    """Stacked pneumatic plants: their ``_rng`` becomes a StackedRandom over the plants' own
    generators; three noisy readings per sample, as each plant's own ``_sample`` draws them."""
    plants = []
    for j in range(MIN_K + 2):
        p = Pneumatics()
        p.sensor_seed, p.sensor_noise = 17 + j, 35.0
        p.initialize(0.0)
        plants.append(p)
    stacked = stack_values([p._rng for p in plants])
    assert isinstance(stacked, StackedRandom) and stacked.vectorised, stacked.reason
    assert all(a is p._rng for a, p in zip(stacked.generators, plants))
    ref = [random.Random() for _ in plants]
    for g, p in zip(ref, plants):
        g.setstate(p._rng.getstate())  # after initialize's first sample (three readings: one held)
    assert sum(g.gauss_next is None for g in ref) == 0
    for _ in range(500):
        for _sensor in range(3):
            _same_bits(stacked.gauss(0.0, 35.0), [g.gauss(0.0, 35.0) for g in ref], "sensor")
    assert [p._rng.getstate() for p in plants] == [g.getstate() for g in ref]


class _Mine(random.Random):
    pass


def test_falls_back_to_the_generators_own_gauss_with_the_reason(monkeypatch):
    # fewer than MIN_K generators: the loop (faster there)
    assert not StackedRandom([random.Random(1)]).vectorised
    assert "fewer than" in StackedRandom([random.Random(1)]).reason
    k = MIN_K + 3

    def subclass():
        return [random.Random(j) for j in range(k - 1)] + [_Mine(5)]

    def twice():
        gens = [random.Random(j) for j in range(k - 1)]
        return gens + [gens[0]]  # drawn from twice per call, one call after the other

    for why, make in (("a generator is not a random.Random", subclass), ("the same generator twice", twice)):
        gens, ref = make(), make()
        stacked = StackedRandom(gens)
        assert not stacked.vectorised and stacked.reason == why
        for n in range(9):
            _same_bits(stacked.gauss(0.0, 2.0), [g.gauss(0.0, 2.0) for g in ref], (why, n))
        assert [g.getstate() for g in gens] == [g.getstate() for g in ref]
    # no C loops: numpy through elementwise where its kernels are libm's, else the loop
    monkeypatch.setattr(vector_libm, "load", lambda: None)
    monkeypatch.setattr(vector_libm, "reason", lambda: "no compiler (test)")
    monkeypatch.setattr(ew, "transcendental_path", lambda: "numpy")
    assert StackedRandom([random.Random(j) for j in range(k)])._pairs is batch_stack._pairs_elementwise
    monkeypatch.setattr(ew, "transcendental_path", lambda: "math mapped: no compiler (test)")
    ref, stacked, mine = _pair(range(k))
    assert not stacked.vectorised and "no C loops (no compiler (test))" in stacked.reason
    for n in range(9):
        _same_bits(stacked.gauss(0.0, 2.0), [g.gauss(0.0, 2.0) for g in ref], n)
    assert [g.getstate() for g in mine] == [g.getstate() for g in ref]


_PAIRS_C = batch_stack._pairs_c


def _swapped(gens):  # a wrong form: cos and sin swapped
    z, nxt = _PAIRS_C(gens)
    return nxt, z


def test_the_probe_refuses_a_form_that_differs(monkeypatch):
    assert batch_stack._probe(_PAIRS_C) == "" and batch_stack._probe(batch_stack._pairs_elementwise) == ""
    assert "_swapped gives" in batch_stack._probe(_swapped)
    monkeypatch.setattr(batch_stack, "_pairs_c", _swapped)
    stacked = StackedRandom([random.Random(j) for j in range(MIN_K)])
    assert not stacked.vectorised and "_swapped gives" in stacked.reason
    ref = [random.Random(j) for j in range(MIN_K)]
    _same_bits(stacked.gauss(0.0, 1.0), [g.gauss(0.0, 1.0) for g in ref], "the loop")
