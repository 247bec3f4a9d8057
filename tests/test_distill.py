"""era distill: Wolpertinger networks trained by imitating the planner (DAgger)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from era_controller.evaluate import evaluate_policy  # noqa: E402
from era_controller.learning.agent import WolpertingerAgent, WolpertingerConfig  # noqa: E402
from era_controller.learning.distill import fit_labels, labelled_rollout, distill  # noqa: E402
from era_controller.policies import load_policy  # noqa: E402
from era_controller.policies.planner import BeamPlanner  # noqa: E402


def test_rollout_labels_every_visited_state_with_the_teacher():
    agent = WolpertingerAgent(WolpertingerConfig(n=3, k=8, model_targets=False))
    calls = []

    def teacher(o):
        calls.append(o.copy())
        return 5

    X, Y = labelled_rollout(agent.model, None, teacher, np.random.default_rng(0), episodes=4, label_steps=6)
    assert X.shape == (len(calls), 9) and np.all(Y == 5)
    assert 4 <= len(Y) <= 24          # every live arm, at most label_steps each
    np.testing.assert_array_equal(X, np.array(calls))


def test_fit_learns_a_fixed_labelling():
    """The critic's argmax over all actions must come to reproduce the labels."""
    agent = WolpertingerAgent(WolpertingerConfig(n=3, k=8, model_targets=False, seed=1))
    planner = BeamPlanner(n=3, width=8, horizon=6)
    X, Y = labelled_rollout(agent.model, None, planner.act, np.random.default_rng(1), episodes=20, label_steps=10)
    pol0 = agent.greedy_policy()
    before = np.mean(pol0.act_batch(X) == Y)
    fit_labels(agent, X, Y, epochs=60, batch=64, rng=np.random.default_rng(2), max_candidates=1024)
    after = np.mean(agent.greedy_policy().act_batch(X) == Y)
    assert after > max(0.6, before + 0.2), (before, after)


def test_distill_writes_a_checkpoint_that_loads_and_scores_what_it_records(tmp_path):
    out = tmp_path / "d3"
    s = distill(3, str(out), iterations=2, episodes=6, label_steps=8, epochs=3, eval_episodes=12,
                log=lambda *_: None)
    for f in ("best.json", "best.safetensors", "last.json", "iterations.csv", "summary.json", "config.json"):
        assert (out / f).exists(), f
    rows = list(csv.DictReader(open(out / "iterations.csv")))
    assert [int(r["iteration"]) for r in rows] == [0, 1]
    assert int(rows[1]["labels"]) > int(rows[0]["labels"])          # aggregated, not replaced
    meta = json.load(open(out / "best.json"))
    assert meta["extra"]["method"].startswith("DAgger") and meta["n"] == 3 and meta["k"] == 8
    pol = load_policy(str(out / "best.json"), n=3)
    r = evaluate_policy(pol, episodes=12, seed=0)
    assert r.mean_return == pytest.approx(meta["evaluation"]["mean_return"], abs=1e-9)
    assert s["best_score"] == pytest.approx(max(float(r_["eval"]) for r_ in rows), abs=1e-3)


def test_distill_continues_from_saved_labels_and_refuses_another_n(tmp_path):
    a = tmp_path / "a"
    distill(3, str(a), iterations=1, episodes=4, label_steps=5, epochs=2, eval_episodes=8, log=lambda *_: None)
    with np.load(a / "labels.npz") as z:
        first = len(z["labels"])
    assert first > 0
    b = tmp_path / "b"
    distill(3, str(b), iterations=1, episodes=4, label_steps=5, epochs=2, eval_episodes=8,
            data=[str(a / "labels.npz")], log=lambda *_: None)
    with np.load(b / "labels.npz") as z:
        assert len(z["labels"]) > first
        np.testing.assert_array_equal(z["labels"][:first], np.load(a / "labels.npz")["labels"])
    with pytest.raises(ValueError, match="another n"):
        distill(5, str(tmp_path / "c"), iterations=1, episodes=2, data=[str(a / "labels.npz")],
                log=lambda *_: None)


