"""The learned tracking controller (era-hybrid artifacts, era distill-track)."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from era_sim.params import load_params
from era_controller.artifacts import CheckpointError, pretrained_dir
from era_controller.energy import run_energy, scaled_params
from era_controller.learning.hybrid import TrackLearned
from era_controller.learning.track_distill import collect_labels, distill_track
from era_controller.policy_node import PolicySpecError, build_policy
from era_controller.tracking import TrackBeam, load_tracking_controller


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A learned controller of one short DAgger iteration (its quality is not the point)."""
    out = str(tmp_path_factory.mktemp("track") / "run")
    summary = distill_track(5, out, iterations=2, episodes=1, tasks=("sine",), epochs=2, hidden=(16, 16),
                            beam_width=2, beam_levels=3, val_episodes=1, log=lambda *_: None)
    return out, summary


def test_distill_track_writes_artifacts_that_load_and_reproduce_their_validation_score(tiny):
    out, summary = tiny
    assert [r["iteration"] for r in summary["iterations"]] == [0, 1]
    assert summary["iterations"][1]["labels"] > summary["iterations"][0]["labels"] > 0
    for name in ("best", "last"):
        assert os.path.isfile(os.path.join(out, name + ".json"))
    ctl = load_tracking_controller(os.path.join(out, "best"), n=5)
    assert isinstance(ctl, TrackLearned) and ctl.k == 32
    meta = json.load(open(os.path.join(out, "best.json")))
    ev = meta["evaluation"]
    row = run_energy(ctl, "sine", n=5, episodes=ev["episodes"], seed=ev["seed"], timing_calls=0)
    assert row.cost == pytest.approx(-ev["mean_return"], rel=1e-12) and row.cost == summary["best_val_cost"]


def test_a_learned_decision_is_in_range_deterministic_and_the_same_for_a_republished_state(tiny):
    ctl = load_tracking_controller(os.path.join(tiny[0], "best"), n=5)
    twin = load_tracking_controller(os.path.join(tiny[0], "best"), n=5)
    from era_sim.track_env import ERATrackVectorEnv
    env = ERATrackVectorEnv(6, params=ctl.params, reference="sine", load="none", autoreset_mode="Disabled")
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        a, m = ctl.act_batch(obs)
        assert a.dtype == np.int64 and np.all((0 <= a) & (a < 32)) and np.all(np.abs(m) <= 1.0)
        a2, m2 = ctl.act_batch(obs)                     # republished: the same answer
        assert np.array_equal(a, a2) and np.array_equal(m, m2)
        b, mb = twin.act_batch(obs)
        assert np.array_equal(a, b) and np.array_equal(m, mb)
        obs, *_ = env.step((a, m))


def test_the_critic_picks_the_best_scored_of_the_actors_neighbours(tiny):
    """act_batch = the argmax, over the k neighbours of the actor's proto-action,
    of the critic's scores of (state, clutch bits, the actor's motor command):
    checked against the stored networks run literally, one candidate at a time."""
    from era_sim.layout import action_bits
    from era_sim.track_env import ERATrackVectorEnv
    from era_controller.artifacts import read_artifact
    from era_controller.learning.checkpoint import layers_of
    from era_controller.learning.policy import mlp_forward
    path = os.path.join(tiny[0], "best")
    meta, tensors = read_artifact(path)
    actor = layers_of(tensors, "actor", meta["actor_sizes"])
    critic = layers_of(tensors, "critic", meta["critic_sizes"])
    ctl = load_tracking_controller(path, n=5)
    small = TrackLearned(ctl.params, actor, critic, meta["obs_offset"], meta["obs_scale"], "torque", 8, safe=False)
    env = ERATrackVectorEnv(4, params=ctl.params, reference="steps", load="none", autoreset_mode="Disabled")
    obs, _ = env.reset(seed=5)
    a, m = small.act_batch(obs)
    s = small.inputs(obs, np.zeros(4))          # the first state of a stream: no load estimate
    out = mlp_forward(s, actor, out="tanh")
    for i in range(4):
        cand = small.scheme(small.scheme.denormalise(out[i:i + 1, 0]), 8)[0]
        q = [mlp_forward(np.concatenate([s[i], action_bits(5)[c], [out[i, 1]]])[None, :], critic)[0, 0]
             for c in cand]
        assert a[i] == cand[int(np.argmax(q))]
        assert m[i] == pytest.approx(out[i, 1], abs=1e-6)


