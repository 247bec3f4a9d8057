"""``era video``: an episode or a bag as an MP4 or GIF, the state written on each frame.

    era video --policy lock:pretrained --n 5 --start 3 --out arm.gif
    era video --bag rosbag2_2026_12_16-12_00_00 --episode 2 --out episode2.mp4

Episode mode runs ``--policy`` from report test start ``--start`` of ``--seed``
(what ``era eval --seed`` scores as episode ``--start``). Bag mode draws the
``actuator_state`` messages of one episode (``--episode``; default the first
in the bag), once per step; in a bag of more than one arm or more than one
run, its first recording (``--recording`` for the others). Frames: :func:`era_sim.video.annotate` (arm, goal,
springs; angle, goal, step, return); the file: :func:`era_sim.video.write_video`
(``.mp4`` through imageio-ffmpeg's bundled ffmpeg, or ``.gif``).
"""
from __future__ import annotations

import argparse
import sys
from typing import Iterator, List, Optional

from era_sim.layout import action_of_bools
from era_sim.params import ActuatorParams, load_params
from era_sim.video import FrameState

from .argtypes import checked_float, checked_int, output_file

__all__ = ["add_parser", "episode_states", "bag_states", "bag_episode_runs", "pick_recording"]


def episode_states(policy_spec: str, n: int, start: int = 0, seed: int = 0, params_file=None,
                   max_episode_steps: Optional[int] = None) -> List[FrameState]:
    """The states of one episode of ``policy_spec`` from report start ``start``."""
    from era_sim.env import ERAEnv
    from .policies import load_policy

    env = ERAEnv(n=n, params_file=params_file, max_episode_steps=max_episode_steps, starts="report",
                 report_seed=seed)
    policy = load_policy(policy_spec, n=n, params_file=params_file)
    for _ in range(start):         # resets 0..start-1 take report starts 0..start-1
        env.reset()
    obs, _ = env.reset()
    ret = 0.0

    def now() -> FrameState:
        s = env.state
        return FrameState(s["clutches"], list(s["spring_displacement"]), s["angle"], s["goal"],
                          s["steps"], ret, episode=start)

    out = [now()]
    while True:
        obs, reward, terminated, truncated, _ = env.step(policy.act(obs))
        ret += float(reward)
        out.append(now())
        if terminated or truncated:
            return out


def bag_episode_runs(paths, episode: Optional[int] = None) -> List[List[FrameState]]:
    """Every recording of one episode in the bags' ``actuator_state`` topics
    (``episode``; default the first in the bags), each step once: one per arm
    (``/arm0/actuator_state``, ...), in the order they first appear, and one
    per run of sim_node that the bags recorded.

    A run holds each episode number once, but a bag that recorded more than
    one run holds each run's episode 0, 1, ... again: a state of the episode
    whose step is not past the last one drawn on its topic starts another
    recording of it, unless it is that last state again (republished)."""
    from era_sim.bag import BagError, iter_messages

    runs: List[List[FrameState]] = []
    current: dict = {}           # topic -> (its recording being read, the key of its last state)
    chosen = episode
    for m in iter_messages(paths, topics=["actuator_state"]):
        s = m.msg
        if chosen is None:
            chosen = int(s.episode)
        if int(s.episode) != chosen:
            continue
        step = int(s.step)
        # the arm's state: republished after a new reference, its goal may differ
        key = (step, tuple(bool(c) for c in s.clutches), tuple(float(x) for x in s.spring_displacement),
               float(s.angle), float(s.velocity))
        run, last = current.get(m.topic, (None, None))
        if key == last:
            continue                                   # the state just drawn, again
        if run is None or step <= run[-1].step:       # a recording of the episode starts
            run = []
            runs.append(run)
        current[m.topic] = (run, key)
        ret = (run[-1].episode_return if run else 0.0) + (float(s.reward) if step > 0 else 0.0)
        run.append(FrameState(action_of_bools(s.clutches), list(s.spring_displacement), float(s.angle),
                              float(s.goal), step, ret, episode=chosen))
    if not runs:
        raise BagError(f"no actuator_state of episode {episode if episode is not None else '(any)'} "
                       f"in {paths}")
    return runs


def pick_recording(runs: List[List[FrameState]], recording: int = 1, where="the bags") -> List[FrameState]:
    """The ``recording``-th (from 1) of :func:`bag_episode_runs`' recordings, or a BagError."""
    from era_sim.bag import BagError

    if isinstance(recording, bool) or not isinstance(recording, int) or not 1 <= recording <= len(runs):
        raise BagError(f"episode {runs[0][0].episode} was recorded {len(runs)} time(s) in {where}; "
                       f"recording must be within [1, {len(runs)}], got {recording!r:.40}")
    return runs[recording - 1]


def bag_states(paths, episode: Optional[int] = None, recording: int = 1) -> List[FrameState]:
    """One episode's states from the bags' ``actuator_state`` (each step once):
    its ``recording``-th recording (1: the first; see :func:`bag_episode_runs`)."""
    return pick_recording(bag_episode_runs(paths, episode), recording, paths)


def _params_of_states(states: List[FrameState], n: Optional[int], params_file) -> ActuatorParams:
    return load_params(n or len(states[0].spring_displacement), params_file)


def _run(args: argparse.Namespace) -> int:
    from era_sim.video import annotate, write_video

    if args.bag:
        runs = bag_episode_runs(args.bag, args.episode)
        states = pick_recording(runs, args.recording, args.bag)
        if len(runs) > 1 and args.recording == 1:
            print(f"note: episode {states[0].episode} was recorded {len(runs)} times in these bags (more than one "
                  f"arm, or more than one run of sim_node); drawing the first, --recording 2 to {len(runs)} for "
                  f"the others", file=sys.stderr)
        params = _params_of_states(states, None, args.params_file)
    else:
        states = episode_states(args.policy, args.n, args.start, args.seed, args.params_file,
                                args.max_episode_steps)
        params = load_params(args.n, args.params_file)
    frames: Iterator = (annotate(params, s) for s in states)
    count = write_video(frames, args.out, fps=args.fps)
    print(f"{args.out}: {count} frames, episode {states[0].episode}, return {states[-1].episode_return:.2f}")
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    ap = subparsers.add_parser("video", help="an episode or a bag as an MP4/GIF with the state on each frame")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--policy", default="greedy", help="policy spec to run (episode mode; default greedy)")
    src.add_argument("--bag", nargs="+", default=None, help="bag folder(s) to draw instead (bag mode)")
    ap.add_argument("--n", type=checked_int(1, 16), default=5, help="springs (episode mode)")
    ap.add_argument("--start", type=checked_int(0, 10**6), default=0, help="report test start number")
    ap.add_argument("--seed", type=checked_int(0, 2**32 - 1), default=0, help="report test protocol seed")
    ap.add_argument("--episode", type=checked_int(0, 2**63 - 1), default=None,
                    help="bag mode: the episode number (default: the first in the bag)")
    ap.add_argument("--recording", type=checked_int(1, 2**31 - 1), default=1,
                    help="bag mode: which recording of the episode, for bags of more than one arm or run (default 1)")
    ap.add_argument("--max-episode-steps", type=checked_int(1, 10**6), default=None)
    ap.add_argument("--params-file", default=None)
    ap.add_argument("--fps", type=checked_float(0.1, 1000.0), default=20.0,
                    help="frames per second (default 20, the control rate)")
    ap.add_argument("--out", type=output_file, required=True, help="output file: .mp4 or .gif")
    ap.set_defaults(func=_run)
    return ap
