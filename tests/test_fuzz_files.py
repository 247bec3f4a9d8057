"""Files handed to us, fuzzed: checkpoints and bags are refused with a reason, never crash."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fuzzing import examples

from era_controller.artifacts import CheckpointError, pretrained_path
from era_controller.policies import load_policy

FILE_SETTINGS = settings(max_examples=examples(60),
                         suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    d = tmp_path_factory.mktemp("ckpt")
    src = pretrained_path(3)
    for suffix in (".safetensors", ".json"):
        shutil.copyfile(src + suffix, d / ("policy" + suffix))
    return d


def _copy(shipped, tmp_path):
    d = tmp_path / "c"
    if d.exists():
        shutil.rmtree(d)
    shutil.copytree(shipped, d)
    return d


@FILE_SETTINGS
@given(st.data())
def test_mutated_or_truncated_weights_are_refused(shipped, tmp_path, data):
    d = _copy(shipped, tmp_path)
    blob = bytearray((d / "policy.safetensors").read_bytes())
    if data.draw(st.booleans(), label="truncate"):
        blob = blob[: data.draw(st.integers(0, len(blob) - 1), label="length")]
    else:
        for _ in range(data.draw(st.integers(1, 4), label="flips")):
            i = data.draw(st.integers(0, len(blob) - 1), label="at")
            blob[i] ^= data.draw(st.integers(1, 255), label="xor")
    if bytes(blob) == (d / "policy.safetensors").read_bytes():
        return  # flips that cancelled out: nothing to refuse
    (d / "policy.safetensors").write_bytes(bytes(blob))
    with pytest.raises(CheckpointError) as exc:
        load_policy(str(d), n=3)
    assert str(exc.value)


json_values = st.one_of(st.none(), st.booleans(), st.integers(-3, 70000), st.floats(allow_nan=True),
                        st.text(max_size=6), st.lists(st.integers(-2, 500), max_size=4))


@FILE_SETTINGS
@given(st.sampled_from(["n", "k", "neighbours", "critic_action", "actor_sizes", "critic_sizes",
                        "obs_offset", "obs_scale", "format", "format_version", "tensors_sha256",
                        "critic_action_dim"]), json_values, st.booleans())
def test_metadata_that_lies_is_refused_or_harmless(shipped, tmp_path, key, value, delete):
    d = _copy(shipped, tmp_path)
    meta = json.loads((d / "policy.json").read_text())
    original = meta.get(key)
    if delete:
        meta.pop(key, None)
    else:
        meta[key] = value
    (d / "policy.json").write_text(json.dumps(meta))
    try:
        pol = load_policy(str(d), n=3)
    except CheckpointError as exc:
        assert str(exc)
        return
    # accepted: only if the edit changed nothing that matters, and it still acts in range
    assert not delete and value == original or key == "k"
    assert 0 <= pol.act(np.zeros(9)) < 8


EXTREMES = [0, -0.0, 5e-324, 2.2e-309, 1e300, 1.7e308, float("inf"), float("-inf"), float("nan"), -1,
            10**400, True, "1", None, [], {}]
NUMERIC_META = [("n",), ("k",), ("format_version",), ("critic_action_dim",), ("actor_sizes", 1),
                ("critic_sizes", 0), ("obs_offset", 2), ("obs_scale", 0), ("actuator", "fields", "n"),
                ("actuator", "fields", "mass"), ("actuator", "fields", "dt"),
                ("evaluation", "mean_return"), ("evaluation", "episodes"), ("evaluation", "seed")]


@pytest.mark.parametrize("path", NUMERIC_META, ids=lambda p: ".".join(map(str, p)))
def test_every_numeric_metadata_field_refuses_the_extremes(shipped, tmp_path, path):
    """Each extreme in each numeric field: a CheckpointError naming the field,
    or (for a value that changes nothing that matters) a policy that acts."""
    for i, value in enumerate(EXTREMES):
        d = _copy(shipped, tmp_path / str(i))
        meta = json.loads((d / "policy.json").read_text())
        node = meta
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
        (d / "policy.json").write_text(json.dumps(meta))
        try:
            pol = load_policy(str(d), n=3)
        except CheckpointError as exc:
            assert str(path[0]) in str(exc) or str(path[-1]) in str(exc), (path, value, str(exc))
            continue
        assert type(value) in (int, float) and value in (0, -1), (path, value)  # harmless in that field
        assert 0 <= pol.act(np.zeros(9)) < 8


def test_a_pickle_renamed_to_safetensors_is_never_unpickled(tmp_path):
    import pickle

    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    d = tmp_path / "ckpt"
    d.mkdir()
    (d / "policy.safetensors").write_bytes(pickle.dumps(Evil()))
    shutil.copyfile(pretrained_path(3) + ".json", d / "policy.json")
    with pytest.raises(CheckpointError):
        load_policy(str(d), n=3)
    assert not marker.exists()


# ---------------------------------------------------------------- bags
@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    pytest.importorskip("rclpy", reason="recording a bag needs the built workspace")
    from era_controller.loop import record_nodes, run_loop

    bag = tmp_path_factory.mktemp("bag") / "b"
    factory, _ = record_nodes(str(bag))
    run_loop(n=3, episodes=3, seed=0, extra_nodes=factory, timeout=60)
    return bag


@FILE_SETTINGS
@given(st.data())
def test_corrupted_bags_are_refused_with_a_reason(small_bag, tmp_path, data):
    from era_sim.bag import BagError, read_transitions

    d = tmp_path / "b"
    if d.exists():
        shutil.rmtree(d)
    shutil.copytree(small_bag, d)
    target = data.draw(st.sampled_from(sorted(p.name for p in d.iterdir())), label="file")
    blob = bytearray((d / target).read_bytes())
    if data.draw(st.booleans(), label="truncate"):
        blob = blob[: data.draw(st.integers(0, max(0, len(blob) - 1)), label="length")]
    else:
        for _ in range(data.draw(st.integers(1, 8), label="flips")):
            i = data.draw(st.integers(0, len(blob) - 1), label="at")
            blob[i] ^= data.draw(st.integers(1, 255), label="xor")
    (d / target).write_bytes(bytes(blob))
    try:
        t = read_transitions([d], n=3)
    except BagError as exc:
        assert str(exc)
        return
    # a mutation the reader did not notice (e.g. in padding) still yields valid data
    assert t["obs"].shape[1] == 9 and np.all(np.isfinite(t["obs"]))
    assert np.all((t["action"] >= 0) & (t["action"] < 8))