def test_safe_passes_over_a_candidate_the_model_says_leaves_the_range(tiny):
    """A critic that prefers a clutch action driving a spring past its limit:
    safe takes the best of the others, unsafe takes it."""
    ctl = load_tracking_controller(os.path.join(tiny[0], "best"), n=5)
    p = ctl.params
    lay = ctl.layout
    # spring 0 at its upper limit, the arm swinging the way that stretches it: connecting
    # spring 0 (the odd actions) leaves the range
    x = np.full(5, 0.5 * (p.x_min + p.x_max))
    x[0] = p.x_max - 1e-4
    obs = lay.build([[1, 0, 0, 0, 0]], [x], [0.0], [-3.0], [np.zeros(lay.lookahead + 1)])
    f = lay.split(obs)
    every = np.arange(32)
    leaves = ctl.load_observer.plant.step(np.repeat(f.spring_displacement, 32, 0), np.repeat(f.angle, 32),
                                          np.repeat(f.velocity, 32), np.zeros(32, np.int64) + 1, every,
                                          np.zeros(32), np.zeros(32)).outcome != 0
    assert leaves.any() and not leaves.all()
    bad = int(np.flatnonzero(leaves)[0])
    ctl.scores = lambda s, cand, motor: np.where(cand == bad, 1e9, -np.abs(cand - bad).astype(float))
    ctl.actor = [(np.zeros((2, lay.width + 1)), np.zeros(2))]          # motor 0, proto mid
    ctl.reset()
    a, _ = ctl.act_batch(obs)
    assert not leaves[a[0]]
    ctl.safe = False
    ctl.reset()
    a, _ = ctl.act_batch(obs)
    assert a[0] == bad


def test_collect_labels_under_the_planner_follows_its_labels():
    p = load_params(5)
    beam = TrackBeam(p, width=2, levels=3, observer=False)
    X, L, A, M = collect_labels(p, "stair", 2, 11, beam)
    assert len(X) == len(L) == len(A) == len(M) > 0
    # the first state of each episode: no estimate yet; later ones see the stair's load
    assert np.all(L[:2] == 0.0) and np.abs(L).max() > 0.1
    a0, m0 = beam.act_batch(X[:2], load=L[:2])
    assert np.array_equal(a0, A[:2]) and np.array_equal(m0, M[:2])


def test_a_learned_artifact_is_refused_for_another_plant_another_n_or_the_goal_task(tiny):
    path = os.path.join(tiny[0], "best")
    with pytest.raises(CheckpointError, match="another plant.*losses.joint_viscous"):
        load_tracking_controller(path, params=scaled_params(5, None, ["joint_viscous=2"]))
    with pytest.raises(CheckpointError, match="n=5"):
        load_tracking_controller(path, n=8)
    goal = os.path.join(pretrained_dir(), "n5")
    with pytest.raises(CheckpointError, match="goal task, not the track task"):
        load_tracking_controller(goal, n=5)
    # and the other way: a tracking artifact is no goal-task policy
    from era_controller.policies import load_policy
    with pytest.raises(CheckpointError, match="track task, not the goal task"):
        load_policy(path, n=5)
    with pytest.raises(PolicySpecError, match="track task, not the goal task"):
        build_policy(path, "", 0, 5, None, task="goal")
    with pytest.raises(CheckpointError, match="no learned tracking controller shipped for n=3"):
        load_tracking_controller("learned", n=3)
    with pytest.raises(PolicySpecError, match="task track"):
        build_policy("no/such/thing", "", 0, 5, None, task="track")
    assert isinstance(build_policy(path, "", 0, 5, None, task="track"), TrackLearned)
    assert isinstance(build_policy("checkpoint", path, 0, 5, None, task="track"), TrackLearned)


