import math

import numpy as np
import pytest

from era_sim.layout import action_bits, action_to_bits
from era_sim.model import (ERAModel, Outcome, reference_step, report_test_starts, start_from_uniforms, start_one,
                           training_start)
from era_sim.params import load_params, params_from_dict

from _era_helpers import constants, raw_yaml


def hand_substep(c, u, x, theta, omega):
    """The published substep, written out (YAML constants)."""
    F = [u[i] * (c["k"][i] * x[i] + c["b"][i]) for i in range(len(u))]
    tau_s = sum(c["r"] * F[i] for i in range(len(u)))
    tau = tau_s - c["g"] * c["m"] * c["L"] * math.cos(theta)
    J = c["m"] * c["L"] ** 2
    theta2 = theta + c["dt"] * omega
    x2 = [x[i] - c["dt"] * u[i] * c["r"] * omega for i in range(len(u))]
    omega2 = omega + c["dt"] * tau / J
    return x2, theta2, omega2, tau_s


def test_outcome_codes():
    assert [int(o) for o in Outcome] == [0, 1, 2, 3, 4, 5]
    assert Outcome.GOAL_REACHED == 1 and Outcome.SPRING_OUT_OF_RANGE == 3 and Outcome.ABORTED == 5


def test_action_bits_lsb_first():
    bits = action_bits(3)
    assert bits.shape == (8, 3)
    np.testing.assert_array_equal(bits[1], [1, 0, 0])
    np.testing.assert_array_equal(bits[6], [0, 1, 1])
    assert ERAModel(load_params(10)).action_bits.shape == (1024, 10)


def test_single_substep_by_hand():
    # n = 1, one substep per control step (rate = 1/dt): compare numbers by hand
    d = raw_yaml()
    d["integration"]["control_rate_hz"] = 1.0 / d["integration"]["dt"]
    p = params_from_dict(d, n=1)
    assert p.substeps == 1
    c = constants(1)
    x0, th0, om0 = 0.01, -0.2, 0.3
    # by hand: F = 1000*0.01 + 500 = 510 N; tau = 0.05*510 - 9.81*5*0.35*cos(-0.2)
    F = c["k"][0] * x0 + c["b"][0]
    tau = c["r"] * F - c["g"] * c["m"] * c["L"] * math.cos(th0)
    assert F == pytest.approx(510.0)
    exp_theta = th0 + c["dt"] * om0
    exp_x = x0 - c["dt"] * c["r"] * om0
    exp_omega = om0 + c["dt"] * tau / (c["m"] * c["L"] ** 2)
    res = ERAModel(p).step(np.array([[x0]]), [th0], [om0], [0.5], [1])
    assert res.theta[0] == pytest.approx(exp_theta, abs=1e-12)
    assert res.x[0, 0] == pytest.approx(exp_x, abs=1e-12)
    assert res.omega[0] == pytest.approx(exp_omega, abs=1e-12)
    assert res.reward[0] == pytest.approx(-(0.5 - exp_theta) ** 2, abs=1e-12)
    # locked spring: x unchanged, no spring torque
    res0 = ERAModel(p).step(np.array([[x0]]), [th0], [om0], [0.5], [0])
    assert res0.x[0, 0] == x0
    assert res0.omega[0] == pytest.approx(
        om0 - c["dt"] * c["g"] * c["m"] * c["L"] * math.cos(th0) / (c["m"] * c["L"] ** 2), abs=1e-12)


@pytest.mark.parametrize("n,action", [(1, 1), (2, 2), (2, 3)])
def test_control_step_by_hand(n, action):
    c = constants(n)
    u = action_to_bits(action, n).tolist()
    x = [0.005 * (i + 1) for i in range(n)]
    theta, omega, goal = 0.1, -0.4, -0.3
    e_before = sum(c["k"][i] * x[i] ** 2 / 2 + c["b"][i] * x[i] for i in range(n))
    work = 0.0
    dx2 = 0.0
    for _ in range(c["steps"]):
        x2, th2, om2, tau_s = hand_substep(c, u, x, theta, omega)
        work += tau_s * c["dt"] * omega
        dx2 += sum(c["k"][i] / 2 * (x2[i] - x[i]) ** 2 for i in range(n))
        x, theta, omega = x2, th2, om2
    model = ERAModel(load_params(n))
    res = model.step(np.array([[0.005 * (i + 1) for i in range(n)]]), [0.1], [-0.4], [goal], [action])
    np.testing.assert_allclose(res.x[0], x, atol=1e-12)
    assert res.theta[0] == pytest.approx(theta, abs=1e-12)
    assert res.omega[0] == pytest.approx(omega, abs=1e-12)
    assert res.reward[0] == pytest.approx(-(goal - theta) ** 2, abs=1e-12)
    assert res.outcome[0] == Outcome.RUNNING
    # energy bookkeeping
    e_after = sum(c["k"][i] * x[i] ** 2 / 2 + c["b"][i] * x[i] for i in range(n))
    assert res.elastic_energy[0] == pytest.approx(e_after, abs=1e-12)
    assert res.spring_work[0] == pytest.approx(work, abs=1e-12)
    # Euler-consistent: E_el(before) - E_el(after) = W - sum k dx^2 / 2
    assert e_before - res.elastic_energy[0] == pytest.approx(res.spring_work[0] - dx2, abs=1e-12)
    assert res.gravitational_energy[0] == pytest.approx(c["m"] * c["g"] * c["L"] * math.sin(theta))
    assert res.kinetic_energy[0] == pytest.approx(c["m"] * c["L"] ** 2 * omega ** 2 / 2)


