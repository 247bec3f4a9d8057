"""ArmSession: the sim_node's episode rules, without ROS."""

from __future__ import annotations

import numpy as np
import pytest

from era_sim.env import ERAEnv
from era_sim.layout import bit_list
from era_sim.model import Outcome, report_test_starts
from era_sim.session import ArmSession, CommandRejected


def _run_episode(session, policy_fn):
    total, records = 0.0, []
    while True:
        s = session.state
        action = policy_fn(s.observation)
        session.check_command(s.episode, s.step, action, bit_list(action, session.n))
        rec = session.apply(action, "test")
        records.append(rec)
        total += rec.transition.reward
        if rec.ended is not None:
            return total, records


def test_report_starts_follow_the_protocol_and_match_the_env():
    sess = ArmSession(n=3, seed=7, starts="report", episodes=4)
    theta, omega, goal = report_test_starts(4, 7, sess.params)
    for i in range(4):
        s = sess.start()
        assert (s.episode, s.step) == (i, 0)
        assert (s.angle, s.velocity, s.goal) == (theta[i], omega[i], goal[i])
        assert not any(s.clutches)
        np.testing.assert_array_equal(s.spring_displacement, -sess.params.r * theta[i])
        # the same episode in the plain env gives the same return
        env = ERAEnv(n=3)
        obs, _ = env.reset(options={"angle": theta[i], "velocity": omega[i], "goal": goal[i], "clutches": 0})
        np.testing.assert_array_equal(obs, s.observation)
        ret_session, recs = _run_episode(sess, lambda o: 5)
        ret_env, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(5)
            ret_env += r
            done = term or trunc
        assert ret_session == ret_env
        assert recs[-1].ended.episode_return == ret_env
    assert sess.done


def test_commands_that_do_not_answer_the_current_step_are_refused():
    sess = ArmSession(n=3, seed=0)
    s = sess.start()
    good = [True, False, True]
    sess.check_command(s.episode, 0, 5, good)
    cases = [
        ((s.episode, 0, 8, [False] * 3), "out of range"),
        ((s.episode, 0, 5, [True, False]), "length 2"),
        ((s.episode, 0, 5, [True, True, True]), "disagree"),
        ((s.episode, 1, 5, good), "stale"),
        ((s.episode + 1, 0, 5, good), "stale"),
    ]
    for args, words in cases:
        with pytest.raises(CommandRejected, match=words):
            sess.check_command(*args)
    assert sess.state.step == 0 and sess.state.angle == s.angle


def test_expects_is_check_commands_episode_and_step_part():
    """expects(episode, step): True exactly when check_command would not call
    a well-formed command for them stale or not_running."""
    sess = ArmSession(n=3, seed=0, episodes=1)
    assert not sess.expects(-1, 0) and not sess.expects(0, 0)        # nothing started
    s = sess.start()

    def judged(episode, step):
        try:
            sess.check_command(episode, step, 5, [True, False, True])
        except CommandRejected as exc:
            assert exc.reason in ("stale", "not_running")
            return False
        return True
    while True:
        for e in (s.episode - 1, s.episode, s.episode + 1):
            for k in (sess.step_index - 1, sess.step_index, sess.step_index + 1):
                assert sess.expects(e, k) == judged(e, k), (e, k)
        if sess.apply(5, "test").ended is not None:
            break
    assert not sess.expects(s.episode, sess.step_index) and not judged(s.episode, sess.step_index)


def test_abort_ends_the_episode_once_and_counts_it():
    sess = ArmSession(n=2, seed=0, episodes=2)
    sess.start()
    sess.apply(1, "p")
    rec = sess.abort()
    assert rec.outcome == Outcome.ABORTED and rec.steps == 1 and rec.policy == "p"
    assert sess.abort() is None
    assert sess.completed == 1 and not sess.done


def test_bad_start_options_leave_the_generator_untouched():
    a = ArmSession(n=3, seed=3)
    b = ArmSession(n=3, seed=3)
    with pytest.raises(ValueError):
        a.check_options({"angle": float("nan")})
    with pytest.raises(ValueError):
        a.check_options({"clutches": 8})
    assert a.start().angle == b.start().angle


def test_same_seed_same_training_starts():
    a = ArmSession(n=4, seed=11)
    b = ArmSession(n=4, seed=11)
    for _ in range(3):
        sa, sb = a.start(), b.start()
        np.testing.assert_array_equal(sa.observation, sb.observation)
        a.abort(), b.abort()


@pytest.mark.parametrize("task", ["goal", "track"])
def test_snapshots_are_tuples_of_the_state_and_the_transition_shares_them(task):
    """The per-step snapshot in Python floats: tuples (never changed under a
    reader), spring forces bits * (k x + b) exactly, the torque their sum
    against gravity, and each transition's observations the snapshots'."""
    sess = ArmSession(n=4, seed=3, task=task)
    p = sess.params
    prev = sess.start()
    rng = np.random.default_rng(0)
    for _ in range(30):
        if not sess.running:
            prev = sess.start()
        rec = sess.apply(int(rng.integers(0, 16)), "t")
        st = rec.state
        for f in (st.spring_displacement, st.spring_force, st.clutches, st.observation):
            assert type(f) is tuple
        bits = np.array(st.clutches)
        x = np.array(st.spring_displacement)
        assert np.array_equal(np.array(st.spring_force), bits * (p.k * x + p.b))
        gml = p.gravity * p.mass * p.length
        spring = float(np.dot(p.r, np.array(st.spring_force)))
        assert st.torque - st.motor_torque == pytest.approx(spring - gml * np.cos(st.angle), rel=1e-12, abs=1e-12)
        assert rec.transition.observation is prev.observation and rec.transition.next_observation is st.observation
        if task == "goal":   # the spring torque in step_one's order (a compensated sum() would differ)
            spring = sess.env.model.step_one(list(st.spring_displacement), st.angle, st.velocity, st.goal,
                                             rec.transition.action).spring_torque
            assert st.torque == spring - gml * np.cos(st.angle)
        prev = st


def test_an_abort_leaves_the_snapshot_already_handed_out_as_it_was():
    sess = ArmSession(n=3, seed=0)
    held = sess.start()
    rec = sess.abort("t")
    assert rec.outcome == Outcome.ABORTED and sess.state.outcome == Outcome.ABORTED
    assert held.outcome == Outcome.RUNNING and held is not sess.state
