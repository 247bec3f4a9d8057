"""era_sim.keepawake: idle-priority spinners that keep the CPUs from halting."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from era_sim.keepawake import ENV, KeepAwake, from_env

pytestmark = pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="Linux only (SCHED_IDLE)")


def _alive(pid: int) -> bool:
    """Running, or anything but a zombie (a reparented child may never be reaped here)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


def _wait_dead(pids, timeout=10.0) -> list:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.05)
    return [p for p in pids if _alive(p)]


def test_one_idle_priority_spinner_pinned_to_each_cpu_and_all_gone_after():
    cpus = sorted(os.sched_getaffinity(0))
    with KeepAwake() as keep:
        pids = keep.pids
        assert len(pids) == len(cpus)
        assert all(_alive(p) for p in pids)
        assert [os.sched_getscheduler(p) for p in pids] == [os.SCHED_IDLE] * len(cpus)
        assert sorted(next(iter(os.sched_getaffinity(p))) for p in pids) == cpus
        assert all(len(os.sched_getaffinity(p)) == 1 for p in pids)
        assert keep.start() is keep and keep.pids == pids  # starting twice starts nothing more
        assert sorted(_spinners_of(os.getpid())) == sorted(pids)
    assert keep.pids == []
    assert _wait_dead(pids, timeout=1.0) == []


def test_spinners_die_with_a_sigkilled_parent():
    code = ("import sys, time; from era_sim.keepawake import KeepAwake\n"
            "k = KeepAwake().start(); print(*k.pids, flush=True); time.sleep(600)\n")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in parent.stdout.readline().split()]
        assert pids and all(_alive(p) for p in pids)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        assert _wait_dead(pids) == []
    finally:
        if parent.poll() is None:
            parent.kill()


def test_from_env_accepts_0_and_1_and_refuses_anything_else():
    assert from_env({}) is None
    assert from_env({ENV: ""}) is None
    assert from_env({ENV: "0"}) is None
    keep = from_env({ENV: "1"})
    assert isinstance(keep, KeepAwake) and keep.pids == []  # not started
    with pytest.raises(ValueError, match="ERA_KEEP_AWAKE must be 0 or 1, got 'yes'"):
        from_env({ENV: "yes"})


def test_cpus_outside_the_affinity_set_are_refused():
    with pytest.raises(ValueError, match="non-empty subset"):
        KeepAwake(cpus=[max(os.sched_getaffinity(0)) + 1000])
    with pytest.raises(ValueError, match="non-empty subset"):
        KeepAwake(cpus=[])


def _exe(name):
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} not on PATH: source env.sh")
    return path


def test_a_node_with_a_bad_keep_awake_value_exits_2_with_the_reason():
    proc = subprocess.run([_exe("sim_node"), "--ros-args", "-p", "n:=3"], capture_output=True, text=True,
                          timeout=60, env=dict(os.environ, ERA_KEEP_AWAKE="banana"))
    assert proc.returncode == 2
    assert "ERA_KEEP_AWAKE must be 0 or 1, got 'banana'" in proc.stderr


def test_era_run_refuses_a_bad_value_and_runs_with_keep_awake_on():
    bad = subprocess.run([_exe("era"), "run", "--n", "3", "--episodes", "1"], capture_output=True, text=True,
                         timeout=120, env=dict(os.environ, ERA_KEEP_AWAKE="2"))
    assert bad.returncode == 2 and "ERA_KEEP_AWAKE must be 0 or 1, got '2'" in bad.stderr
    ok = subprocess.Popen([_exe("era"), "run", "--n", "3", "--episodes", "2", "--seed", "0"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          env=dict(os.environ, ERA_KEEP_AWAKE="1"))
    out, err = ok.communicate(timeout=120)
    assert ok.returncode == 0, err
    assert out.count("episode ") >= 2
    assert _wait_dead(_spinners_of(ok.pid), timeout=5.0) == []  # none outlives the run


def _spinners_of(parent: int) -> list:
    """Live keep-awake spinners started by process ``parent`` (from /proc)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except OSError:
            continue
        argv = [a for a in argv if a]
        if any(b"PR_SET_PDEATHSIG" in a for a in argv) and argv[-1] == str(parent).encode():
            found.append(int(entry))
    return found