def _balanced_n3():
    c = constants(3)
    # spring 2 alone (action 4) holds the arm horizontal: r (k x + b) = g m L cos(0)
    x2 = (c["g"] * c["m"] * c["L"] / c["r"] - c["b"][2]) / c["k"][2]
    assert c["xmin"] < x2 < c["xmax"]
    return np.array([[0.0, 0.0, x2]]), 0.0


def test_balanced_state_stays_put():
    model = ERAModel(load_params(3))
    x, theta = _balanced_n3()
    for _ in range(3):
        res = model.step(x, [theta], [0.0], [0.5], [4])
        assert abs(res.torque[0]) < 1e-12
        assert abs(res.omega[0]) < 1e-12 and abs(res.theta[0] - theta) < 1e-12
        np.testing.assert_allclose(res.x, x, atol=1e-14)
        assert res.outcome[0] == Outcome.RUNNING
        assert res.reward[0] == pytest.approx(-(0.5 - theta) ** 2)
    # and the same state with the spring locked falls
    res = model.step(x, [theta], [0.0], [0.5], [0])
    assert res.omega[0] < -0.1


def _one(model, x, theta, omega, goal, action):
    r = model.step(np.atleast_2d(x), [theta], [omega], [goal], [action])
    return Outcome(int(r.outcome[0])), float(r.reward[0])


def test_end_conditions_and_order():
    p = load_params(3)
    m = ERAModel(p)
    # angle low / high
    assert _one(m, -p.r * (p.angle_min + 1e-3), p.angle_min + 1e-3, -2.0, 0.0, 0) == \
        (Outcome.ANGLE_OUT_OF_RANGE, -200.0)
    assert _one(m, -p.r * (p.angle_max - 1e-3), p.angle_max - 1e-3, 2.0, 0.0, 0) == (Outcome.ANGLE_OUT_OF_RANGE, -200.0)
    # spring low (engaged spring 0 shortens with positive velocity) / high
    assert _one(m, [p.x_min + 1e-5, 0, 0], 0.0, 1.0, 0.5, 1) == (Outcome.SPRING_OUT_OF_RANGE, -200.0)
    assert _one(m, [0, p.x_max - 1e-5, 0], 0.0, -1.0, 0.5, 2) == (Outcome.SPRING_OUT_OF_RANGE, -200.0)
    # a locked spring already out of range also ends it
    assert _one(m, [0, 0, p.x_max + 1e-3], 0.0, 0.0, 0.5, 0) == (Outcome.SPRING_OUT_OF_RANGE, -200.0)
    # within range: not ended
    assert _one(m, [p.x_min + 1e-5, 0, 0], 0.0, 1.0, 0.5, 0)[0] == Outcome.RUNNING
    # goal lock from the balanced state
    x, th = _balanced_n3()
    assert _one(m, x, th, 0.0, th + 0.01, 4) == (Outcome.GOAL_REACHED, 100.0)
    # too fast to lock
    assert _one(m, x, th, 0.3, th + 0.01, 4)[0] == Outcome.RUNNING
    # outside the window
    assert _one(m, x, th, 0.0, th + p.goal_window + 0.01, 4)[0] == Outcome.RUNNING
    # both angle and spring violated -> ANGLE first
    assert _one(m, [0, 0, p.x_max + 1e-3], p.angle_min + 1e-3, -2.0, 0.0, 0) == (Outcome.ANGLE_OUT_OF_RANGE, -200.0)
    # spring violated while at the goal -> SPRING before GOAL
    assert _one(m, [0, 0, p.x_max + 1e-3], 0.0, 0.0, 0.0, 0)[0] == Outcome.SPRING_OUT_OF_RANGE


def _random_states(p, rng, count):
    theta = rng.uniform(p.angle_min, p.angle_max, count)
    omega = rng.uniform(-3, 3, count)
    goal = rng.uniform(p.angle_min, p.angle_max, count)
    x = rng.uniform(p.x_min - 0.002, p.x_max + 0.002, (count, p.n))
    return x, theta, omega, goal


