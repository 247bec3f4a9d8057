"""Tracking controllers and era energy: short episodes whose energy books balance."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from era_sim.params import load_params
from era_sim.plant import DISSIPATION_KEYS
from era_sim.track_env import ERATrackEnv
from era_controller.tracking import TRACKING_CONTROLLERS, load_tracking_controller  # + the shipped learned ones


@pytest.mark.parametrize("spec", sorted(TRACKING_CONTROLLERS) + ["learned", "rollout:learned",
                                                                  "rollout+greedy:learned"])
def test_each_controller_runs_a_tracking_episode_whose_energy_balances(spec):
    """Stored change = motor work + load work - mechanical losses, to the
    integrator's error, and the electrical identity, step by step."""
    ctl = load_tracking_controller(spec, n=5)
    env = ERATrackEnv(params=ctl.plant_params, reference="stair", load="task", max_episode_steps=40)
    obs, info = env.reset(seed=7)
    start = info["elastic"] + info["kinetic"] + info["gravitational"]
    flows = 0.0
    while True:
        a, m = ctl.act(obs)
        obs, _, term, trunc, info = env.step((a, np.array([m], np.float32)))
        flows += info["motor_work"] + info["load_work"] - info["hysteresis"] - info["viscous"] - info["coulomb"]
        assert info["motor_electrical"] == pytest.approx(info["motor_work"] + info["copper"] + info["braking"],
                                                         abs=1e-12)
        assert all(info[k] >= 0 for k in DISSIPATION_KEYS)
        if term or trunc:
            break
    end = info["elastic"] + info["kinetic"] + info["gravitational"]
    assert abs((end - start) - flows) < 1e-4
    if spec == "hold":
        assert info["electrical"] == 0.0
    assert 0 <= a < 32 and -1.0 <= m <= 1.0


def test_greedy_with_its_motor_tracks_better_than_clutches_alone_and_both_beat_holding():
    """On held-out sines (seeds 1000-1003, deterministic): the motor levels
    lower the tracking error (measured: 0.20 against 0.22 deg on 8 episodes),
    and any tracking beats locking the clutches, which falls out of range."""
    from era_controller.energy import run_energy
    rows = {c: run_energy(c, "sine", n=5, episodes=4, seed=1000, timing_calls=3) for c in ("greedy", "greedy-clutch",
                                                                                            "hold")}
    assert rows["greedy"].rms_error_deg <= rows["greedy-clutch"].rms_error_deg < rows["hold"].rms_error_deg
    assert rows["greedy-clutch"].motor_j == 0.0 and rows["hold"].electrical_j == 0.0
    assert rows["greedy"].completed == 4 and rows["hold"].completed == 0
    for r in rows.values():
        assert r.residual_j < 1e-4


def test_era_energy_prints_one_row_per_task_and_controller(capsys):
    from era_controller.cli import main
    assert main(["energy", "--n", "3", "--controller", "greedy", "hold", "--tasks", "steps", "gait",
                 "--episodes", "2", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["task"], r["controller"]) for r in rows] == [("steps", "greedy"), ("steps", "hold"),
                                                           ("gait", "greedy"), ("gait", "hold")]
    assert set(rows[0]["dissipated_j"]) == set(DISSIPATION_KEYS)
    with pytest.raises(SystemExit):
        main(["energy", "--controller", "nope"])


def test_a_tracking_controller_refuses_an_actuator_without_a_tracking_section():
    from era_sim.params import load_yaml, params_from_dict
    doc = load_yaml(None)
    doc.pop("tracking")
    with pytest.raises(ValueError, match="no tracking section"):
        load_tracking_controller("greedy", params=params_from_dict(doc, n=5))
    with pytest.raises(ValueError, match="unknown tracking controller"):
        load_tracking_controller("best", n=5)
    assert load_params(5).plant.tracking is not None


