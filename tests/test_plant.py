"""era_sim.plant: the report's model with losses, a motor and a load; its energy bookkeeping."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from era_sim.model import ERAModel, Outcome
from era_sim.params import Losses, Motor, ParamsError, load_params, load_yaml, params_from_dict, with_plant
from era_sim.plant import DISSIPATION_KEYS, ENERGY_KEYS, EveryAction, Plant

OFF = dict(spring_loss_factor=0.0, clutch_switch_energy=0.0, joint_viscous=0.0, joint_coulomb=0.0,
           torque_limit=0.0)


def _bits(a) -> bytes:
    """An array's exact bytes (np.array_equal calls -0.0 and 0.0 equal)."""
    return np.ascontiguousarray(a).tobytes()


def _start(p, B, seed):
    rng = np.random.default_rng(seed)
    th = rng.uniform(0.4 * p.angle_min, 0.4 * p.angle_max, B)
    om = rng.uniform(-0.1, 0.1, B)
    return rng, -np.asarray(p.r)[None, :] * th[:, None], th, om


@pytest.mark.parametrize("n,seed", [(1, 0), (3, 1), (5, 2), (8, 3), (12, 4)])
def test_with_everything_off_the_plant_is_the_report_model_bit_for_bit(n, seed):
    """Losses zero, motor at zero torque (also with a motor present), no load:
    x, theta, omega equal ERAModel.step exactly on random action sequences."""
    p = load_params(n)
    cases = [with_plant(p, **OFF), with_plant(p, **{k: v for k, v in OFF.items() if k != "torque_limit"}
                                              | {"spring_loss_factor": 0.0})]
    for q in cases:
        plant, model = Plant(q, scheme="report"), ERAModel(p)
        rng, x, th, om = _start(p, 64, seed)
        prev = np.zeros(64, dtype=np.int64)
        for _ in range(40):
            a = rng.integers(0, 1 << n, 64)
            r = model.step(x, th, om, np.zeros(64), a)
            s = plant.step(x, th, om, prev, a, 0.0, np.zeros(64) if q is cases[0] else None)
            assert _bits(r.x) == _bits(s.x) and _bits(r.theta) == _bits(s.theta)       # signed zeros too
            assert _bits(r.omega) == _bits(s.omega) and _bits(r.torque) == _bits(s.torque)
            assert np.array_equal(np.isin(r.outcome, [2, 3]), s.outcome != Outcome.RUNNING)
            x, th, om, prev = s.x, s.theta, s.omega, a


