"""era video and the env's rgb_array frames: files that open, frames that match."""
from __future__ import annotations

import numpy as np
import pytest

from era_sim.params import load_params
from era_sim.video import FrameState, annotate, write_video

imageio = pytest.importorskip("imageio.v2", reason="imageio is in requirements.lock")


def _session_bag(tmp_path, policy_spec="greedy", n=3, episodes=3, seeds=(0,), policies=None):
    """A bag of actuator_state as sim_node publishes it (each state once, and
    one state repeated, as a republish gives it); one run of the session for
    each of ``seeds`` (with ``policies``' spec each, default ``policy_spec``),
    recorded into the one bag."""
    from era_sim.bag import BagWriter

    w = BagWriter(tmp_path / "bag")
    w.add_topic("/actuator_state", "era_msgs/msg/ActuatorState")
    for seed, spec in zip(seeds, policies or [policy_spec] * len(seeds)):
        for topic, msg in _session_messages(n, seed, episodes, spec):
            w.write(topic, msg)
    w.close()
    return tmp_path / "bag"


def _session_messages(n, seed, episodes, policy_spec, topic="/actuator_state"):
    """(topic, CDR bytes) of one session's states, in order, the first of each episode twice."""
    from era_sim import cdr
    from era_sim.session import ArmSession
    from era_controller.policies import load_policy

    pol, sess = load_policy(policy_spec, n=n), ArmSession(n=n, seed=seed, starts="report", episodes=episodes)

    def put(s):
        return topic, cdr.encode_state(0, 0, "era_joint", s.episode, s.step, s.angle, s.velocity, s.goal, s.torque,
                                       s.spring_displacement, s.spring_force, s.clutches, s.reward, s.outcome)
    while not sess.done:
        s = sess.start()
        yield put(s)
        yield put(s)              # republished: drawn once
        while True:
            rec = sess.apply(pol.act(s.observation), policy_spec)
            s = rec.state
            yield put(s)
            if rec.ended is not None:
                break


def test_an_episode_and_its_bag_give_the_same_frames(tmp_path):
    """era video's two sources agree: report start 2 run by greedy, and the
    same episode recorded from the session sim_node wraps."""
    from era_controller.video_cli import bag_states, episode_states
    from era_controller.evaluate import run_episodes
    from era_controller.policies import load_policy
    from era_sim.model import report_test_starts

    live = episode_states("greedy", 3, start=2, seed=0)
    recorded = bag_states(_session_bag(tmp_path), episode=2)
    assert [s.step for s in recorded] == list(range(len(live)))
    p = load_params(3)
    for a, b in zip(live, recorded):
        assert np.array_equal(annotate(p, a), annotate(p, b))
    # and the episode is era eval's episode 2: its return and its length
    pol = load_policy("greedy", n=3)
    theta, omega, goal = report_test_starts(3, 0)
    ret, steps, _ = run_episodes(pol, theta, omega, goal, p)
    assert live[-1].episode_return == pytest.approx(ret[2], abs=1e-9)
    assert len(live) == steps[2] + 1


def test_a_bag_of_two_runs_draws_each_recording_of_an_episode_apart(tmp_path, capsys):
    """Found by a new user: a bag that recorded two runs of sim_node holds
    episode 0, 1, 2 twice, and the video stitched both runs' steps into one."""
    from era_controller.cli import main
    from era_controller.video_cli import bag_episode_runs, bag_states, episode_states
    from era_sim.bag import BagError

    bag = _session_bag(tmp_path, seeds=(0, 1))
    for episode in (0, 2):
        runs = bag_episode_runs(bag, episode)
        assert len(runs) == 2
        for seed, run in zip((0, 1), runs):
            live = episode_states("greedy", 3, start=episode, seed=seed)
            assert [f.step for f in run] == list(range(len(live)))
            assert [f.angle for f in run] == [f.angle for f in live]
            assert run[-1].episode_return == pytest.approx(live[-1].episode_return, abs=1e-9)
        assert bag_states(bag, episode) == runs[0] and bag_states(bag, episode, recording=2) == runs[1]
    for bad in (0, 3, True):
        with pytest.raises(BagError, match=r"recorded 2 time\(s\).*within \[1, 2\]"):
            bag_states(bag, 1, recording=bad)
    # one run: one recording, the same states as before
    assert len(bag_episode_runs(_session_bag(tmp_path / "one"), 1)) == 1
    # two runs from the same starts under other policies: step 0's state is the same, and it is not
    # taken for a republish (the reviewer's case)
    same = _session_bag(tmp_path / "same", seeds=(0, 0), policies=("greedy", "pd"))
    for spec, run in zip(("greedy", "pd"), bag_episode_runs(same, 0)):
        live = episode_states(spec, 3, start=0, seed=0)
        assert [(f.step, f.angle) for f in run] == [(f.step, f.angle) for f in live]
    out = tmp_path / "second.gif"
    assert main(["video", "--bag", str(bag), "--episode", "2", "--recording", "2", "--out", str(out)]) == 0
    assert len(imageio.mimread(out)) == len(bag_episode_runs(bag, 2)[1])
    assert main(["video", "--bag", str(bag), "--episode", "2", "--out", str(tmp_path / "first.gif")]) == 0
    assert "episode 2 was recorded 2 times" in capsys.readouterr().err


