"""The installed executables, as separate processes over DDS (loopback)."""

from __future__ import annotations

import math

import shutil
import signal
import subprocess
import sys

import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")
from rclpy.parameter import Parameter  # noqa: E402

from era_msgs.msg import EpisodeSummary  # noqa: E402
from era_sim.rosutil import STREAM_QOS  # noqa: E402
from era_controller.policy_node import PolicyNode  # noqa: E402


def _exe(name):
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} not on PATH: source env.sh (make setup puts install/<pkg>/lib/<pkg> there)")
    return path


def test_sim_node_executable_runs_its_episodes_against_an_in_process_controller(ros):
    from era_sim.dds import in_loopback_setup

    assert in_loopback_setup()
    ros.add(PolicyNode(context=ros.context, parameter_overrides=[Parameter("n", value=3)]))
    node = ros.node("listener")
    got = []
    node.create_subscription(EpisodeSummary, "/episodes", got.append, STREAM_QOS)
    proc = subprocess.Popen([_exe("sim_node"), "--ros-args", "-p", "n:=3", "-p", "episodes:=3",
                             "-p", "seed:=0", "-p", "starts:=report"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        try:
            ros.spin_until(lambda: len(got) == 3, timeout=60, what="3 episodes from the sim_node process")
        except TimeoutError:
            # say where it stood: the sim's own log, the controller's counters, the graph
            proc.send_signal(signal.SIGINT)
            try:
                out, _ = proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, _ = proc.communicate()
            pol = [n for n in ros.nodes if isinstance(n, PolicyNode)]
            raise AssertionError(f"episodes seen {[e.episode for e in got]}; policy counters "
                                 f"{pol[0].counters if pol else None}; publishers of /actuator_state "
                                 f"{[i.node_name for i in node.get_publishers_info_by_topic('/actuator_state')]}; "
                                 f"sim_node output:\n{out[-4000:]}") from None
        assert proc.wait(timeout=30) == 0  # exits by itself once its episodes have run
    finally:
        if proc.poll() is None:
            proc.kill()
    out = proc.stdout.read()
    assert [e.episode for e in got] == [0, 1, 2]
    assert "sim_node counters: steps=" in out


@pytest.mark.fault
def test_policy_node_executable_stops_cleanly_on_sigterm_and_logs_its_latency():
    proc = subprocess.Popen([_exe("policy_node"), "--ros-args", "-p", "n:=3"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # wait for the start-up line, then ask it to stop
        line = proc.stdout.readline()
        assert "policy greedy for n=3" in line, line
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    # no state came, so no decision: the count without a latency ("nan us" before)
    out = proc.stdout.read()
    assert "policy greedy: 0 decisions\n" in out and "nan" not in out, out


def test_policy_node_with_a_bad_initial_policy_says_so_and_runs_its_fallback():
    # an unknown initial policy: the node says so and runs its fallback
    proc = subprocess.run([sys.executable, "-c",
                           "import rclpy, sys; from rclpy.parameter import Parameter;"
                           "from era_controller.policy_node import PolicyNode;"
                           "rclpy.init(); n = PolicyNode(parameter_overrides=[Parameter('policy', value='bogus')]);"
                           "print('LABEL', n.policy_label); n.destroy_node(); rclpy.shutdown()"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "LABEL greedy" in proc.stdout
    assert "unknown policy spec 'bogus'" in proc.stderr


@pytest.mark.parametrize("args, words", [
    (["--policy", "bogus"], "cannot load policy 'bogus': unknown policy spec 'bogus'"),
    (["--policy", "/nonexistent/art"], "cannot load policy '/nonexistent/art': no artifact at"),
])
def test_closed_loop_with_a_policy_that_does_not_load_fails_instead_of_running_the_fallback(args, words):
    """Found by a new user: closed_loop / era run with a misspelled policy ran
    greedy and exited 0. A run made for a policy fails without it (policy_node
    alone still runs its fallback, above)."""
    proc = subprocess.run([_exe("closed_loop"), "--n", "3", "--episodes", "1", *args], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    errors = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(errors) == 1 and errors[0].startswith("closed_loop: ") and words in errors[0], errors
    assert "episode" not in proc.stdout.replace("episodes=1", "")     # nothing ran


def test_closed_loop_summary_of_one_episode_has_no_nan():
    """One episode has no standard error: said so, not "+- nan" (a new user's report)."""
    proc = subprocess.run([_exe("closed_loop"), "--n", "3", "--episodes", "1", "--quiet"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("summary:")]
    assert line.startswith("summary: 1 episode  mean return ") and "(one episode: no s.e.)" in line, line
    assert "nan" not in proc.stdout and "decision latency p50 " in proc.stdout


@pytest.mark.fault
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_closed_loop_ctrl_c_prints_what_ran_and_exits_130(sig):
    """Ctrl-C or SIGTERM mid-run: the summary of what ran, exit 130, promptly
    (the signal only sets a flag: see era_sim.rosutil.StopSignals)."""
    import threading
    import time

    proc = subprocess.Popen([_exe("closed_loop"), "--n", "3", "--episodes", "1000000"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    # drain stdout all along: a full pipe would block the loop in print()
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60
        while not any(line.startswith("episode") for line in list(lines)):
            assert time.monotonic() < deadline and proc.poll() is None, "closed_loop printed no episode line"
            time.sleep(0.05)
        proc.send_signal(sig)
        assert proc.wait(timeout=30) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=10)
    out = "".join(lines)
    assert "interrupted after" in out and "of 1000000 episodes" in out
    assert "summary:" in out and "control steps in" in out


@pytest.mark.parametrize("exe, args, words", [
    ("sim_node", ["-p", "n:=99"], "n: must be between 1 and 16, got 99"),
    ("sim_node", ["-p", "mode:=foo"], "parameter mode must be one of"),
    ("sim_node", ["-p", "control_rate:=-1.0"], "control_rate out of range"),
    ("sim_node", ["-p", "wait_for_recorders:=-1"], "wait_for_recorders out of range"),
    # found by a new user: a negative one ran every episode for one step
    ("sim_node", ["-p", "max_episode_steps:=-5"], "max_episode_steps: expected a whole number within [1, "),
    ("policy_node", ["-p", "n:=99"], "policy_node: n: must be between 1 and 16, got 99"),
    ("policy_node", ["-p", "fallback:=foo"], "policy_node: fallback: cannot load policy 'foo'"),
    # the tracking task's reason names the parameter it is for (it said "policy" for the fallback)
    ("policy_node", ["-p", "task:=track", "-p", "fallback:=foo"],
     "policy_node: fallback: task track: 'foo': one of beam, greedy,"),
    ("record_node", ["-p", "storage:=foo"], "parameter storage must be one of"),
    ("trainer_node", ["-p", "n:=99"], "n: must be between 1 and 16, got 99"),
    # found by a new user: these were taken, then the learner process stopped and the node idled
    ("trainer_node", ["-p", "save_every:=0"], "save_every must be a whole number >= 1, got 0"),
    ("trainer_node", ["-p", "warmup:=-5"], "warmup must be a whole number >= 1, got -5"),
    ("trainer_node", ["-p", "updates_per_transition:=.nan"], "updates_per_transition must be a finite number > 0"),
    ("trainer_node", ["-p", "eval_episodes:=0"], "eval_episodes must be a whole number within [1, 10000000], got 0"),
])
def test_a_bad_startup_parameter_gives_one_line_and_exit_2(exe, args, words, tmp_path):
    """One line naming the reason, status 2, no second traceback from a
    destroy_node that reads what __init__ never set."""
    proc = subprocess.run([_exe(exe), "--ros-args", *args], capture_output=True, text=True, timeout=60,
                          cwd=tmp_path)
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"{exe}: ") and words in lines[0], lines


@pytest.mark.parametrize("exe", ["sim_node", "policy_node", "record_node", "trainer_node"])
def test_a_node_executable_answers_help_and_a_malformed_command_line_without_starting(exe, tmp_path):
    """Found by a new user: ``trainer_node --help`` started the node, and
    ``-p target_node:=`` ended in rcl's traceback."""
    import time

    t0 = time.monotonic()
    helped = subprocess.run([_exe(exe), "--help"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert helped.returncode == 0 and helped.stdout.startswith(f"{exe}: ") and "ros2 run" in helped.stdout, helped
    assert helped.stderr == "" and time.monotonic() - t0 < 30
    bad = subprocess.run([_exe(exe), "--ros-args", "-p", "n:="], capture_output=True, text=True, timeout=60,
                         cwd=tmp_path)
    assert bad.returncode == 2, (bad.returncode, bad.stderr)
    lines = [ln for ln in (bad.stdout + bad.stderr).splitlines() if ln.strip()]
    assert lines == [f"{exe}: bad --ros-args: Couldn't parse parameter override rule: '-p n:='"], lines
    assert list(tmp_path.iterdir()) == []       # nothing started, nothing written


def test_two_arms_of_closed_loop_get_different_starts():
    """arm i draws its starts with seed + i: two arms are not one arm twice."""
    from era_controller.loop import run_loop

    res = run_loop(n=3, episodes=3, seed=0, starts="train", arms=2)
    starts = {arm: [(e["start_angle"], e["goal"]) for e in sorted(res.episodes, key=lambda e: e["episode"])
                    if e["arm"] == arm] for arm in (0, 1)}
    assert len(starts[0]) == len(starts[1]) == 3
    assert starts[0] != starts[1]
    again = run_loop(n=3, episodes=3, seed=0, starts="train", arms=1)
    assert [(e["start_angle"], e["goal"]) for e in sorted(again.episodes, key=lambda e: e["episode"])] == starts[0]


def test_the_loops_steady_rate_counts_the_episodes_after_the_first_over_their_time():
    """LoopResult.steady_steps_per_s: the steps of episodes 2..N over the time
    from the first summary to the last (the start left out); NaN without two."""
    from era_controller.loop import LoopResult, run_loop

    r = LoopResult(episodes=[{"steps": 7}, {"steps": 10}, {"steps": 30}], summary_times=[5.0, 6.0, 9.0], steps=47)
    assert r.steady_steps_per_s() == 10.0
    # two arms: each its own first summary left out, the rates summed
    two = LoopResult(episodes=[{"arm": 0, "steps": 5}, {"arm": 1, "steps": 9}, {"arm": 0, "steps": 20},
                               {"arm": 1, "steps": 40}], summary_times=[1.0, 2.0, 3.0, 6.0])
    assert two.steady_steps_per_s() == 20 / 2 + 40 / 4
    assert math.isnan(LoopResult(episodes=[{"steps": 3}], summary_times=[1.0]).steady_steps_per_s())
    res = run_loop(n=3, episodes=4, seed=0, starts="train")
    assert len(res.summary_times) == 4 and res.summary_times == sorted(res.summary_times)
    assert 0 < res.steady_steps_per_s() < float("inf")


def test_the_demo_launch_file_ends_when_sim_node_exits():
    """ros2launch is not on PyPI, so the launch file is read, not run: it
    must register a Shutdown on sim_node's exit, else `ros2 launch ...
    episodes:=20` never returns (policy_node keeps running)."""
    import ast
    import os

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                        "src", "era_controller", "launch", "demo.launch.py")
    tree = ast.parse(open(path).read())
    calls = {n.func.id: n for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
    assert "RegisterEventHandler" in calls and "OnProcessExit" in calls and "Shutdown" in calls
    handler = calls["OnProcessExit"]
    target = next(k.value.id for k in handler.keywords if k.arg == "target_action")
    assert target == "sim"
    returned = next(n for n in ast.walk(tree) if isinstance(n, ast.Return))
    assert "done" in ast.unparse(returned)  # the handler is in the LaunchDescription


@pytest.mark.parametrize("cmd", [["get", "bad name", "policy"], ["set", "/no such/node", "policy", "pd"]])
def test_era_param_with_a_node_name_no_service_can_have_is_one_line_and_exit_2(cmd):
    out = subprocess.run([_exe("era"), "param", *cmd, "--timeout", "1"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"era param: {cmd[1]!r} is not a node name: Invalid service name")


@pytest.mark.fault
def test_era_param_set_waits_for_a_checkpoint_loaded_in_the_background():
    """policy_node with load_wait 0: every checkpoint goes on loading in the
    background; `era param set` says so, waits until the parameter reads
    the new value and exits 0 (a swap that will happen is not a failure)."""
    from era_controller.artifacts import pretrained_path

    # n = 12: its network takes about 1.2 s to load here, so the set's zero wait always
    # ends first (with n = 3, 63 ms, the load beat it once in 10 stress runs and the set
    # answered at once)
    pol = subprocess.Popen([_exe("policy_node"), "--ros-args", "-p", "n:=12", "-p", "load_wait:=0.0"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        path = pretrained_path(12)
        out = subprocess.run([_exe("era"), "param", "set", "/policy_node", "checkpoint", path, "--timeout", "30"],
                             capture_output=True, text=True, timeout=90)
        assert out.returncode == 0, (out.stdout, out.stderr)
        assert "loaded in the background" in out.stdout
        got = subprocess.run([_exe("era"), "param", "get", "/policy_node", "checkpoint"],
                             capture_output=True, text=True, timeout=60)
        assert got.stdout.strip() == path
    finally:
        pol.terminate()
        pol.wait(timeout=30)
