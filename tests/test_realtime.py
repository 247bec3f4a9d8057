"""Real-time options and instruments (era_sim.rt, issue 19 item 4): the
parameters refuse bad values with one reason and leave the node as it was,
the gc mode is really applied, and missed deadlines are put to their cause."""

from __future__ import annotations

import gc
import math
import os

import numpy as np
import pytest

from era_sim import rt

P = 1_000_000  # 1 ms in ns


@pytest.fixture
def gc_restored():
    """The process's gc state as it was, whatever a test (or a node) set."""
    enabled, thresholds = gc.isenabled(), gc.get_threshold()
    try:
        yield
    finally:
        gc.unfreeze()
        gc.set_threshold(*thresholds)
        (gc.enable if enabled else gc.disable)()


# ------------------------------------------------------------------ parsing
@pytest.mark.parametrize("bad", ["", "Default", "off", 0, None, 1.5])
def test_gc_mode_refuses_anything_but_its_three(bad):
    with pytest.raises(ValueError, match="rt_gc must be one of default, freeze, manual"):
        rt.parse_gc_mode(bad)


def test_cpu_list_forms():
    avail = frozenset({0, 1, 2, 3})
    assert rt.parse_cpu_list("", avail) is None
    assert rt.parse_cpu_list("  ", avail) is None
    assert rt.parse_cpu_list("1", avail) == (1,)
    assert rt.parse_cpu_list(2, avail) == (2,)
    assert rt.parse_cpu_list("3,0-1", avail) == (0, 1, 3)


@pytest.mark.parametrize("bad, why", [
    ("4", "not available"), ("0,7", r"\[7\] not available"), ("-1", "not a core number"),
    ("1-0", "not a core number"), ("x", "not a core number"), ("100000000000", "not available"),
    ("0-999999", "too long"), (float("nan"), "must be a string"), (True, "must be a string"),
    (1.0, "must be a string")])
def test_cpu_list_refuses(bad, why):
    with pytest.raises(ValueError, match=why):
        rt.parse_cpu_list(bad, frozenset({0, 1, 2, 3}))


@pytest.mark.parametrize("bad", [-1, 100, 2**40, True, 1.5, float("nan"), "10"])
def test_fifo_priority_refuses(bad):
    with pytest.raises(ValueError, match="sched_fifo must be an integer priority 1..99, or 0"):
        rt.parse_fifo_priority(bad)
    assert rt.parse_fifo_priority(0) == 0 and rt.parse_fifo_priority(99) == 99


# ------------------------------------------------------------------ gc modes
def test_gc_modes_are_applied(gc_restored):
    ctl = rt.GcControl()
    ctl.apply("freeze")
    assert gc.isenabled() and gc.get_freeze_count() > 0
    ctl.apply("manual")
    assert not gc.isenabled() and gc.get_freeze_count() > 0
    ctl.apply("default")
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_manual_collects_when_due_and_only_then(gc_restored):
    ctl = rt.GcControl()
    ctl.apply("manual")
    gc.set_threshold(50, 10, 10)
    ctl.after_work()
    assert ctl.collections == [0, 0, 0]              # nothing due just after the freeze's collect
    junk = [[i] for i in range(200)]                 # 200 tracked allocations: gen 0 is due
    ctl.after_work()
    assert ctl.collections[0] + ctl.collections[1] + ctl.collections[2] == 1
    assert gc.get_count()[0] < 50
    del junk


def test_default_mode_never_collects_by_hand(gc_restored):
    ctl = rt.GcControl()
    gc.set_threshold(50, 10, 10)
    junk = [[i] for i in range(200)]
    ctl.after_work()
    assert ctl.collections == [0, 0, 0]
    del junk


def test_refused_fifo_says_why_and_leaves_the_policy(monkeypatch):
    before = os.sched_getscheduler(0)

    def refuse(tid, policy, param):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    why = rt.set_fifo(10)
    assert why is not None and "refused" in why and "CAP_SYS_NICE" in why
    assert os.sched_getscheduler(0) == before