@pytest.mark.parametrize("edit, match", [
    (lambda m: m.update(actor_sizes=[3, 2]), "actor_sizes"),
    (lambda m: m.update(critic_sizes=m["critic_sizes"][:-1] + [2]), "critic_sizes"),
    (lambda m: m.update(k=10 ** 30), "k"),
    (lambda m: m.update(lookahead=0), "lookahead"),
    (lambda m: m.update(lookahead=4), "lookahead 4 differs from the plant's tracking.lookahead 5"),
    (lambda m: m.update(plant=[]), "plant"),
    (lambda m: m.pop("neighbours"), "neighbours"),
])
def test_a_malformed_learned_artifact_is_one_clear_error(tiny, tmp_path, edit, match):
    import shutil
    src = os.path.join(tiny[0], "best")
    for ext in (".json", ".safetensors"):
        shutil.copy(src + ext, str(tmp_path / ("p" + ext)))
    meta = json.load(open(src + ".json"))
    edit(meta)
    json.dump(meta, open(str(tmp_path / "p.json"), "w"))
    with pytest.raises(CheckpointError, match=match):
        load_tracking_controller(str(tmp_path / "p"), n=5)


SHIPPED_TRACK = sorted(int(f[len("track_n"):-len(".json")]) for f in os.listdir(pretrained_dir())
                       if f.startswith("track_n") and f.endswith(".json"))


def test_learned_tracking_controllers_are_shipped_for_n_5_8_and_12():
    assert {5, 8, 12} <= set(SHIPPED_TRACK)


@pytest.mark.parametrize("n", SHIPPED_TRACK)
def test_a_shipped_learned_controller_reproduces_its_recorded_validation_score(n):
    """The shipped artifact's evaluation (mean over its tasks of the episode cost
    on its validation seed) is what the controller does today, exactly."""
    ctl = load_tracking_controller("learned", n=n)
    meta = json.load(open(os.path.join(pretrained_dir(), f"track_n{n}.json")))
    ev = meta["evaluation"]
    costs = [run_energy(ctl, t, n=n, episodes=ev["episodes"], seed=ev["seed"], timing_calls=0).cost
             for t in ev["tasks"]]
    assert float(np.mean(costs)) == pytest.approx(-ev["mean_return"], rel=1e-9)


def test_the_training_networks_and_the_numpy_controller_read_the_same_inputs(tiny):
    """The torch critic on critic_inputs(state, bits, motor), as training feeds it,
    equals TrackLearned.scores, which splits its first layer by that order."""
    import torch
    from era_sim.layout import action_bits
    from era_controller.learning.track_distill import HybridNets
    p = load_params(5)
    nets = HybridNets(5, p.plant.tracking.lookahead, (16, 16), 1e-3, seed=3)
    w = 2 * 5 + 2 + p.plant.tracking.lookahead + 1
    rng = np.random.default_rng(2)
    ctl = nets.policy(p, rng.normal(size=w), rng.uniform(0.5, 2, size=w), "torque", 8)
    from era_controller.learning.hybrid import critic_inputs, network_inputs
    obs, load = rng.normal(size=(3, w)), rng.normal(size=3)
    s = network_inputs(obs, load, ctl.obs_offset, ctl.obs_scale, ctl.load_observer.limit)
    np.testing.assert_array_equal(s, ctl.inputs(obs, load))
    cand, motor = rng.integers(0, 32, (3, 8)), rng.uniform(-1, 1, 3)
    with torch.no_grad():
        x = critic_inputs(torch.as_tensor(s), torch.as_tensor(np.array(action_bits(5))[cand]), torch.as_tensor(motor))
        q_torch = nets.critic.double()(x)[..., 0].numpy()
    np.testing.assert_allclose(ctl.scores(s, cand, motor), q_torch, rtol=1e-5, atol=1e-6)