def test_fig_energy_draws_an_episode_whose_trace_adds_up(tmp_path, capsys):
    from era_controller.cli import main
    from era_controller.fig_energy import episode_trace

    tr = episode_trace("greedy", "stair", n=3, seed=1000)
    T = len(tr["time"])
    assert T >= 2 and tr["clutches"].shape == (T, 3) and set(np.unique(tr["clutches"])) <= {0, 1}
    assert np.all(np.abs(tr["motor_torque"]) <= load_params(3).plant.motor.torque_limit + 1e-12)
    assert np.any(tr["load_torque"] < 0)                 # the stair load pushes the arm down
    out = tmp_path / "e.png"
    assert main(["fig-energy", "--task", "sine", "--n", "3", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and str(out) in capsys.readouterr().out


def test_the_motor_only_baseline_runs_on_its_own_motor_and_pays_for_holding_the_arm():
    """Springs locked, the YAML's motor_only motor: on the same sines it draws
    at least 50x the ERA greedy's electrical energy (measured: 349 against
    0.29 J in 10 s; the copper loss of holding m g L = 17 N m), at a larger
    error (2.5 against 0.2 deg): the ERA is better on both axes here."""
    from era_controller.energy import run_energy
    base = load_tracking_controller("motor-only", n=5)
    assert base.plant_params.plant.motor == load_params(5).plant.motor_only
    mo = run_energy("motor-only", "sine", n=5, episodes=4, seed=1000, timing_calls=3)
    era = run_energy("greedy", "sine", n=5, episodes=4, seed=1000, timing_calls=3)
    assert mo.completed == 4 and mo.clutch_j == 0.0 and mo.dissipated_j["hysteresis"] == 0.0
    assert mo.electrical_j > 50 * era.electrical_j and era.rms_error_deg < mo.rms_error_deg < 5.0
    assert mo.residual_j < 1e-4
    M = load_params(5).plant.motor_only
    i_hold = 17.0 / (M.gear_ratio * M.torque_constant)   # about the torque of holding the arm level
    assert mo.dissipated_j["copper"] > 0.3 * i_hold ** 2 * M.winding_resistance * 10.0
    with pytest.raises(ValueError, match="bandwidth"):
        load_tracking_controller("motor-only:0", n=5)
    assert load_tracking_controller("motor-only:8", n=5).wn == 8.0


def test_policy_node_refuses_the_motor_only_baseline_for_an_era_arm():
    pytest.importorskip("rclpy", reason="policy_node imports rclpy")
    from era_controller.policy_node import PolicySpecError, build_policy
    with pytest.raises(PolicySpecError, match="another plant"):
        build_policy("motor-only", "", 0, 3, None, task="track")
    assert build_policy("greedy", "", 0, 3, None, task="track").name == "greedy"
    with pytest.raises(PolicySpecError, match="task track"):
        build_policy("lock:pretrained", "", 0, 3, None, task="track")


def test_the_ideal_motor_only_baseline_of_a_held_angle_is_its_copper_loss_exactly():
    """A reference that holds still (sines of amplitude 0): the torque is
    m g L cos(theta) alone, so the energy is R (m g L cos(theta) / (G k_t))^2 x 10 s."""
    import copy
    from era_controller.energy import ideal_motor_only
    from era_sim.params import load_yaml, params_from_dict

    doc = copy.deepcopy(load_yaml(None))
    doc["tracking"]["references"]["sine"]["amplitude_deg"] = [0.0, 0.0]
    p = params_from_dict(doc, n=5)
    row = ideal_motor_only("sine", params=p, n=5, episodes=3, seed=1000)
    M = p.plant.motor_only
    env = ERATrackEnv(params=p, reference="sine", load="none")
    want = []
    for i in range(3):
        env.reset(seed=1000 + i)
        th = env.state["angle"]
        i_hold = p.gravity * p.mass * p.length * math.cos(th) / (M.gear_ratio * M.torque_constant)
        want.append(M.winding_resistance * i_hold ** 2 * 200 / p.control_rate_hz)
    assert row.electrical_j == pytest.approx(np.mean(want), rel=1e-9)
    assert row.dissipated_j["copper"] == pytest.approx(row.electrical_j, rel=1e-12) and row.rms_error_deg == 0.0
    # and on the real sines the computed baseline is what the simulated motor-only controller draws, within 5%
    from era_controller.energy import run_energy
    ideal = ideal_motor_only("sine", n=5, episodes=4, seed=1000)
    sim = run_energy("motor-only", "sine", n=5, episodes=4, seed=1000, timing_calls=3)
    assert abs(sim.electrical_j - ideal.electrical_j) < 0.05 * ideal.electrical_j


def test_beam_estimates_a_constant_load_from_its_own_prediction_misses():
    """A constant 2 N m load the observation does not carry: after a few steps
    the estimate is within 2% of it; a state no prediction leads to (another
    episode) starts the estimate again from zero."""
    from era_controller.tracking import TrackBeam
    from era_sim.track_env import ERATrackVectorEnv

    p = load_params(5)
    env = ERATrackVectorEnv(2, params=p, reference="sine", load="none", autoreset_mode="Disabled")
    ref = 0.2 * np.sin(np.arange(210) / 20.0)
    obs, _ = env.reset(seed=3, options={"reference_trajectory": ref, "load_torque": 2.0})
    ctl = TrackBeam(p, width=4)
    for _ in range(8):
        obs, _, term, trunc, _ = env.step(ctl.act_batch(obs))
        assert not (term | trunc).any()
    ctl.act_batch(obs)
    np.testing.assert_allclose(ctl.load_estimate, 2.0, rtol=0.02)
    jumped = obs.copy()
    jumped[:, ctl.layout.index["angle"]] += 0.3
    ctl.act_batch(jumped)
    assert np.all(ctl.load_estimate == 0.0)
    ctl.reset()
    assert ctl.load_estimate is None


def test_beam_keeps_every_stair_episode_in_range():
    """The headline of docs/energy.md: on the stair task with its load (seeds
    1000-1007), the beam search with its load estimate runs all 8 episodes to
    the end at under 1 deg RMS, and none fewer than the one-step greedy."""
    from era_controller.energy import run_energy
    beam = run_energy("beam", "stair", n=5, episodes=8, seed=1000, timing_calls=0)
    greedy = run_energy("greedy", "stair", n=5, episodes=8, seed=1000, timing_calls=0)
    assert beam.completed == 8 and beam.rms_error_deg < 1.0 and beam.residual_j < 1e-4
    assert greedy.completed <= beam.completed         # (measured: greedy 6 of 8)
    assert beam.electrical_j < 5.0            # against the motor alone's ~370 J (era energy)


@pytest.mark.parametrize("kw", [dict(horizon=6), dict(horizon=-1), dict(width=0), dict(width=5000), dict(levels=0),
                                dict(margin_weight=math.nan), dict(store_weight=-1.0), dict(store_weight=math.inf)])
def test_beam_refuses_bad_settings(kw):
    """(and n = 16's 2^16 actions x 5 levels x 16 wide: too many plant steps a depth)"""
    from era_controller.tracking import TrackBeam
    with pytest.raises(ValueError):
        TrackBeam(load_params(5), **kw)
    with pytest.raises(ValueError, match="at most"):
        TrackBeam(load_params(16))


def test_a_sized_beam_spec_is_the_planner_with_that_width_and_levels_and_a_bad_one_is_one_clear_error(capsys):
    """beam:WxL is TrackBeam(width=W, levels=L), the same decisions, named
    by its size (the default size is plain beam); at n = 12, where the
    default is refused, the refusal names a size that fits, and that size
    loads; a spec of another shape is no tracking spec (era energy's
    argument and policy_node's parameter say which there are), and a size
    out of the planner's ranges is refused by the planner, in both."""
    import argparse

    from era_controller.cli import main
    from era_controller.policy_node import PolicySpecError, build_policy
    from era_controller.tracking import BEAM_SIZED, TrackBeam, is_tracking_spec, tracking_spec
    p = load_params(5)
    sized = load_tracking_controller("beam:4x3", params=p)
    assert isinstance(sized, TrackBeam) and sized.name == "beam:4x3" and sized.width == 4
    assert load_tracking_controller("beam:16x5", params=p).name == "beam"
    obs = ERATrackEnv(params=p, reference="sine", load="task").reset(seed=3)[0][None]
    a1, m1 = sized.act_batch(obs)
    a2, m2 = TrackBeam(p, width=4, levels=3).act_batch(obs)
    assert a1 == a2 and m1 == m2
    with pytest.raises(ValueError, match=r"beam:16x3"):
        load_tracking_controller("beam", n=12)
    with pytest.raises(ValueError, match=r"beam:4096x3"):         # the size it names is one the planner takes
        load_tracking_controller("beam:4096x5", n=4)
    assert load_tracking_controller("beam:16x3", n=12).width == 16
    assert tracking_spec("beam:4x3") == "beam:4x3" and build_policy("beam:4x3", "", 0, 5, None, task="track")
    for bad in ["beam:", "beam:4", "beam:4x", "beam:x3", "beam:4x3x2", "beam:-4x3", "beam:4.0x3", "beam: 4x3",
                "beam:1e308x3", "beam:1234567x3", "beam:\uff14x3", "beam:4X3", "beam:nanx3", "beam:4x3y"]:
        assert not is_tracking_spec(bad), bad
        with pytest.raises(argparse.ArgumentTypeError, match=BEAM_SIZED):
            tracking_spec(bad)
        with pytest.raises(PolicySpecError, match=BEAM_SIZED):
            build_policy(bad, "", 0, 5, None, task="track")
    for out_of_range in ["beam:0x3", "beam:4x0", "beam:5000x3", "beam:4x2000", "beam:999999x999999"]:
        assert is_tracking_spec(out_of_range)
        with pytest.raises(ValueError, match="beam"):
            load_tracking_controller(out_of_range, params=p)
        with pytest.raises(PolicySpecError, match="cannot load"):
            build_policy(out_of_range, "", 0, 5, None, task="track")
    capsys.readouterr()
    assert main(["energy", "--n", "3", "--controller", "beam:2x3", "--tasks", "stair", "--episodes", "1",
                 "--json"]) == 0
    assert [r["controller"] for r in json.loads(capsys.readouterr().out)] == ["beam:2x3"]
    assert main(["energy", "--n", "3", "--controller", "beam:0x3", "--tasks", "stair", "--episodes", "1"]) != 0
    assert "width" in capsys.readouterr().err


def test_beam_answers_a_republished_state_as_before_and_skips_its_estimate():
    """sim_node republishes an unanswered state; the beam answers it with the
    same decision and does not read the repeat as a load."""
    from era_controller.tracking import TrackBeam
    from era_sim.track_env import ERATrackEnv

    p = load_params(5)
    env = ERATrackEnv(params=p, reference="stair", load="task")
    obs, _ = env.reset(seed=11)
    ctl = TrackBeam(p, width=4)
    for _ in range(5):
        a, m = ctl.act(obs)
        obs, *_ = env.step((a, np.array([m], np.float32)))
    first = ctl.act(obs)
    est = ctl.load_estimate.copy()
    assert ctl.act(obs) == first and np.array_equal(ctl.load_estimate, est)


def test_beam_of_one_step_without_extras_is_greedy_over_the_same_levels():
    """horizon 1, no terminal costs, no estimate: the one-step search, so the
    same decisions as greedy with 5 motor levels (its model has one RK4 step,
    greedy's five: on these states they agree)."""
    from era_controller.tracking import TrackBeam, TrackGreedy
    from era_sim.track_env import ERATrackVectorEnv

    p = load_params(3)
    env = ERATrackVectorEnv(16, params=p, reference="sine", load="none", autoreset_mode="Disabled")
    obs, _ = env.reset(seed=5)
    beam = TrackBeam(p, horizon=1, width=4, levels=5, margin_weight=0.0, store_weight=0.0, observer=False)
    greedy = TrackGreedy(p, levels=5)
    agree = []
    for _ in range(30):                       # 480 decisions along greedy's own episodes
        a1, m1 = beam.act_batch(obs)
        a2, m2 = greedy.act_batch(obs)
        agree.append((a1 == a2) & (m1 == m2))
        obs, *_ = env.step((a2, m2))
    assert np.mean(agree) >= 0.98             # measured 0.998: the models' integration differs


def test_the_tracking_specs_in_words_are_what_policy_node_accepts_with_task_track():
    """One list: every concrete spec the words name loads in policy_node with
    task track, every controller it can run is named, and OTHER_PLANT is
    exactly the controllers that drive another plant (which it refuses)."""
    import re

    from era_controller.policy_node import PolicySpecError, build_policy
    from era_controller.tracking import OTHER_PLANT, TRACKING_CONTROLLERS, tracking_specs_text
    words = tracking_specs_text(for_node=True)
    named = [w for w in re.split(r", | or ", words) if " " not in w and "PATH" not in w]
    assert set(TRACKING_CONTROLLERS) - set(OTHER_PLANT) <= set(named) and not set(OTHER_PLANT) & set(named)
    assert {"learned", "rollout:learned", "rollout+greedy:learned"} <= set(named)
    for spec in named:
        assert build_policy(spec, "", 0, 5, None, task="track") is not None
    for spec in sorted(TRACKING_CONTROLLERS):
        ctl = load_tracking_controller(spec, n=5)
        assert (ctl.plant_params is not ctl.params) == (spec in OTHER_PLANT), spec
    for spec in OTHER_PLANT:
        with pytest.raises(PolicySpecError, match="drives another plant"):
            build_policy(spec, "", 0, 5, None, task="track")
    with pytest.raises(PolicySpecError, match=re.escape(words)):
        build_policy("nonsense", "", 0, 5, None, task="track")