# ------------------------------------------------------------------ trace and attribution
def test_tick_trace_keeps_the_newest_in_order():
    tr = rt.TickTrace(4)
    for k in range(6):
        tr.record(k * P, k * P + 10, k * P, 5, 0, 0, 0, 0)
    a = tr.arrays()
    assert list(a["start"]) == [2 * P, 3 * P, 4 * P, 5 * P]


def _timeline(n=20, late_at=10, gap=3 * P, tick_ns=100_000):
    """n ticks 1 ms apart, tick ``late_at`` starting ``gap`` after the one before."""
    start = np.arange(n, dtype=np.int64) * P
    start[late_at:] += gap - P
    sched = start.copy()
    sched[late_at] = start[late_at - 1] + P          # it was due 1 ms after the previous one
    return {"start": start, "end": start + tick_ns, "scheduled": sched,
            "run_delay": np.zeros(n, dtype=np.int64)}


def _primary(res):
    return [c for c, v in res["causes"].items() if v["primary"]]


def test_no_late_tick_no_cause():
    tr = _timeline(gap=P)
    res = rt.attribute(tr, P)
    assert res["late"] == 0 and all(v["ticks"] == 0 for v in res["causes"].values())


def test_a_late_tick_over_a_collection_is_gc():
    tr = _timeline()
    t = int(tr["start"][9])
    tr["gc_start"], tr["gc_end"] = np.array([t + 200_000]), np.array([t + 2_200_000])
    res = rt.attribute(tr, P)
    assert res["late"] == 1 and _primary(res) == ["gc"]
    assert res["causes"]["gc"] == {"ticks": 1, "primary": 1, "total_ms": 2.0, "max_ms": 2.0}


def test_a_long_previous_tick_is_the_tick_callback_less_its_gc():
    tr = _timeline()
    t = int(tr["start"][9])
    tr["end"][9] = t + 2_500_000
    tr["gc_start"], tr["gc_end"] = np.array([t + 100_000]), np.array([t + 600_000])   # 0.5 ms of it gc
    res = rt.attribute(tr, P)
    assert _primary(res) == ["tick callback"]
    assert res["causes"]["tick callback"]["total_ms"] == 2.0
    assert res["causes"]["gc"]["total_ms"] == 0.5


def test_run_queue_wait_is_the_scheduler():
    tr = _timeline()
    tr["run_delay"][10:] = 1_800_000
    res = rt.attribute(tr, P)
    assert _primary(res) == ["scheduler (run queue)"]
    assert res["causes"]["scheduler (run queue)"]["total_ms"] == 1.8
    # the wait explains 1.8 of the 2 ms between the expiry and the start: the wake keeps the rest
    assert math.isclose(res["causes"]["executor wake"]["total_ms"], 0.2)


def test_another_callback_in_the_window():
    tr = _timeline()
    t = int(tr["start"][9])
    tr["other_start"], tr["other_end"] = np.array([t + 150_000]), np.array([t + 1_950_000])
    res = rt.attribute(tr, P)
    assert _primary(res) == ["other callbacks"]
    assert res["causes"]["other callbacks"]["total_ms"] == 1.8


def test_nothing_else_is_the_executor_wake_or_unexplained():
    tr = _timeline()
    res = rt.attribute(tr, P)
    assert _primary(res) == ["executor wake"]          # due at 1 ms, started at 3 ms, nothing ran
    assert math.isclose(res["causes"]["executor wake"]["total_ms"], 2.0)
    tr["scheduled"][10] = tr["start"][10]             # the timer itself says it was due only then
    res = rt.attribute(tr, P)
    assert _primary(res) == ["unexplained"]


def test_jitter_stats_counts_missed_deadlines():
    start = np.cumsum(np.array([0, P, P, 2 * P, P, int(1.2 * P)], dtype=np.int64))
    r = rt.jitter_stats(start, 1e-3)
    assert r["ticks"] == 5 and r["missed_deadlines"] == 1 and r["jitter_max_us"] == 1000.0