KEYS = ("theta", "omega", "reward", "torque", "spring_torque", "elastic_energy",
        "gravitational_energy", "kinetic_energy", "spring_work")


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 10, 16])
def test_fast_step_matches_reference(n):
    p = load_params(n)
    m = ERAModel(p)
    rng = np.random.default_rng(100 + n)
    x, th, om, g = _random_states(p, rng, 60)
    a = rng.integers(0, 1 << n, 60)
    res = m.step(x, th, om, g, a)
    outcomes = set()
    for j in range(60):
        ref = reference_step(p, x[j], th[j], om[j], g[j], int(a[j]))
        assert int(res.outcome[j]) == int(ref["outcome"])
        outcomes.add(int(ref["outcome"]))
        np.testing.assert_allclose(res.x[j], ref["x"], atol=1e-9)
        for k in KEYS:
            assert getattr(res, k)[j] == pytest.approx(ref[k], abs=1e-9), k
    assert len(outcomes) >= 2  # the sample exercises more than one branch


@pytest.mark.parametrize("n", [1, 3, 5, 10, 16])
def test_all_actions_matches_reference_and_step(n):
    p = load_params(n)
    m = ERAModel(p)
    rng = np.random.default_rng(7 + n)
    x, th, om, g = _random_states(p, rng, 4)
    for j in range(4):
        allr = m.step_all_actions(x[j], th[j], om[j], g[j])
        assert allr.reward.shape == (1 << n,) and allr.x.shape == (1 << n, n)
        acts = np.arange(1 << n) if n <= 5 else rng.integers(0, 1 << n, 40)
        st = m.step(np.repeat(x[j:j + 1], len(acts), 0), np.full(len(acts), th[j]),
                    np.full(len(acts), om[j]), np.full(len(acts), g[j]), acts)
        # bit-identical to the per-arm path
        np.testing.assert_array_equal(allr.theta[acts], st.theta)
        np.testing.assert_array_equal(allr.omega[acts], st.omega)
        np.testing.assert_array_equal(allr.reward[acts], st.reward)
        np.testing.assert_array_equal(allr.outcome[acts], st.outcome)
        for a in acts[:12]:
            ref = reference_step(p, x[j], th[j], om[j], g[j], int(a))
            assert int(allr.outcome[a]) == int(ref["outcome"])
            np.testing.assert_allclose(allr.x[a], ref["x"], atol=1e-9)
            for k in KEYS:
                assert getattr(allr, k)[a] == pytest.approx(ref[k], abs=1e-9), k
        rew, tq = m.all_action_rewards(x[j:j + 1], th[j:j + 1], om[j:j + 1], g[j:j + 1])
        np.testing.assert_array_equal(rew[0], allr.reward)
        np.testing.assert_array_equal(tq[0], allr.torque)


def test_all_action_rewards_chunking_invariant():
    p = load_params(8)
    m = ERAModel(p)
    x, th, om, g = _random_states(p, np.random.default_rng(3), 37)
    r1, t1 = m.all_action_rewards(x, th, om, g, chunk_elems=1 << 20)
    r2, t2 = m.all_action_rewards(x, th, om, g, chunk_elems=300)
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(t1, t2)


def test_batch_equals_single_bitwise():
    p = load_params(5)
    m = ERAModel(p)
    rng = np.random.default_rng(11)
    x, th, om, g = _random_states(p, rng, 50)
    a = rng.integers(0, 32, 50)
    big = m.step(x, th, om, g, a)
    for j in range(50):
        one = m.step(x[j:j + 1], th[j:j + 1], om[j:j + 1], g[j:j + 1], a[j:j + 1])
        for k in ("x", "outcome") + KEYS:
            np.testing.assert_array_equal(getattr(one, k)[0], getattr(big, k)[j])


def test_step_rejects_bad_input():
    m = ERAModel(load_params(2))
    with pytest.raises(ValueError):
        m.step(np.zeros((1, 3)), [0.0], [0.0], [0.0], [0])
    with pytest.raises(ValueError):
        m.step(np.zeros((1, 2)), [0.0], [0.0], [0.0], [4])


