"""The servo's two-joint fast paths (``Reference._at2``, ``PositionController._step2``) compute
exactly what the general rules they unroll (``_at_n``, ``_step_n``) compute: the same outputs and
the same internal state, bit for bit, on random sequences with stale, late, missing and
non-finite inputs."""

from __future__ import annotations

import math
import random

from leadthrough.gains import load_gains
from services.position.core import PositionController, PositionInput, Reference

SPECIALS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 30.0, 1e5)
STATE = ("_i", "_d", "_e_prev", "_q_prev", "_qd_des_prev", "_qd", "_hold")


def _val(rng: random.Random, scale: float) -> float:
    return rng.choice(SPECIALS) if rng.random() < 0.03 else rng.uniform(-scale, scale)


def _state(c: PositionController, name: str) -> str:
    x = getattr(c, name)
    return repr(list(x) if isinstance(x, tuple) else x)


def test_unrolled_servo_equals_the_general_rule() -> None:
    gains = load_gains().position
    rng = random.Random(1)
    for _ in range(150):
        tmax = (rng.uniform(1, 80), rng.uniform(1, 40))
        fast, general = PositionController(gains, tmax), PositionController(gains, tmax)
        blend = rng.choice([0.0, 0.005])
        ref_fast, ref_general = Reference(2, blend=blend, horizon=0.02), Reference(2, blend=blend, horizon=0.02)
        t = 0.0
        for _ in range(300):
            t += 0.001
            if rng.random() < 0.2:
                q_des, qd_des = (_val(rng, 1), _val(rng, 1)), (_val(rng, 5), _val(rng, 5))
                ts = t - rng.choice([0, 0.003, 0.1, -0.001])
                ref_fast.take(t, q_des, qd_des, ts)
                ref_general.take(t, q_des, qd_des, ts)
            tt = t + rng.choice([0.0, 0.0004, 0.05, math.nan]) if rng.random() < 0.1 else t
            a = ref_fast._at2(tt)
            assert repr(a) == repr(ref_general._at_n(tt))
            r, v = a
            if rng.random() < 0.02:
                r = (math.nan, 0.1)
            sp = tt if rng.random() > 0.05 else rng.choice([-1.0, t - 1.0, math.nan])
            inp = PositionInput(t, (_val(rng, 2), _val(rng, 2)), r, v, sp, enable=rng.random() > 0.03)
            dt = 0.001 if rng.random() > 0.01 else rng.choice([0.0, 2.0, math.nan, 0.0005])
            assert repr(fast._step2(inp, dt)) == repr(general._step_n(inp, dt))
            for name in STATE:
                assert _state(fast, name) == _state(general, name), name