# ------------------------------------------------------------------ the nodes
def _sim(ros, **params):
    from rclpy.parameter import Parameter

    from era_sim.sim_node import SimNode

    base = {"n": 5, "mode": "realtime", "control_rate": 500.0, "seed": 0}
    base.update(params)
    return ros.add(SimNode(context=ros.context, parameter_overrides=[Parameter(k, value=v)
                                                                     for k, v in base.items()]))


NO_CORE = max(os.sched_getaffinity(0)) + 1    # a core this process may not use, on any machine
BAD = [("rt_gc", "bogus", "rt_gc must be one of"), ("rt_gc", 3, "rt_gc must be one of"),
       ("rt_gc", True, "rt_gc must be one of"),
       ("cpu_affinity", str(NO_CORE), f"core(s) [{NO_CORE}] not available"),
       ("cpu_affinity", "-1", "not a core number"),
       ("cpu_affinity", "100000000000", "not available"), ("cpu_affinity", float("nan"), "must be a string"),
       ("cpu_affinity", 1.0, "must be a string"),
       ("sched_fifo", -1, "out of range"), ("sched_fifo", 1000, "out of range"),
       ("sched_fifo", float("nan"), "sched_fifo must be an integer"), ("sched_fifo", "high", "sched_fifo must be"),
       ("sched_fifo", 2.5, "sched_fifo must be an integer"),
       ("blas_threads", -1, "out of range"), ("blas_threads", 10**20, "out of range"),
       ("blas_threads", float("nan"), "blas_threads must be an integer"), ("blas_threads", "two", "blas_threads"),
       ("blas_threads", True, "blas_threads must be an integer"), ("blas_threads", 2.5, "blas_threads must be")]


def test_sim_node_refuses_bad_rt_values_and_keeps_ticking(ros, gc_restored):
    from rclpy.parameter import Parameter

    sim = _sim(ros)
    ros.spin_until(lambda: sim.counters["steps"] > 5, what="ticks")
    before = {name: sim.get_parameter(name).value for name in ("rt_gc", "cpu_affinity", "sched_fifo",
                                                                "blas_threads")}
    affinity = os.sched_getaffinity(0)
    for name, value, why in BAD:
        res = sim.set_parameters([Parameter(name, value=value)])[0]
        assert not res.successful, (name, value)
        assert why.lower() in res.reason.lower(), (name, value, res.reason)
        assert res.reason.strip()
    assert {name: sim.get_parameter(name).value for name in before} == before
    assert sim.rt.status()["rt_gc"] == "default" and gc.isenabled()
    assert os.sched_getaffinity(0) == affinity
    steps = sim.counters["steps"]
    ros.spin_until(lambda: sim.counters["steps"] > steps + 5, what="ticks after the refusals")


def test_policy_node_refuses_bad_rt_values(ros, gc_restored):
    from rclpy.parameter import Parameter

    from era_controller.policy_node import PolicyNode

    pol = ros.add(PolicyNode(context=ros.context, parameter_overrides=[Parameter("n", value=5)]))
    for name, value, why in BAD:
        res = pol.set_parameters([Parameter(name, value=value)])[0]
        assert not res.successful and why.lower() in res.reason.lower(), (name, value, res.reason)
    assert pol.get_parameter("rt_gc").value == "default" and gc.isenabled()
    res = pol.set_parameters([Parameter("rt_gc", value="manual")])[0]
    assert res.successful and not gc.isenabled() and pol.rt.status()["rt_gc"] == "manual"


@pytest.mark.parametrize("bad", [-1, 257, 2**70, True, 1.5, float("nan"), float("inf"), 5e-324, "1", None, []])
def test_blas_threads_refuses(bad):
    with pytest.raises(ValueError, match=r"blas_threads must be an integer 1..256, or 0 for the library's default"):
        rt.parse_blas_threads(bad)


def _blas_threads_now() -> int:
    from threadpoolctl import threadpool_info

    return max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")


@pytest.fixture
def blas_restored():
    """The process's BLAS thread count as it was, whatever a node set."""
    before = _blas_threads_now()
    try:
        yield
    finally:
        rt.set_blas_threads(before)