def test_a_bag_of_two_arms_draws_each_arms_episode_apart(tmp_path):
    """era run --arms 2 --record: /arm0 and /arm1 states interleaved in one bag;
    each arm's episode is one recording of its own, not a split every step."""
    import itertools

    from era_controller.video_cli import bag_episode_runs, episode_states
    from era_sim.bag import BagWriter

    w = BagWriter(tmp_path / "bag")
    arms = [list(_session_messages(3, seed, 2, "greedy", topic=f"/arm{seed}/actuator_state")) for seed in (0, 1)]
    for arm in range(2):
        w.add_topic(f"/arm{arm}/actuator_state", "era_msgs/msg/ActuatorState")
    for pair in itertools.zip_longest(*arms):
        for item in pair:
            if item is not None:
                w.write(*item)
    w.close()
    runs = bag_episode_runs(tmp_path / "bag", 1)
    assert len(runs) == 2
    for seed, run in zip((0, 1), runs):
        live = episode_states("greedy", 3, start=1, seed=seed)
        assert [(f.step, f.angle) for f in run] == [(f.step, f.angle) for f in live]


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_era_video_writes_a_file_that_reads_back_frame_for_frame(tmp_path, suffix, capsys):
    from era_controller.cli import main

    out = tmp_path / f"arm{suffix}"
    assert main(["video", "--policy", "greedy", "--n", "3", "--start", "1", "--out", str(out)]) == 0
    assert "frames" in capsys.readouterr().out
    if suffix == ".gif":
        frames = imageio.mimread(out)
    else:
        frames = list(imageio.get_reader(out, format="FFMPEG").iter_data())
    from era_controller.video_cli import episode_states
    want = episode_states("greedy", 3, start=1)
    assert len(frames) == len(want) and frames[0].shape[:2] == (400, 600)
    ref = annotate(load_params(3), want[-1])
    err = np.abs(np.asarray(frames[-1])[..., :3].astype(int) - ref.astype(int)).mean()
    assert err < (1.0 if suffix == ".gif" else 6.0)   # GIF: a palette; MP4: lossy H.264
    assert not list(tmp_path.glob("*.part*"))


def test_bad_video_requests_are_one_clear_error_and_write_nothing(tmp_path, capsys):
    from era_controller.cli import main

    assert main(["video", "--n", "3", "--out", str(tmp_path / "arm.avi")]) == 2
    assert "must end in one of" in capsys.readouterr().err
    with pytest.raises(ValueError, match="no frames"):
        write_video([], tmp_path / "x.gif")
    for fps in (0.0, float("nan"), float("inf"), -1.0, 1e308):
        with pytest.raises(ValueError, match="fps"):
            write_video([np.zeros((4, 4, 3), np.uint8)], tmp_path / "x.gif", fps=fps)
    (tmp_path / "empty").mkdir()
    assert main(["video", "--bag", str(tmp_path / "empty"), "--out", str(tmp_path / "b.gif")]) == 2
    assert "not a rosbag2 bag" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]


def test_a_caption_survives_a_state_past_its_range():
    p = load_params(3)
    img = annotate(p, FrameState(0b101, [np.nan, np.inf, -1e308], np.nan, 0.2, 5, -200.0))
    assert img.shape == (400, 600, 3) and img.dtype == np.uint8


def test_gymnasium_record_video_films_the_env(tmp_path):
    """The issue: RecordVideo needed moviepy, which was not installed."""
    pytest.importorskip("moviepy", reason="moviepy is in requirements.lock")
    import gymnasium as gym
    import era_sim  # noqa: F401

    env = gym.wrappers.RecordVideo(gym.make("era_sim/ERA-v0", n=3, render_mode="rgb_array"),
                                   str(tmp_path / "videos"), episode_trigger=lambda e: e == 0, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(0)
        done = term or trunc
    env.close()
    (video,) = (tmp_path / "videos").glob("*.mp4")
    assert sum(1 for _ in imageio.get_reader(video, format="FFMPEG").iter_data()) >= 2
