"""Bad input, fuzzed: every input is refused with a reason or accepted, never a crash.

Commands, reset requests and actuator YAML are fuzzed at the core (many
examples, fast) and through the ROS nodes (fewer examples: each is a real
message or service call), and every node parameter is set to random values
through the real set-parameters path.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from era_sim.layout import action_of_bools, bit_list, observation_layout, observation_width
from era_sim.params import ParamsError, default_params_path, load_params, params_from_dict
from fuzzing import examples
from era_sim.session import ArmSession, CommandRejected

N = 3
W = observation_width(N)
# The extremes every numeric input is tried with (explicitly below, and as
# part of every random draw): zero both ways, subnormals, huge, non-finite.
TINY = (5e-324, 2.225073858507203e-309)
EXTREME_FLOATS = (0.0, -0.0) + TINY + (1e300, 1.7e308, math.inf, -math.inf, math.nan, -1.0)
EXTREMES = EXTREME_FLOATS + (10**400, True, "1", None, [], {})
floats = st.one_of(st.sampled_from(EXTREME_FLOATS), st.floats(allow_nan=True, allow_infinity=True),
                   st.floats(min_value=-2.0, max_value=2.0), st.floats(min_value=-300.0, max_value=300.0))
uint32 = st.integers(min_value=0, max_value=2**32 - 1)
commands = st.tuples(st.integers(min_value=0, max_value=3),             # episode
                     st.integers(min_value=0, max_value=3),             # step
                     st.one_of(st.integers(min_value=0, max_value=15), uint32),  # action
                     st.lists(st.booleans(), min_size=0, max_size=6))   # clutches
ROS_SETTINGS = settings(max_examples=examples(40),
                        suppress_health_check=[HealthCheck.function_scoped_fixture,
                                               HealthCheck.too_slow])


def _valid_command(sess, episode, step, action, clutches):
    return (episode == sess.episode and step == sess.step_index and action < 2**N
            and len(clutches) == N and list(clutches) == bit_list(action, N))


@settings(max_examples=examples(400))
@given(st.lists(commands, min_size=1, max_size=12))
def test_session_accepts_exactly_the_commands_that_answer_the_current_step(cmds):
    sess = ArmSession(n=N, seed=0)
    sess.start()
    for episode, step, action, clutches in cmds:
        before = sess.state
        valid = _valid_command(sess, episode, step, action, clutches)
        try:
            sess.check_command(episode, step, action, clutches)
        except CommandRejected as exc:
            assert not valid and str(exc)
            assert sess.state is before
            continue
        assert valid
        rec = sess.apply(action)
        assert rec.transition.step == before.step and rec.transition.action == action
        if rec.ended is not None:
            sess.start()


reset_requests = st.fixed_dictionaries({
    "goal": floats, "angle": floats, "velocity": floats,
    "clutches": st.one_of(st.integers(min_value=0, max_value=2**N), uint32)})


def _normal(v):
    return math.isfinite(v) and (v == 0.0 or abs(v) >= 2.2250738585072014e-308)


@settings(max_examples=examples(300))
@given(reset_requests)
@example({"goal": 0.0, "angle": 0.0, "velocity": 1e308, "clutches": 0})  # overflowed the energy
@example({"goal": 0.0, "angle": 0.0, "velocity": 227.0, "clutches": 0})  # just past the limit
@example({"goal": 5e-324, "angle": 0.0, "velocity": 0.0, "clutches": 0})
def test_session_start_options_are_validated_before_anything_moves(req):
    sess = ArmSession(n=N, seed=0)
    first = sess.start()
    p = sess.params
    expect_ok = (all(_normal(req[k]) for k in ("goal", "angle", "velocity"))
                 and abs(req["velocity"]) <= p.velocity_limit
                 and p.angle_min <= req["goal"] <= p.angle_max
                 and p.angle_min <= req["angle"] <= p.angle_max
                 and req["clutches"] < 2**N
                 and np.all(-p.r * req["angle"] >= p.x_min) and np.all(-p.r * req["angle"] <= p.x_max))
    try:
        sess.check_options(req)
    except ValueError as exc:
        assert not expect_ok, f"refused a valid start: {exc}"
        assert sess.state is first and sess.running
        return
    assert expect_ok
    sess.abort()
    s = sess.start(req)
    assert (s.angle, s.velocity, s.goal) == (req["angle"], req["velocity"], req["goal"])
    assert action_of_bools(s.clutches) == req["clutches"]


# ---------------------------------------------------------------- actuator YAML
def _base_doc():
    with open(default_params_path()) as fh:
        return yaml.safe_load(fh)


_BASE = _base_doc()
_PATHS = [("arm", "mass"), ("arm", "length"), ("arm", "angle_min_deg"), ("arm", "angle_max_deg"),
          ("integration", "dt"), ("integration", "control_rate_hz"), ("springs", "displacement_min"),
          ("springs", "displacement_max"), ("springs", "wrap_radius"), ("goal_lock", "window_deg"),
          ("presets", 3, "k"), ("presets", 3, "b"), ("rewards", "goal")]
junk = st.one_of(st.sampled_from(EXTREMES), st.none(), st.booleans(), st.text(max_size=5), floats,
                 st.integers(-5, 5), st.integers(min_value=-10**400, max_value=10**400),
                 st.lists(floats, max_size=5), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


@settings(max_examples=examples(400))
@given(st.lists(st.tuples(st.sampled_from(_PATHS), junk, st.booleans()), min_size=1, max_size=3))
# found by a random run (OverflowError in 1/(rate*dt)); kept
@example([(("integration", "control_rate_hz"), 2.225073858507203e-309, False)])
def test_mutated_actuator_yaml_is_refused_with_a_reason_or_loads_valid(edits):
    doc = copy.deepcopy(_BASE)
    for path, value, delete in edits:
        node = doc
        for key in path[:-1]:
            node = node[key]
        if delete:
            node.pop(path[-1], None)
        else:
            node[path[-1]] = value
    try:
        p = params_from_dict(doc, n=3)
    except ParamsError as exc:
        assert str(exc)  # a reason, naming the field
        return
    # whatever loads is physically sane
    assert p.n == 3 and len(p.k) == len(p.b) == len(p.r) == 3
    assert np.all(p.k > 0) and np.all(p.r > 0) and p.mass > 0 and p.length > 0 and p.dt > 0
    assert p.angle_min < p.angle_max and p.x_min < p.x_max
    assert all(math.isfinite(v) for v in (p.mass, p.length, p.dt, p.angle_min, p.angle_max))


def _numeric_leaves(node, path=()):
    """Every numeric leaf of the packaged YAML that an n=3 load reads."""
    if isinstance(node, dict):
        for key, value in node.items():
            if path == ("presets",) and key != N or path == ("published_table1",) and key != N:
                continue
            yield from _numeric_leaves(value, path + (key,))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _numeric_leaves(value, path + (i,))
    elif isinstance(node, (int, float)) and not isinstance(node, bool):
        yield path


def _field_name(path):
    """The name a ParamsError gives: dotted keys, list indices in brackets."""
    return ".".join(str(k) for i, k in enumerate(path) if not isinstance(k, int) or i == 1)


YAML_LEAVES = list(_numeric_leaves(_BASE))


def test_every_numeric_yaml_field_was_found():
    names = {_field_name(p) for p in YAML_LEAVES}
    assert {"arm.mass", "integration.dt", "integration.control_rate_hz", "goal_lock.velocity",
            "rewards.discount", "reset.omega", "presets.3.k", "presets.3.b", "springs.wrap_radius",
            "published_table1.3.greedy"} <= names
    assert len(YAML_LEAVES) >= 25


@pytest.mark.parametrize("path", YAML_LEAVES, ids=lambda p: ".".join(map(str, p)))
def test_every_numeric_yaml_field_refuses_the_extremes_by_name(path):
    for value in EXTREMES:
        doc = copy.deepcopy(_BASE)
        node = doc
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
        try:
            p = params_from_dict(doc, n=N)
        except ParamsError as exc:
            assert _field_name(path) in str(exc), (path, value, str(exc))
            continue
        # only plain finite, normal numbers in a sane range load
        assert type(value) in (int, float) and _normal(value) and abs(value) < 1e300, (path, value)
        assert p.n == N and np.all(np.isfinite(p.k)) and np.all(np.isfinite(p.b)) and p.dt > 0


@pytest.mark.parametrize("field", ["goal", "angle", "velocity", "clutches"])
def test_every_reset_option_refuses_the_extremes_by_name(field):
    sess = ArmSession(n=N, seed=0)
    first = sess.start()
    for value in EXTREMES:
        req = {"goal": 0.1, "angle": 0.0, "velocity": 0.0, "clutches": 0, field: value}
        try:
            sess.check_options(req)
        except ValueError as exc:
            assert str(exc).startswith(field), (field, value, str(exc))
            assert sess.state is first and sess.running
            continue
        # accepted: a plain finite number in range (None means "not given")
        assert value is None or (type(value) in (int, float) and value in (0.0, -1.0)), (field, value)


def test_yaml_that_would_construct_python_objects_is_refused(tmp_path):
    evil = tmp_path / "evil.yaml"
    marker = tmp_path / "ran"
    evil.write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")
    with pytest.raises(ParamsError):
        load_params(3, str(evil))
    assert not marker.exists()


# ---------------------------------------------------------------- through ROS
rclpy = pytest.importorskip("rclpy", reason="needs the built workspace: source env.sh")
from rclpy.parameter import Parameter  # noqa: E402

from era_msgs.msg import ClutchCommand  # noqa: E402
from era_msgs.srv import ResetEpisode  # noqa: E402
from era_sim.sim_node import SimNode  # noqa: E402
from era_controller.policy_node import PolicyNode  # noqa: E402


@pytest.fixture
def sim_alone(ros):
    sim = ros.add(SimNode(context=ros.context, parameter_overrides=[Parameter("n", value=N),
                                                                     Parameter("seed", value=0)]))
    node = ros.node("fuzzer")
    pub = node.create_publisher(ClutchCommand, "/clutch_command", 10)
    client = node.create_client(ResetEpisode, "/reset_episode")
    ros.spin_until(lambda: pub.get_subscription_count() > 0, what="sim_node to listen")
    return sim, pub, client


@ROS_SETTINGS
@given(commands, st.text(max_size=20))
def test_sim_node_judges_every_fuzzed_command_and_keeps_running(ros, sim_alone, cmd, policy):
    sim, pub, _ = sim_alone
    episode, step, action, clutches = cmd
    s = sim.session
    before, judged = s.state, sum(sim.counters[k] for k in ("commands_accepted", "commands_stale",
                                                             "commands_rejected"))
    valid = _valid_command(s, episode, step, action, clutches)
    pub.publish(ClutchCommand(episode=episode, step=step, action=action, clutches=clutches, policy=policy))
    ros.spin_until(lambda: sum(sim.counters[k] for k in ("commands_accepted", "commands_stale",
                                                          "commands_rejected")) == judged + 1,
                   what="the command to be judged")
    if valid:
        assert s.state is not before and (s.state.step == before.step + 1 or s.state.step == 0)
    else:
        assert s.state is before


@ROS_SETTINGS
@given(reset_requests, st.booleans(), st.integers(min_value=-2**63, max_value=2**63 - 1))
def test_reset_service_refuses_bad_requests_and_keeps_the_episode(ros, sim_alone, req, randomize, seed):
    sim, _, client = sim_alone
    before = sim.session.state
    resp = ros.call(client, ResetEpisode.Request(randomize=randomize, seed=seed, **req))
    if resp.success:
        s = sim.session.state
        assert resp.state.episode == s.episode == before.episode + 1
        if not randomize:
            assert (s.angle, s.velocity, s.goal) == (req["angle"], req["velocity"], req["goal"])
    else:
        assert not randomize and resp.message.startswith("rejected:")
        assert sim.session.state is before and sim.session.running


def test_reset_service_refuses_every_extreme_by_name_and_keeps_the_episode(ros, sim_alone):
    sim, _, client = sim_alone
    for field in ("goal", "angle", "velocity"):
        for value in EXTREME_FLOATS:
            before = sim.session.state
            req = {"goal": 0.1, "angle": 0.0, "velocity": 0.0, field: value}
            resp = ros.call(client, ResetEpisode.Request(randomize=False, seed=-1, clutches=0, **req))
            if value in (0.0, -1.0):  # finite, normal, in range (-1 rad is inside the angle limits)
                assert resp.success, (field, value, resp.message)
                continue
            assert not resp.success and resp.message.startswith(f"rejected: {field}"), (field, value, resp.message)
            assert sim.session.state is before and sim.session.running
    for clutches in (2**N, 2**32 - 1):
        before = sim.session.state
        resp = ros.call(client, ResetEpisode.Request(randomize=False, seed=-1, goal=0.1, clutches=clutches))
        assert not resp.success and resp.message.startswith("rejected: clutches")
        assert sim.session.state is before


param_values = st.one_of(st.booleans(), st.integers(min_value=-2**63, max_value=2**63 - 1), floats,
                         st.text(max_size=12), st.lists(st.integers(-3, 3), max_size=3))
SIM_PARAMS = ["n", "params_file", "mode", "control_rate", "seed", "episodes", "max_episode_steps",
              "command_timeout", "starts", "republish_period", "exit_when_done", "controller",
              "controller_timeout", "wait_for_recorders"]
POLICY_PARAMS = ["n", "params_file", "policy", "checkpoint", "k", "fallback", "load_wait", "load_timeout"]


def _set_and_check(node, name, value):
    before = node.get_parameter(name).value
    result = node.set_parameters([Parameter(name, value=value)])[0]
    after = node.get_parameter(name).value
    if result.successful:
        assert after == value or (isinstance(value, float) and math.isnan(value) and math.isnan(after))
    else:
        assert result.reason and (after == before or (isinstance(before, float) and math.isnan(before)))
    return result.successful


@ROS_SETTINGS
@given(st.sampled_from(SIM_PARAMS), param_values)
def test_sim_node_parameters_fuzzed(ros, sim_alone, name, value):
    sim, pub, _ = sim_alone
    state = sim.session.state
    ok = _set_and_check(sim, name, value)
    if name in ("n", "params_file", "mode", "seed", "max_episode_steps", "starts", "controller",
                "wait_for_recorders"):
        assert not ok  # read-only while running
    assert sim.session.n == N and sim.mode == "lockstep"
    assert sim.control_rate > 0 and math.isfinite(sim.control_rate)
    assert sim.command_timeout > 0 and math.isfinite(sim.command_timeout)
    assert sim.session.state is state or not sim.session.done


@ROS_SETTINGS
@given(st.sampled_from(POLICY_PARAMS), param_values)
def test_policy_node_parameters_fuzzed(ros, name, value):
    # load_wait: every change is judged in the call, even on a busy machine
    pol = ros.add(PolicyNode(context=ros.context, parameter_overrides=[Parameter("n", value=N),
                                                                       Parameter("load_wait", value=10.0)]))
    try:
        label = pol.policy_label
        ok = _set_and_check(pol, name, value)
        if name in ("n", "params_file"):
            assert not ok
        if not ok:
            assert pol.policy_label == label and pol.pending_swap is None
        obs = np.zeros(W)
        obs[observation_layout(N).index["goal"]] = 0.2
        policy = pol.pending_swap[0] if pol.pending_swap else pol.policy
        assert 0 <= policy.act(obs) < 2**N  # whatever runs next is a working policy
    finally:
        ros.remove(pol)


@pytest.fixture
def trainer_and_recorder(ros, tmp_path):
    from era_controller.trainer_node import TrainerNode
    from era_sim.record_node import RecordNode

    trainer = ros.add(TrainerNode(context=ros.context, parameter_overrides=[
        Parameter("n", value=N), Parameter("checkpoint_dir", value=str(tmp_path / "ckpt")),
        Parameter("target_node", value="")]))
    recorder = ros.add(RecordNode(context=ros.context, parameter_overrides=[
        Parameter("output", value=str(tmp_path / "bag"))]))
    return trainer, recorder


TRAINER_PARAMS = ["n", "k", "neighbours", "batch_size", "warmup", "save_every", "updates_per_transition",
                  "eval_episodes", "seed", "checkpoint_dir", "target_node", "bags", "namespaces"]
RECORD_PARAMS = ["topics", "output", "storage", "max_bag_size", "max_episodes", "flush_period"]


@ROS_SETTINGS
@given(st.sampled_from([("trainer", p) for p in TRAINER_PARAMS] + [("record", p) for p in RECORD_PARAMS]),
       param_values)
def test_trainer_and_record_node_parameters_fuzzed(ros, trainer_and_recorder, which, value):
    trainer, recorder = trainer_and_recorder
    node = trainer if which[0] == "trainer" else recorder
    name = which[1]
    ok = _set_and_check(node, name, value)
    if name != "target_node":
        assert not ok  # read-only once running
    else:
        assert ok == isinstance(value, str)
        if ok:
            assert trainer.target_node == value
    assert trainer.trainer.error is None and recorder.writer is not None