def test_blas_threads_applied_at_start_and_at_runtime(ros, gc_restored, blas_restored):
    """policy_node's process runs numpy's BLAS on one thread by default (its
    spinning workers slowed decisions beside busy processes: era_sim.rt), a
    set changes it at once, 0 gives back the library's own count, and the
    status reads what is in effect (process-wide: another node's change shows)."""
    from rclpy.parameter import Parameter

    from era_controller.policy_node import PolicyNode

    library = rt.blas_threads_library()
    assert library >= 1
    rt.set_blas_threads(2)
    pol = ros.add(PolicyNode(context=ros.context, parameter_overrides=[Parameter("n", value=3)]))
    assert _blas_threads_now() == 1 == pol.rt.status()["blas_threads"]
    assert pol.set_parameters([Parameter("blas_threads", value=3)])[0].successful
    assert _blas_threads_now() == 3 == pol.rt.status()["blas_threads"]
    assert pol.set_parameters([Parameter("blas_threads", value=0)])[0].successful
    assert _blas_threads_now() == library == pol.rt.status()["blas_threads"]
    assert not pol.set_parameters([Parameter("blas_threads", value=-1)])[0].successful
    assert _blas_threads_now() == library
    rt.set_blas_threads(4)                                    # someone else in the process
    assert pol.rt.status()["blas_threads"] == 4
    assert pol.set_parameters([Parameter("blas_threads", value=0)])[0].successful   # the same value: applied
    assert _blas_threads_now() == library and "blas_threads_refused" not in pol.rt.status()
    # more than the library was built for (this numpy's OpenBLAS: MAX_THREADS=64): it caps the count,
    # and the node says so instead of reporting a count it does not run
    assert pol.set_parameters([Parameter("blas_threads", value=256)])[0].successful
    now = _blas_threads_now()
    assert now < 256 and pol.rt.status()["blas_threads"] == now
    assert pol.rt.status()["blas_threads_refused"] == f"blas_threads 256: the BLAS library runs {now} thread(s)"
    assert pol.set_parameters([Parameter("blas_threads", value=1)])[0].successful
    assert _blas_threads_now() == 1 and "blas_threads_refused" not in pol.rt.status()


def test_blas_threads_set_from_another_thread_takes_effect(blas_restored):
    """threadpoolctl lets only the thread that first changed OpenBLAS's count
    change it again, and says nothing to the others: a set from a second
    thread (a node built off the main thread) must still take effect."""
    import threading

    rt.set_blas_threads(1)                       # this thread takes control
    got = []
    t = threading.Thread(target=lambda: got.append(rt.set_blas_threads(3)))
    t.start()
    t.join()
    assert got == [3] and _blas_threads_now() == 3
    assert rt.set_blas_threads(2) == 2 == _blas_threads_now()      # and back here


def test_era_energy_times_its_decisions_on_one_blas_thread_and_gives_the_count_back(blas_restored, monkeypatch):
    """run_energy's timed calls run as policy_node decides (rt.blas_threads: one
    BLAS thread), its other work at the process's count, restored after, also
    when the controller raises."""
    from era_controller import energy
    from era_controller.tracking import load_tracking_controller

    rt.set_blas_threads(3)
    ctl = load_tracking_controller("greedy", n=3)
    seen = []
    act = type(ctl).act

    def timed(self, obs):
        seen.append(_blas_threads_now())
        return act(self, obs)

    monkeypatch.setattr(type(ctl), "act", timed)
    energy.run_energy(ctl, "sine", n=3, episodes=2, seed=1000, timing_calls=3)
    assert seen == [1, 1, 1] and _blas_threads_now() == 3

    def broken(self, obs):
        raise RuntimeError("boom")

    monkeypatch.setattr(type(ctl), "act", broken)
    with pytest.raises(RuntimeError, match="boom"):
        energy.run_energy(ctl, "sine", n=3, episodes=2, seed=1000, timing_calls=3)
    assert _blas_threads_now() == 3