def test_distill_refuses_labels_outside_the_action_range(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, obs=np.zeros((3, 9)), labels=np.array([0, 8, 1]))   # n=3: actions 0..7
    with pytest.raises(ValueError, match="labels outside"):
        distill(3, str(tmp_path / "d"), iterations=1, episodes=2, data=[str(bad)], log=lambda *_: None)


def test_distill_with_torque_neighbours_and_a_bits_critic_round_trips(tmp_path):
    """The n = 16 configuration (critic n + 1 wide, neighbours by torque), at n = 4."""
    out = tmp_path / "tq"
    distill(4, str(out), k=6, iterations=1, episodes=4, label_steps=5, epochs=2, eval_episodes=8,
            neighbours="torque", critic_action="scalar+bits", log=lambda *_: None)
    meta = json.load(open(out / "best.json"))
    assert (meta["neighbours"], meta["critic_action"], meta["critic_action_dim"], meta["k"]) == \
        ("torque", "scalar+bits", 5, 6)
    pol = load_policy(str(out / "best.json"), n=4)
    assert pol.scheme.name == "torque" and pol.k == 6
    r = evaluate_policy(pol, episodes=8, seed=0)
    assert r.mean_return == pytest.approx(meta["evaluation"]["mean_return"], abs=1e-9)


@pytest.mark.parametrize("flag,value", [("--neighbours", "banana"), ("--critic-action", "onehot")])
def test_era_distill_refuses_an_unknown_scheme_with_the_choices(flag, value, capsys):
    from era_controller.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["distill", "--n", "3", flag, value, "--out", "unused"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"invalid choice: '{value}'" in err and flag in err


def _npz_cases(tmp_path):
    """Files that are not labels files, each with the words of its refusal."""
    text = tmp_path / "labels.txt"
    text.write_text("hello\n")                   # numpy took it for a pickle and advised loading it unsafely
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    cut = tmp_path / "cut.npz"
    np.savez(cut, obs=np.zeros((3, 9)), labels=np.zeros(3, np.int64))
    cut.write_bytes(cut.read_bytes()[:60])        # a zip's head, the rest lost
    other = tmp_path / "other.npz"
    np.savez(other, obs=np.zeros((3, 9)))
    objects = tmp_path / "objects.npz"
    np.savez(objects, obs=np.array([{"a": 1}], dtype=object), labels=np.zeros(1, np.int64),  # both kinds' keys
             load=np.zeros(1), actions=np.zeros(1, np.int64), motor=np.zeros(1))
    return [(text, "not an .npz archive"), (empty, "not an .npz archive"), (cut, "not a labels file"),
            (other, "missing the arrays "), (other, "; it holds ['obs']"), (objects, "it holds Python objects"),
            (tmp_path / "missing.npz", "No such file or directory"), (tmp_path, "a folder")]


def test_distill_data_that_is_not_a_labels_file_is_one_clear_error_before_anything_is_written(tmp_path):
    """Found by a new user (distill-track): a text file as --data gave numpy's
    pickle message; ``era distill`` also let a missing key out as a KeyError
    and wrote its folder first."""
    from era_controller.learning.track_distill import distill_track

    for path, words in _npz_cases(tmp_path):
        for run, kind in ((lambda p, out: distill(3, out, iterations=1, episodes=2, data=[p], log=lambda *_: None),
                           "era distill"),
                          (lambda p, out: distill_track(3, out, start_from=[p], log=lambda *_: None),
                           "era distill-track")):
            out = tmp_path / "out"
            with pytest.raises(ValueError) as got:
                run(str(path), str(out))
            msg = str(got.value)
            assert msg.startswith(f"{path}: not a labels file of {kind} (") and words in msg, msg
            assert "pickle" not in msg and "\n" not in msg
            assert not out.exists(), kind


def test_distill_refuses_non_finite_labelled_states(tmp_path):
    bad = tmp_path / "nan.npz"
    np.savez(bad, obs=np.full((2, 9), np.nan), labels=np.zeros(2, np.int64))
    with pytest.raises(ValueError, match="non-finite states"):
        distill(3, str(tmp_path / "d"), iterations=1, episodes=2, data=[str(bad)], log=lambda *_: None)