def _run(q, steps=40, seed=1, motor=True, load=True, B=32, scheme="report"):
    plant = Plant(q, scheme=scheme)
    rng, x, th, om = _start(q, B, seed)
    prev = np.zeros(B, dtype=np.int64)
    total = {k: np.zeros(B) for k in ENERGY_KEYS}
    for t in range(steps):
        a = np.full(B, [3, 5, 6, 9][t * 4 // steps])
        mot = np.full(B, 0.5 * math.sin(t / 5)) if motor else 0.0
        ld = np.full(B, 1.5 * math.cos(t / 7)) if load else None
        s = plant.step(x, th, om, prev, a, mot, ld)
        for k in ENERGY_KEYS:
            total[k] += s.energy[k]
        e = s.energy
        # the electrical identity is exact, every dissipation is >= 0
        np.testing.assert_allclose(e["motor_electrical"], e["motor_work"] + e["copper"] + e["braking"],
                                   rtol=0, atol=1e-12)
        for k in DISSIPATION_KEYS:
            assert np.all(e[k] >= 0.0), k
        x, th, om, prev = s.x, s.theta, s.omega, a
    return total


MECHANISMS = ["none", "spring_loss_factor", "clutch_switch_energy", "joint_viscous", "joint_coulomb",
              "torque_limit", "load", "all"]


@pytest.mark.parametrize("mechanism", MECHANISMS)
def test_the_energy_balance_residual_is_the_integrators_and_shrinks_with_dt(mechanism):
    """Each mechanism on alone: the residual (stored change minus the flows) is
    first order in dt (x4 substeps -> about /4), which it is only if every flow
    is booked; at the shipped dt it is below 5 J over 40 steps of a hard
    swing (every arm ends out of range)."""
    p = load_params(5)
    res = []
    for sub in (5, 20, 80):
        q = dataclasses.replace(p, dt=1.0 / (p.control_rate_hz * sub), substeps=sub)
        off = {} if mechanism == "all" else {k: v for k, v in OFF.items() if k != mechanism}
        q = with_plant(q, **off)
        tot = _run(q, motor=mechanism in ("torque_limit", "all"), load=mechanism in ("load", "all"))
        res.append(float(np.abs(tot["residual"]).mean()))
        if mechanism in OFF and mechanism != "torque_limit":
            key = {"spring_loss_factor": "hysteresis", "clutch_switch_energy": "clutch", "joint_viscous": "viscous",
                   "joint_coulomb": "coulomb"}[mechanism]
            assert tot[key].mean() > 0.005, key         # the mechanism under test does dissipate
    assert res[0] < 5.0
    assert res[1] < res[0] / 3.0 and res[2] < res[1] / 3.0, res


@pytest.mark.parametrize("mechanism", MECHANISMS)
def test_with_runge_kutta_the_balance_closes_to_a_micro_joule(mechanism):
    """The plant's default integrator: every flow integrated beside the state,
    so the residual is the method's fourth-order error, not a first-order
    energy injection (the same hard swing: about 1e-6 J against the report
    scheme's 4 J)."""
    off = {} if mechanism == "all" else {k: v for k, v in OFF.items() if k != mechanism}
    q = with_plant(load_params(5), **off)
    tot = _run(q, motor=mechanism in ("torque_limit", "all"), load=mechanism in ("load", "all"), scheme="rk4")
    assert float(np.abs(tot["residual"]).max()) < 1e-4
    assert Plant(q).scheme == "rk4"


def _with_rk4_steps(p, sub):
    return dataclasses.replace(p, plant=dataclasses.replace(
        p.plant, tracking=dataclasses.replace(p.plant.tracking, rk4_substeps=sub)))


def test_fewer_runge_kutta_steps_trade_the_balance_at_fourth_order():
    """tracking.rk4_substeps: the same hard swing, every mechanism on, with 1,
    2 and 5 RK4 steps a control step: the residual shrinks by more than 4x
    from 1 to 2 steps and from 2 to 5 (fourth order, blunted by the tanh
    Coulomb term), and stays below 0.02 J even with one step (docs/energy.md
    quotes ~5e-3 J)."""
    p = load_params(5)
    assert Plant(p).rk4_steps == p.plant.tracking.rk4_substeps == 5
    res = []
    for sub in (1, 2, 5):
        q = _with_rk4_steps(p, sub)
        tot = _run(q, scheme="rk4")
        res.append(float(np.abs(tot["residual"]).max()))
    assert res[0] < 0.02 and res[1] < res[0] / 4.0 and res[2] < res[1] / 4.0, res


def test_rk4_samples_the_load_at_its_stage_times():
    p = _with_rk4_steps(load_params(5), 2)
    plant = Plant(p)
    h = 1.0 / (p.control_rate_hz * 2)
    np.testing.assert_allclose(plant.load_offsets, np.arange(5) * h / 2)
    assert len(Plant(p, scheme="report").load_offsets) == p.substeps
    x, th, om = np.zeros((2, 5)), np.array([0.1, -0.2]), np.array([0.5, -0.3])
    held = plant.step(x, th, om, 0, 3, 0.2, np.array([1.0, -2.0]))
    wide = plant.step(x, th, om, 0, 3, 0.2, np.array([[1.0] * 5, [-2.0] * 5]))
    assert np.array_equal(held.theta, wide.theta) and np.array_equal(held.energy["load_work"],
                                                                     wide.energy["load_work"])
    for col in range(5):                                          # every stage's sample is used
        ld = np.ones((2, 5)) * np.array([[1.0], [-2.0]])
        ld[:, col] += 2.0
        got = plant.step(x, th, om, 0, 3, 0.2, ld)
        assert not np.array_equal(got.omega, held.omega), col   # (the last reaches omega only)
    # a smooth load sampled at the stage times converges at RK4's order: against 64 steps, the
    # error of one step is 16x that of two (measured 15.6 to 17.0 for 0.5 to 4 Hz loads; a wrong
    # stage index or a held load would be first or second order). Without the Coulomb term, whose
    # tanh of a 0.01 rad/s scale is not smooth on this step (with it: 2.3 to 6.3)
    def theta_after(sub):
        q = _with_rk4_steps(with_plant(load_params(5), joint_coulomb=0.0), sub)
        pl = Plant(q)
        ld = 3.0 * np.sin(2.0 * math.pi * 1.0 * pl.load_offsets)[None, :] * np.ones((2, 1))
        return pl.step(x, th, om, 0, 3, 0.2, ld).theta
    ref = theta_after(64)
    e1, e2 = np.abs(theta_after(1) - ref).max(), np.abs(theta_after(2) - ref).max()
    assert e1 > 12.0 * e2 > 0, (e1, e2)
    for bad in (np.ones((2, 3)), np.ones((2, 5, 1)), np.ones((3, 5))):
        with pytest.raises(ValueError, match="load"):
            plant.step(x, th, om, 0, 3, 0.2, bad)


def test_a_motor_without_regeneration_burns_what_it_brakes_and_with_it_returns_it():
    p = with_plant(load_params(5), spring_loss_factor=0.0, joint_viscous=0.0, joint_coulomb=0.0)
    plant = Plant(p)
    x = -np.asarray(p.r)[None, :] * np.zeros((1, 1))
    # the arm swings down (omega < 0) while the motor pushes up: negative mechanical power
    s = plant.step(x, np.array([0.0]), np.array([-2.0]), np.array([0]), np.array([0]), 1.0)
    assert Plant(p, scheme="report").step(x, np.array([0.0]), np.array([-2.0]), np.array([0]), np.array([0]),
                                          1.0).energy["braking"][0] > 0
    assert s.energy["motor_work"][0] < 0 and s.energy["braking"][0] > 0
    assert s.energy["motor_electrical"][0] >= 0
    regen = Plant(with_plant(p, regenerative=True)).step(x, np.array([0.0]), np.array([-2.0]), np.array([0]),
                                                         np.array([0]), 1.0)
    assert regen.energy["braking"][0] == 0.0
    assert regen.energy["motor_electrical"][0] < s.energy["motor_electrical"][0]
    # copper loss: i = tau / (G k_t), i^2 R over the step
    M = p.plant.motor
    i = M.torque_limit / (M.gear_ratio * M.torque_constant)
    assert s.energy["copper"][0] == pytest.approx(i * i * M.winding_resistance / p.control_rate_hz, rel=1e-12)


def test_a_clutch_switch_costs_its_energy_per_spring_that_changes():
    p = load_params(5)
    plant = Plant(p)
    x = np.zeros((3, 5))
    s = plant.step(x, np.zeros(3), np.zeros(3), np.array([0, 0b00111, 0b10101]), np.array([0, 0b00100, 0b01010]))
    E = p.plant.losses.clutch_switch_energy
    np.testing.assert_allclose(s.energy["clutch_electrical"], [0.0, 2 * E, 5 * E])


@pytest.mark.parametrize("scheme", ["report", "rk4"])
@pytest.mark.parametrize("n, motor", [(3, 0.0), (5, 0.0), (5, np.linspace(-1.0, 1.0, 9)), (5, [0.3])])
def test_every_action_at_once_is_each_action_stepped_alone_bit_for_bit(scheme, n, motor):
    """step_every_action (the one-step searches' model): column c of state b is
    step(books=False) of that state under clutch action c // L and command
    motor[c % L], the same bytes for theta, omega, outcome and the electrical
    energy; on states that leave the range both ways (the angle, a spring) and
    that stay in it."""
    p = load_params(n)
    plant = Plant(p, scheme=scheme)
    rng, x, th, om = _start(p, 6, 3)
    th[:2], om[:2] = [p.angle_max - 0.02, p.angle_min + 0.02], [9.0, -9.0]      # the angle leaves for some actions
    x[2] = p.x_max - 1e-4                                                        # a spring does
    prev = rng.integers(0, 1 << n, 6)
    lv = np.atleast_1d(np.asarray(motor, dtype=np.float64))
    A, L = 1 << n, len(lv)
    res = plant.step_every_action(x, th, om, prev, motor)
    assert res.theta.shape == res.omega.shape == res.outcome.shape == res.electrical.shape == (6, A * L)
    rep = lambda v: np.repeat(v, A * L, axis=0)  # noqa: E731
    one = plant.step(rep(x), rep(th), rep(om), rep(prev), np.tile(np.repeat(np.arange(A), L), 6),
                     np.tile(np.tile(lv, A), 6), books=False)
    assert np.array_equal(res.theta.ravel(), one.theta) and np.array_equal(res.omega.ravel(), one.omega)
    assert np.array_equal(res.outcome.ravel(), one.outcome)
    assert np.array_equal(res.electrical.ravel(), one.electrical)
    seen = set(res.outcome.ravel().tolist())
    assert {int(Outcome.RUNNING), int(Outcome.ANGLE_OUT_OF_RANGE), int(Outcome.SPRING_OUT_OF_RANGE)} <= seen


@pytest.mark.parametrize("n, motor", [(3, 0.0), (5, np.linspace(-1.0, 1.0, 9))])
def test_the_cheapest_column_reads_the_springs_only_where_it_must_and_is_argmin_of_the_key(n, motor, monkeypatch):
    """EveryAction.cheapest(cost) is argmin(cost + 1e6 (outcome != 0)) per
    state, the same column: with ties, NaN and inf costs, states whose
    cheapest columns take a spring out (more of them than ROUNDS: the check of
    every column) and whose every column is out; and it does not compute the
    full outcome where the first columns it reads decide."""
    p = load_params(n)
    plant = Plant(p)
    every = []                                    # the states each check of every column read
    whole = EveryAction._outcome_rows
    monkeypatch.setattr(EveryAction, "_outcome_rows", lambda self, rows: every.append(rows) or whole(self, rows))
    rng, x, th, om = _start(p, 8, 5)
    th[:2], om[:2] = [p.angle_max - 0.02, p.angle_min + 0.02], [0.5, -0.5]     # some actions leave by the angle
    th[7], om[7] = p.angle_max - 0.02, 9.0                                    # every action does
    x[2:5] = p.x_max - 1e-4                          # most actions take a spring out from these
    x[5] = p.x_max + 1.0                             # every action, from this one (a locked spring is out too)
    prev = rng.integers(0, 1 << n, 8)
    res = plant.step_every_action(x, th, om, prev, motor)
    B, C = res.theta.shape
    costs = [rng.uniform(0.0, 1.0, (B, C)), np.round(rng.uniform(0.0, 1.0, (B, C)), 1),
             np.zeros((B, C)), np.full((B, C), np.inf), rng.uniform(0.0, 2e6, (B, C))]
    springs_out = (res.outcome == Outcome.SPRING_OUT_OF_RANGE).astype(np.float64)
    angle_out = (res.outcome == Outcome.ANGLE_OUT_OF_RANGE).astype(np.float64)
    assert ((angle_out[:2] == 1).any(axis=1) & (res.outcome[:2] == 0).any(axis=1)).all()
    for out in (springs_out, angle_out):           # those out of range the cheapest
        costs.append(1.0 - 0.5 * out + rng.uniform(0.0, 1e-3, (B, C)))
    with_nan = rng.uniform(0.0, 1.0, (B, C))
    with_nan[:, [3, 7]] = np.nan
    costs.append(with_nan)
    odd = rng.choice([0.0, -0.0, -np.inf, np.inf, 1e22, -1e22, 1e6, 5e-324, 1.0], (C, B)).T   # (not contiguous)
    costs += [odd, odd.astype(np.float32)]
    rounds = 0
    for cost in costs:
        fresh = plant.step_every_action(x, th, om, prev, motor)     # its outcome not yet computed
        want = np.argmin(cost + np.where(res.outcome != 0, 1e6, 0.0), axis=1)
        every.clear()
        assert np.array_equal(fresh.cheapest(cost), want)
        assert all(0 < len(r) < B for r in every)   # the states left, never all
        rounds += bool(every)
    assert 0 < rounds < len(costs)            # every column's springs read for some costs only
    assert springs_out[5].all() and C >= EveryAction.ROUNDS        # state 5: the check of every column
    if C > 8:       # and states with columns in range whose cheapest ROUNDS take a spring out (the cost before last)
        assert ((springs_out[2:5].sum(axis=1) > EveryAction.ROUNDS) & (springs_out[2:5] == 0).any(axis=1)).all()
    mine = x.copy()
    kept = plant.step_every_action(mine, th, om, prev, motor)
    mine[:] = p.x_max + 1.0                       # the caller's array reused: the result is the call's
    assert np.array_equal(kept.cheapest(costs[0]), np.argmin(costs[0] + np.where(res.outcome != 0, 1e6, 0.0), axis=1))
    assert np.array_equal(kept.outcome, res.outcome)
    none = plant.step_every_action(x[:0], th[:0], om[:0], prev[:0], motor)
    assert none.cheapest(np.zeros((0, C))).shape == (0,)
    lazy = plant.step_every_action(x[6:], th[6:], om[6:], np.zeros(2, dtype=np.int64), motor)
    every.clear()
    lazy.cheapest(rng.uniform(0.0, 1.0, lazy.theta.shape))
    assert not every                            # in range: decided without every column's springs
    with pytest.raises(ValueError, match="cost must be"):
        res.cheapest(np.zeros((B, C + 1)))


@pytest.mark.parametrize("bad", [dict(motor=1.5), dict(motor=math.nan), dict(motor=[]), dict(motor=[0.0, -math.inf]),
                                 dict(motor="x"), dict(motor=[[0.0, 0.5]]), dict(prev_action=32), dict(prev_action=-1),
                                 dict(theta=np.zeros(3)),
                                 dict(x=np.zeros((2, 4)))])
def test_bad_every_action_input_is_one_clear_error(bad):
    plant = Plant(load_params(5))
    args = dict(x=np.zeros((2, 5)), theta=np.zeros(2), omega=np.zeros(2), prev_action=0, motor=0.0)
    args.update(bad)
    with pytest.raises(ValueError):
        plant.step_every_action(**args)


@pytest.mark.parametrize("bad", [dict(motor=1.5), dict(motor=math.nan), dict(action=32), dict(prev_action=-1),
                                 dict(load=math.inf), dict(motor="x")])
def test_bad_plant_input_is_one_clear_error(bad):
    plant = Plant(load_params(5))
    args = dict(x=np.zeros((2, 5)), theta=np.zeros(2), omega=np.zeros(2), prev_action=0, action=1, motor=0.0,
                load=None)
    args.update(bad)
    with pytest.raises((ValueError, TypeError)):
        plant.step(**args)


# ----------------------------------------------------------------- the YAML
def _doc_with(section, key, value):
    doc = load_yaml(None)
    doc[section] = dict(doc[section])
    doc[section][key] = value
    return doc


LOSS_KEYS = ["spring_loss_factor", "spring_loss_frequency_hz", "clutch_switch_energy", "joint_viscous",
             "joint_coulomb", "coulomb_velocity"]
MOTOR_KEYS = ["torque_constant", "winding_resistance", "gear_ratio", "torque_limit"]
EXTREMES = [math.nan, math.inf, -math.inf, -1.0, 1e308, 5e-324, 10 ** 400, "1.0", None, [1.0], True]


@pytest.mark.parametrize("section,key", [("losses", k) for k in LOSS_KEYS] + [("motor", k) for k in MOTOR_KEYS]
                         + [("motor_only", k) for k in MOTOR_KEYS]
                         + [("tracking", k) for k in ("episode_steps", "lookahead", "energy_weight", "rk4_substeps")])
@pytest.mark.parametrize("value", EXTREMES)
def test_every_new_field_refuses_the_extremes_naming_itself(section, key, value):
    with pytest.raises(ParamsError, match=f"{section}.{key}"):
        params_from_dict(_doc_with(section, key, value), n=5)


@pytest.mark.parametrize("doc_change,match", [
    (lambda d: d["motor"].__setitem__("regenerative", "yes"), "motor.regenerative"),
    (lambda d: d["losses"].__setitem__("typo", 1.0), "losses: unknown key"),
    (lambda d: d["losses"].pop("joint_viscous"), "missing key losses.joint_viscous"),
    (lambda d: d["tracking"]["references"]["gait"].__setitem__("low_deg", 80.0), "outside the arm's range"),
    (lambda d: d["tracking"]["references"]["stair"].__setitem__("stance_fraction", 1.0), "stance_fraction"),
    (lambda d: d["tracking"]["references"]["sine"].__setitem__("frequency_hz", [1.0, 0.5]), "low <= high"),
    (lambda d: d["tracking"]["loads"].pop("gait"), "tracking.loads: expected exactly"),
    (lambda d: d["tracking"].__setitem__("episode_steps", 10.5), "whole number"),
    (lambda d: d["tracking"].__setitem__("integrator", "euler"), "tracking.integrator"),
])
def test_bad_plant_sections_are_refused_with_the_field_named(doc_change, match):
    import copy
    doc = copy.deepcopy(load_yaml(None))
    doc_change(doc)
    with pytest.raises(ParamsError, match=match):
        params_from_dict(doc, n=5)


def test_a_file_without_the_new_sections_has_no_losses_and_the_same_fingerprint():
    from era_sim.params import actuator_fingerprint
    doc = load_yaml(None)
    for k in ("losses", "motor", "tracking"):
        doc.pop(k)
    q = params_from_dict(doc, n=5, source="old-file")
    assert q.plant.losses == Losses() and q.plant.motor == Motor() and q.plant.tracking is None
    assert q.plant.lossless and not load_params(5).plant.lossless
    # the goal task's fingerprint does not see the plant: shipped artifacts still load
    assert actuator_fingerprint(q) == actuator_fingerprint(load_params(5))


@pytest.mark.parametrize("scheme", ["report", "rk4"])
def test_a_large_batch_and_the_callers_shortcuts_give_the_same_bits(scheme):
    """B = 512 (the per-spring constants repeated to the batch) equals the arms
    stepped 7 at a time (broadcast constants); ``stored`` (the last step's
    stored energy) and ``checked=True`` change nothing; with everything off the
    large batch is still ERAModel.step bit for bit."""
    p = load_params(5)
    B = 512
    plant, model, off = Plant(p, scheme=scheme), ERAModel(p), Plant(with_plant(p, **OFF), scheme="report")
    rng, x, th, om = _start(p, B, 7)
    prev = np.zeros(B, dtype=np.int64)
    S = len(plant.load_offsets)
    stored = None
    for _ in range(12):
        a = rng.integers(0, 32, B)
        mot = rng.uniform(-1, 1, B)
        ld = rng.uniform(-3, 3, (B, S))
        s = plant.step(x, th, om, prev, a, mot, ld)
        fast = plant.step(x, th, om, prev, a, mot, ld, stored=stored, checked=True)
        for j in range(0, B, 7):
            part = plant.step(x[j:j + 7], th[j:j + 7], om[j:j + 7], prev[j:j + 7], a[j:j + 7], mot[j:j + 7],
                              ld[j:j + 7])
            assert np.array_equal(part.x, s.x[j:j + 7]) and np.array_equal(part.omega, s.omega[j:j + 7])
            for k in ENERGY_KEYS:
                assert np.array_equal(part.energy[k], s.energy[k][j:j + 7]), k
        assert np.array_equal(fast.x, s.x) and np.array_equal(fast.theta, s.theta)
        for k in ENERGY_KEYS:
            assert np.array_equal(fast.energy[k], s.energy[k]), k
        r, o = model.step(x, th, om, np.zeros(B), a), off.step(x, th, om, prev, a)
        assert np.array_equal(r.x, o.x) and np.array_equal(r.theta, o.theta) and np.array_equal(r.omega, o.omega)
        stored = {k: s.energy[k] for k in ("elastic", "kinetic", "gravitational")}
        x, th, om, prev = s.x, s.theta, s.omega, a


@pytest.mark.parametrize("scheme", ["report", "rk4"])
@pytest.mark.parametrize("B,load,motor", [(1, "none", True), (64, "held", True), (64, "stages", False),
                                          (300, "stages", True)])
def test_a_step_without_its_books_is_the_same_state_and_electrical_energy_bit_for_bit(scheme, B, load, motor):
    """books=False (the controllers' models): the state, outcome, torque and
    every field of CONTROL_ENERGY_KEYS have the same bytes as the booked step,
    and only those fields are there; on random arms, actions, motors, loads."""
    from era_sim.plant import CONTROL_ENERGY_KEYS

    p = load_params(5)
    plant = Plant(p, scheme=scheme)
    rng, x, th, om = _start(p, B, 11)
    prev = np.zeros(B, dtype=np.int64)
    S = len(plant.load_offsets)
    for _ in range(15):
        a = rng.integers(0, 32, B)
        mot = rng.uniform(-1, 1, B) if motor else 0.0
        ld = {"none": None, "held": rng.uniform(-3, 3, B), "stages": rng.uniform(-3, 3, (B, S))}[load]
        full = plant.step(x, th, om, prev, a, mot, ld)
        lean = plant.step(x, th, om, prev, a, mot, ld, books=False)
        assert sorted(lean.energy) == sorted(CONTROL_ENERGY_KEYS)
        for name in ("x", "theta", "omega", "outcome", "torque", "motor_torque"):
            assert _bits(getattr(lean, name)) == _bits(getattr(full, name)), name
        for k in CONTROL_ENERGY_KEYS:
            assert _bits(lean.energy[k]) == _bits(full.energy[k]), k
        assert _bits(lean.electrical) == _bits(full.electrical)
        x, th, om, prev = full.x, full.theta, full.omega, a