def test_freeze_at_start_is_in_effect(ros, gc_restored):
    sim = _sim(ros, rt_gc="freeze")
    assert gc.isenabled() and gc.get_freeze_count() > 0 and sim.rt.gc.mode == "freeze"


def test_manual_at_start_turns_the_collector_off(ros, gc_restored):
    from rclpy.parameter import Parameter

    from era_controller.policy_node import PolicyNode

    ros.add(PolicyNode(context=ros.context, parameter_overrides=[Parameter("n", value=5),
                                                                 Parameter("rt_gc", value="manual")]))
    assert not gc.isenabled() and gc.get_freeze_count() > 0


def test_bad_rt_value_at_start_is_refused(ros, gc_restored):
    from rclpy.parameter import Parameter

    from era_sim.sim_node import SimNode

    with pytest.raises(ValueError, match="rt_gc must be one of"):
        SimNode(context=ros.context, parameter_overrides=[Parameter("rt_gc", value="fast")])
    with pytest.raises(ValueError, match="not available"):
        SimNode(context=ros.context, parameter_overrides=[Parameter("cpu_affinity", value=str(NO_CORE))])
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_refused_fifo_warns_and_carries_on(ros, monkeypatch):
    from rclpy.parameter import Parameter

    def refuse(tid, policy, param):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "sched_setscheduler", refuse)   # never really SCHED_FIFO in pytest
    sim = _sim(ros)
    res = sim.set_parameters([Parameter("sched_fifo", value=10)])[0]
    assert res.successful
    assert "refused" in sim.rt.status()["sched_fifo_refused"] and sim.rt.status()["sched_fifo"] == 0
    steps = sim.counters["steps"]
    ros.spin_until(lambda: sim.counters["steps"] > steps + 5, what="ticks after the refusal")


def test_refused_fifo_is_forgotten_when_turned_off_and_gc_mode_ends_with_the_node(ros, monkeypatch, gc_restored):
    from rclpy.parameter import Parameter

    def refuse(tid, policy, param):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    sim = _sim(ros)
    assert sim.set_parameters([Parameter("sched_fifo", value=10)])[0].successful
    assert "sched_fifo_refused" in sim.rt.status()
    assert sim.set_parameters([Parameter("sched_fifo", value=0)])[0].successful
    assert "sched_fifo_refused" not in sim.rt.status()
    assert sim.set_parameters([Parameter("rt_gc", value="manual")])[0].successful and not gc.isenabled()
    ros.remove(sim)
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_cpu_affinity_back_to_as_started(ros):
    from rclpy.parameter import Parameter

    affinity = os.sched_getaffinity(0)
    sim = _sim(ros)
    try:
        one = min(affinity)
        assert sim.set_parameters([Parameter("cpu_affinity", value=str(one))])[0].successful
        assert os.sched_getaffinity(0) == {one}
        assert sim.set_parameters([Parameter("cpu_affinity", value="")])[0].successful
        assert os.sched_getaffinity(0) == affinity and sim.rt.status()["cpu_affinity"] == "as started"
    finally:
        rt.set_affinity(affinity)


def test_cpu_affinity_as_it_is_is_accepted(ros):
    from rclpy.parameter import Parameter

    sim = _sim(ros)
    affinity = os.sched_getaffinity(0)
    try:
        res = sim.set_parameters([Parameter("cpu_affinity", value=",".join(map(str, sorted(affinity))))])[0]
        assert res.successful and os.sched_getaffinity(0) == affinity
    finally:
        rt.set_affinity(affinity)


def test_rt_trace_records_ticks(ros):
    sim = _sim(ros, rt_trace=1000)
    ros.spin_until(lambda: sim.counters["steps"] > 30, what="ticks")
    tr = sim.tick_trace()
    assert tr["start"].size >= 25 and np.all(np.diff(tr["start"]) > 0)
    assert np.all(tr["end"] >= tr["start"]) and np.all(tr["cpu"] >= 0)
    assert _sim(ros, rt_trace=0).tick_trace() is None