def test_run_energy_takes_the_actuator_of_a_controller_object_and_refuses_another(tiny):
    ctl = load_tracking_controller(os.path.join(tiny[0], "best"), n=5)
    row = run_energy(ctl, "sine", n=8, episodes=1, seed=3, timing_calls=0)     # n=8 ignored: the controller's
    assert row.n == 5 and row.controller == "learned"
    with pytest.raises(ValueError, match="another actuator"):
        run_energy(ctl, "sine", params=scaled_params(5, None, ["joint_viscous=2"]), episodes=1, timing_calls=0)


def test_era_energy_runs_the_learned_controller_and_every_cost_is_a_finite_json_number(capsys):
    from era_controller.cli import main
    assert main(["energy", "--n", "5", "--controller", "learned", "motor-ideal", "--tasks", "sine",
                 "--episodes", "1", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["controller"] for r in rows] == ["learned", "motor-ideal"]
    assert all(np.isfinite(r["cost"]) and r["cost"] > 0 for r in rows)


@pytest.mark.parametrize("argv", [["--iterations", "0"], ["--tasks"], ["--tasks", "walk"], ["--n", "17"],
                                  ["--k", "0"], ["--hidden", "0"]])
def test_era_distill_track_refuses_bad_arguments_with_exit_2(argv, tmp_path, capsys):
    from era_controller.cli import main
    with pytest.raises(SystemExit) as exc:
        main(["distill-track", "--out", str(tmp_path / "x"), *argv])
    assert exc.value.code == 2 and "error" in capsys.readouterr().err


def test_distill_track_refuses_nothing_to_do_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="iterations"):
        distill_track(5, str(tmp_path / "x"), iterations=0)
    with pytest.raises(ValueError, match="tasks not empty"):
        distill_track(5, str(tmp_path / "x"), tasks=())
    assert not os.path.exists(tmp_path / "x")


def test_distill_track_starts_from_an_earlier_runs_labels_and_refuses_a_bad_file(tiny, tmp_path):
    out, summary = tiny
    earlier = summary["iterations"][-1]["labels"]
    s = distill_track(5, str(tmp_path / "more"), iterations=1, episodes=1, tasks=("sine",), epochs=1,
                      hidden=(16, 16), beam_width=2, beam_levels=3, val_episodes=1, seed=1,
                      start_from=[os.path.join(out, "labels.npz")], log=lambda *_: None)
    assert s["iterations"][0]["labels"] > earlier
    z = np.load(str(tmp_path / "more" / "labels.npz"))
    assert len(z["actions"]) == s["iterations"][0]["labels"]
    bad = tmp_path / "bad.npz"
    np.savez(str(bad), obs=np.zeros((2, 7)), load=np.zeros(2), actions=np.zeros(2, np.int64), motor=np.zeros(2))
    with pytest.raises(ValueError, match="another actuator"):
        distill_track(5, str(tmp_path / "x"), start_from=[str(bad)], log=lambda *_: None)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a labels file"):
        distill_track(5, str(tmp_path / "y"), start_from=[str(tmp_path / "junk.npz")], log=lambda *_: None)
    scalar = tmp_path / "scalar.npz"            # a review's find: len() of a 0-d array was a TypeError
    np.savez(str(scalar), obs=np.zeros((1, 7)), load=np.zeros(1), actions=np.int64(3), motor=np.zeros(1))
    with pytest.raises(ValueError, match=r"actions of shape \(\), expected one per labelled state"):
        distill_track(5, str(tmp_path / "z"), start_from=[str(scalar)], log=lambda *_: None)
