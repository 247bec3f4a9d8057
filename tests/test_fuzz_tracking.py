"""The tracking task's inputs, fuzzed: refused with a reason or accepted, never a crash,
and a refusal leaves the env or the session as it was.

Derandomised like every hypothesis test here (tests/fuzzing.py's ci profile);
``make fuzz`` widens them.
"""
from __future__ import annotations

import math

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from era_sim.params import load_params
from era_sim.session import ArmSession, CommandRejected
from era_sim.track_env import ERATrackEnv
from fuzzing import examples

N = 3
P = load_params(N)
TINY = (5e-324, 2.225073858507203e-309)
EXTREME_FLOATS = (0.0, -0.0) + TINY + (1e300, 1.7e308, math.inf, -math.inf, math.nan, -1.0, 0.3)
floats = st.one_of(st.sampled_from(EXTREME_FLOATS), st.floats(allow_nan=True, allow_infinity=True),
                   st.floats(min_value=-2.0, max_value=2.0))
junk = st.one_of(st.none(), st.booleans(), st.text(max_size=3), st.integers(min_value=-(10**400), max_value=10**400),
                 st.lists(st.integers(), max_size=3), st.dictionaries(st.text(max_size=2), st.integers(), max_size=2))
angles = st.one_of(st.lists(floats, min_size=0, max_size=30), junk, st.lists(st.lists(floats, max_size=2), max_size=3))


def _state(env):
    s = env.state
    return (s["angle"], s["velocity"], s["steps"], s["clutches"], s["reference"], tuple(s["spring_displacement"]))


def _valid_trajectory(v) -> bool:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        return False
    return (not isinstance(v, (str, bytes, dict)) and a.ndim == 1 and a.size > 0 and bool(np.all(np.isfinite(a)))
            and bool(np.all((a >= P.angle_min) & (a <= P.angle_max))))


@settings(max_examples=examples(150), deadline=None)
@given(angles, st.one_of(floats, junk))
@example([math.nan], 0.0)
@example([0.1, 1e308], 0.0)
@example([0.0], math.inf)
@example([0.0], 10**400)
@example([], 0.0)
@example(None, None)       # found by make fuzz: None is an option not given (a plain reset)
@example([0.2, 0.1], None)
@example(None, 0.0)
def test_reset_options_are_refused_with_a_reason_and_nothing_moves(traj, torque):
    env = ERATrackEnv(n=N)
    env.reset(seed=0)
    env.step((1, np.array([0.1], np.float32)))
    before = _state(env)
    # an option given as None is not given: no trajectory is a plain reset, no torque is 0 N m
    torque_ok = torque is None or (not isinstance(torque, bool) and isinstance(torque, (int, float))
                                   and abs(torque) < 1e300 and math.isfinite(torque) and abs(float(torque)) <= 1e6)
    accepted = (traj is None and torque is None) or (_valid_trajectory(traj) and torque_ok)
    try:
        obs, info = env.reset(options={"reference_trajectory": traj, "load_torque": torque})
    except ValueError as exc:
        assert str(exc)
        assert _state(env) == before
        assert not accepted
        return
    assert accepted and np.all(np.isfinite(obs))
    if traj is not None:
        assert env.state["angle"] == float(np.asarray(traj, dtype=np.float64)[0])
        assert (env.state["load_kind"] == "constant") == bool(torque)     # None: no load, as 0 N m


actions = st.one_of(st.tuples(st.one_of(st.integers(-5, 40), floats, junk),
                              st.one_of(st.lists(floats, min_size=0, max_size=2), floats, junk)), junk)


@settings(max_examples=examples(200), deadline=None)
@given(st.lists(actions, min_size=1, max_size=6))
@example([(7, [1.0]), (0, [-1.0]), (8, [0.0]), (3, [1.0000001]), (True, [0.0]), (2.0, [0.5])])
def test_bad_actions_are_refused_and_good_ones_step(acts):
    env = ERATrackEnv(n=N)
    env.reset(seed=1)
    for act in acts:
        before = _state(env)
        try:
            obs, r, term, trunc, info = env.step(act)
        except ValueError as exc:
            assert str(exc) and _state(env) == before
            continue
        a, m = act
        assert 0 <= int(a) < 8 and np.isfinite(r) and abs(float(np.asarray(m).reshape(-1)[0])) <= 1.0
        assert abs(info["residual"]) < 1e-4
        if term or trunc:
            env.reset(seed=1)


@settings(max_examples=examples(200), deadline=None)
@given(st.lists(st.tuples(floats, angles, st.one_of(st.integers(-5, 500), st.none())), min_size=1, max_size=5))
@example([(2.81, [0.0], None), (math.nan, [0.0], 0), (-2.8, [0.1] * 3, 10**6)])
def test_session_commands_and_reference_replacements_fuzzed(ops):
    """Motor torques (check_command) and reference replacements (replace_reference)
    of the session sim_node wraps: each refused with a reason or applied."""
    s = ArmSession(n=N, seed=0, task="track")
    st_ = s.start()
    limit = P.plant.motor.torque_limit
    for torque, traj, start in ops:
        try:
            s.check_command(st_.episode, st_.step, 0, [False] * N, torque)
            ok = True
        except CommandRejected as exc:
            ok = False
            assert exc.reason == "out_of_range" and "motor" in str(exc)
        assert ok == (math.isfinite(torque) and abs(torque) <= limit)
        before = s.state
        try:
            first = s.replace_reference(traj, start)
        except ValueError as exc:
            assert str(exc) and s.state.reference == before.reference
            assert s.state.reference_ahead == before.reference_ahead
            continue
        assert _valid_trajectory(traj) and first >= s.step_index