def test_starts():
    p = load_params(4)
    a = report_test_starts(50, 3, p)
    b = report_test_starts(50, 3, load_params(10))
    for u, v in zip(a, b):
        np.testing.assert_array_equal(u, v)
    c = report_test_starts(50, 4, p)
    assert not np.array_equal(a[0], c[0])
    theta, omega, goal = a
    assert np.all((theta >= 0.4 * p.angle_min) & (theta <= 0.4 * p.angle_max))
    assert np.all(np.abs(omega) <= 0.1)
    assert np.all((goal >= 0.8 * p.angle_min) & (goal <= 0.8 * p.angle_max))
    s = training_start(np.random.default_rng(0), p, size=500)
    assert s.clutches.shape == (500, 4) and set(np.unique(s.clutches)) == {0, 1}
    np.testing.assert_array_equal(s.spring_displacement, -p.r[None, :] * s.angle[:, None])
    assert np.all((s.angle >= 0.4 * p.angle_min) & (s.angle <= 0.4 * p.angle_max))
    assert np.all((s.goal >= 0.8 * p.angle_min) & (s.goal <= 0.8 * p.angle_max))
    assert s.velocity.min() < -0.05 and s.velocity.max() > 0.05
    one = training_start(np.random.default_rng(0), p)
    assert one.clutches.shape == (4,) and float(one.angle) == s.angle[0]


@pytest.mark.parametrize("n", [1, 3, 5, 10, 16])
def test_step_one_is_bit_identical_to_the_batched_step(n):
    """The single-arm scalar path does the batched path's float ops in its order."""
    m = ERAModel(load_params(n))
    p = m.params
    rng = np.random.default_rng(100 + n)
    fields = ("theta", "omega", "reward", "torque", "spring_torque", "elastic_energy",
              "gravitational_energy", "kinetic_energy", "spring_work")
    for _ in range(500):
        th, om, g = rng.uniform(-1.6, 0.9), rng.uniform(-3, 3), rng.uniform(-1.2, 0.7)
        x = rng.uniform(1.2 * p.x_min, 1.2 * p.x_max, n)
        a = int(rng.integers(0, 1 << n))
        one = m.step_one(x, th, om, g, a)
        bat = m.step(x[None], np.array([th]), np.array([om]), np.array([g]), np.array([a]))
        for f in fields:
            assert getattr(one, f) == getattr(bat, f)[0], f
        assert one.outcome == bat.outcome[0]
        assert np.array_equal(np.array(one.x), bat.x[0])
    with pytest.raises(ValueError):
        m.step_one(np.zeros(n), 0.0, 0.0, 0.0, 1 << n)


def test_step_one_reads_a_list_of_floats_as_an_array_and_leaves_it_alone():
    """The list path (what ERAEnv steps with) gives the ndarray path's numbers,
    bit for bit, and never writes the list it was given."""
    p = load_params(5)
    m = ERAModel(p)
    rng = np.random.default_rng(7)
    for _ in range(200):
        x = rng.uniform(1.2 * p.x_min, 1.2 * p.x_max, 5)
        x[rng.integers(0, 5)] = -0.0
        xs = x.tolist()
        before = list(xs)
        th, om, g = (float(v) for v in rng.uniform([-1, -2, -1], [1, 2, 1]))
        a = int(rng.integers(0, 32))
        one, ref = m.step_one(xs, th, om, g, a), m.step_one(x, th, om, g, a)
        assert np.array(one.x).tobytes() == np.array(ref.x).tobytes()
        assert np.array(one[1:], dtype=np.float64).tobytes() == np.array(ref[1:], dtype=np.float64).tobytes()
        assert np.array(xs).tobytes() == np.array(before).tobytes() and one.x is not xs


@pytest.mark.parametrize("n", [1, 3, 5, 8, 12, 16])
def test_one_start_on_python_floats_is_the_batched_start_bit_for_bit(n):
    """start_one against start_from_uniforms on the same uniforms: the mask,
    every x, theta, omega and goal by their bytes (signs of zero included),
    on random draws and on the edges (0, just below and at 0.5, 1 - eps)."""
    p = load_params(n)
    rng = np.random.default_rng(n)
    edges = np.array([0.0, np.nextafter(0.5, 0.0), 0.5, np.nextafter(1.0, 0.0)])
    u = np.concatenate([rng.random((300, n + 3)), rng.choice(edges, size=(60, n + 3))])
    batch = start_from_uniforms(p, u)
    for i in range(len(u)):
        mask, x, theta, omega, goal = start_one(p, u[i])
        assert mask == sum(int(b) << j for j, b in enumerate(batch.clutches[i]))
        assert np.array(x).tobytes() == batch.spring_displacement[i].tobytes()
        assert np.array([theta, omega, goal]).tobytes() == np.array(
            [batch.angle[i], batch.velocity[i], batch.goal[i]]).tobytes()
        assert all(type(v) is float for v in (*x, theta, omega, goal)) and type(mask) is int


def test_step_one_refuses_an_x_of_another_length():
    m = ERAModel(load_params(3))
    for x in ([0.0, 0.0], [0.0] * 4, []):
        with pytest.raises(ValueError, match="n = 3 springs"):
            m.step_one(x, 0.0, 0.0, 0.1, 0)
