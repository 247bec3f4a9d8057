"""Wolpertinger checkpoints: round trip and every refusal (never unpickles)."""
from __future__ import annotations

import json
import os
import pickle
import shutil

import numpy as np
import pytest
import torch
from safetensors.numpy import save_file as np_save_file

from era_controller.learning.agent import WolpertingerAgent, WolpertingerConfig
from era_controller.artifacts import pretrained_path, shipped_pretrained
from era_controller.learning.checkpoint import (CheckpointError, load_checkpoint_policy, read_checkpoint,
                                                save_checkpoint)
from era_sim.params import actuator_fingerprint, fields_fingerprint, load_params


@pytest.fixture(scope="module")
def agent():
    torch.set_num_threads(1)
    return WolpertingerAgent(WolpertingerConfig(n=3, k=2, actor_hidden=(16, 8), critic_hidden=(16, 8),
                                                critic_action="scalar+bits", seed=3))


@pytest.fixture
def ckpt(agent, tmp_path):
    prefix = save_checkpoint(tmp_path / "ck", agent, evaluation={
        "episodes": 5, "seed": 0, "k": 2, "mean_return": 1.5, "success_rate": 0.2})
    return prefix


def _rewrite_tensors(prefix, fn):
    """Load the tensors (safetensors only), let fn edit the dict, write back, fix the sha."""
    from safetensors.numpy import load_file
    import hashlib
    t = load_file(prefix + ".safetensors")
    fn(t)
    np_save_file(t, prefix + ".safetensors")
    meta = json.load(open(prefix + ".json"))
    meta["tensors_sha256"] = hashlib.sha256(open(prefix + ".safetensors", "rb").read()).hexdigest()
    json.dump(meta, open(prefix + ".json", "w"))


def _edit_meta(prefix, fn):
    meta = json.load(open(prefix + ".json"))
    fn(meta)
    json.dump(meta, open(prefix + ".json", "w"))


def test_round_trip_same_actions(agent, ckpt):
    assert os.path.isfile(ckpt + ".safetensors") and os.path.isfile(ckpt + ".json")
    pol = load_checkpoint_policy(ckpt)
    ref = agent.greedy_policy()
    rng = np.random.default_rng(0)
    obs = np.concatenate([rng.integers(0, 2, (64, 3)), rng.uniform(-0.03, 0.07, (64, 3)),
                          rng.uniform(-1, 0.5, (64, 3))], axis=1)
    assert np.array_equal(pol.act_batch(obs), ref.act_batch(obs))
    assert pol.act(obs[0]) == int(ref.act_batch(obs[:1])[0])
    assert pol.n == 3 and pol.k == 2 and isinstance(pol.name, str)
    # every way of naming it
    for spec in (ckpt + ".safetensors", ckpt + ".json"):
        assert np.array_equal(load_checkpoint_policy(spec).act_batch(obs), ref.act_batch(obs))
    # k override
    assert load_checkpoint_policy(ckpt, k=8).k == 8
    meta, tensors = read_checkpoint(ckpt)
    assert meta["n"] == 3 and meta["evaluation"]["mean_return"] == 1.5
    assert meta["actuator"]["fingerprint"] == actuator_fingerprint(load_params(3))
    assert set(tensors) == {f"{net}.layers.{i}.{w}" for net in ("actor", "critic")
                            for i in range(3) for w in ("weight", "bias")} | {"critic.action_in.weight"}


def test_directory_form(agent, tmp_path):
    d = tmp_path / "dir"
    d.mkdir()
    save_checkpoint(d, agent)
    assert os.path.isfile(d / "policy.safetensors")
    assert load_checkpoint_policy(d).n == 3


def test_wrong_n_refused(ckpt):
    with pytest.raises(CheckpointError, match=r"artifact is for n=3, this actuator has n=5"):
        load_checkpoint_policy(ckpt, n=5)


def test_wrong_actuator_refused(ckpt, tmp_path):
    import yaml
    from era_sim.params import default_params_path
    doc = yaml.safe_load(open(default_params_path()))
    doc["presets"][3]["k"][0] = 360.0
    f = tmp_path / "other.yaml"
    f.write_text(yaml.safe_dump(doc))
    with pytest.raises(CheckpointError, match=r"made for another actuator .* differs in k$"):
        load_checkpoint_policy(ckpt, n=3, params_file=str(f))


def test_bad_k_refused(ckpt):
    with pytest.raises(CheckpointError, match=r"k must be an integer in \[1, 2\^n = 8\]"):
        load_checkpoint_policy(ckpt, k=9)


def test_truncated_safetensors(ckpt):
    data = open(ckpt + ".safetensors", "rb").read()
    open(ckpt + ".safetensors", "wb").write(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="not a valid safetensors file"):
        load_checkpoint_policy(ckpt)


def test_tensor_wrong_shape(ckpt):
    def fn(t):
        t["actor.layers.1.weight"] = np.zeros((8, 15), np.float32)
    _rewrite_tensors(ckpt, fn)
    with pytest.raises(CheckpointError, match=r"actor.layers.1.weight has shape \(8, 15\), "
                                              r"the metadata declares \(8, 16\)"):
        load_checkpoint_policy(ckpt)


def test_missing_and_extra_tensor(ckpt, tmp_path):
    other = str(tmp_path / "copy")
    shutil.copy(ckpt + ".safetensors", other + ".safetensors")
    shutil.copy(ckpt + ".json", other + ".json")
    _rewrite_tensors(ckpt, lambda t: t.pop("critic.layers.2.bias"))
    with pytest.raises(CheckpointError, match=r"missing tensor\(s\) \['critic.layers.2.bias'\]"):
        load_checkpoint_policy(ckpt)
    _rewrite_tensors(other, lambda t: t.__setitem__("extra.w", np.zeros(2, np.float32)))
    with pytest.raises(CheckpointError, match=r"unexpected tensor\(s\) \['extra.w'\]"):
        load_checkpoint_policy(other)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nonfinite_weights(ckpt, bad):
    def fn(t):
        w = t["critic.layers.0.weight"].copy()
        w[2, 1] = bad
        t["critic.layers.0.weight"] = w
    _rewrite_tensors(ckpt, fn)
    with pytest.raises(CheckpointError, match=r"critic.layers.0.weight has 1 non-finite"):
        load_checkpoint_policy(ckpt)


def test_metadata_lies_about_sizes(ckpt):
    _edit_meta(ckpt, lambda m: m.__setitem__("actor_sizes", [9, 32, 8, 1]))
    with pytest.raises(CheckpointError, match=r"actor.layers.0.bias has shape \(16,\), "
                                              r"the metadata declares \(32,\)"):
        load_checkpoint_policy(ckpt)


def test_metadata_lies_about_action_dim(ckpt):
    _edit_meta(ckpt, lambda m: m.__setitem__("critic_action_dim", 1))
    with pytest.raises(CheckpointError, match=r"critic_action_dim 1 does not match critic_action "
                                              r"'scalar\+bits' for n=3 \(expected 4\)"):
        load_checkpoint_policy(ckpt)


def test_metadata_wrong_obs_width(ckpt):
    _edit_meta(ckpt, lambda m: m.__setitem__("actor_sizes", [11, 16, 8, 1]))
    with pytest.raises(CheckpointError, match=r"actor_sizes \[11, 16, 8, 1\] must start with "
                                              r"the observation width 9 \(n=3\)"):
        load_checkpoint_policy(ckpt)


def test_metadata_lies_about_n(ckpt):
    # n=5 declared, but the observation scaling (and the sizes) are for n=3:
    # caught as inconsistent metadata before any weight is read
    def fn(m):
        m["n"] = 5
        m["actuator"]["fields"]["n"] = 5
        m["actuator"]["fingerprint"] = fields_fingerprint(m["actuator"]["fields"])  # a consistent liar
    _edit_meta(ckpt, fn)
    with pytest.raises(CheckpointError, match=r"'obs_offset' must be a list of 13 finite numbers"):
        load_checkpoint_policy(ckpt)
    _edit_meta(ckpt, lambda m: m.update(obs_offset=[0.0] * 13, obs_scale=[1.0] * 13))
    with pytest.raises(CheckpointError, match=r"actor_sizes \[9, 16, 8, 1\] must start with "
                                              r"the observation width 13 \(n=5\)"):
        load_checkpoint_policy(ckpt)


@pytest.mark.parametrize("key,value,msg", [
    ("k", "2", r"'k' must be an integer"),
    ("k", True, r"'k' must be an integer"),
    ("neighbours", "euclid", r"'neighbours' must be one of"),
    ("format_version", 99, r"format_version 99 of era-wolpertinger is not supported"),
    ("obs_scale", [1.0] * 8, r"'obs_scale' must be a list of 9 finite numbers"),
    ("evaluation", {"episodes": 5, "seed": 0, "k": 2, "mean_return": "high"},
     r"'mean_return' must be a finite number"),
])
def test_metadata_types(ckpt, key, value, msg):
    _edit_meta(ckpt, lambda m: m.__setitem__(key, value))
    with pytest.raises(CheckpointError, match=msg):
        load_checkpoint_policy(ckpt)


def test_missing_metadata_key(ckpt):
    _edit_meta(ckpt, lambda m: m.pop("obs_offset"))
    with pytest.raises(CheckpointError, match=r"missing key\(s\) \['obs_offset'\]"):
        load_checkpoint_policy(ckpt)


def test_metadata_not_json(ckpt):
    open(ckpt + ".json", "w").write("{not json")
    with pytest.raises(CheckpointError, match="is not valid JSON"):
        load_checkpoint_policy(ckpt)


def test_mismatched_pair_refused(agent, ckpt, tmp_path):
    other = WolpertingerAgent(WolpertingerConfig(n=3, k=2, actor_hidden=(16, 8), critic_hidden=(16, 8),
                                                 critic_action="scalar+bits", seed=4))
    p2 = save_checkpoint(tmp_path / "ck2", other)
    shutil.copy(p2 + ".safetensors", ckpt + ".safetensors")
    with pytest.raises(CheckpointError, match="does not match the metadata tensors_sha256"):
        load_checkpoint_policy(ckpt)


def test_missing_files(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint_policy(tmp_path / "nothing")


class _Marker:
    """Unpickling this would create a marker file."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


@pytest.mark.parametrize("name", ["evil.pt", "evil.pkl", "evil"])
def test_pickle_never_unpickled(tmp_path, name):
    marker = tmp_path / "PWNED"
    payload = pickle.dumps({"w": _Marker(str(marker))})
    # sanity: the payload really would create the marker if unpickled (in a scratch dir)
    probe = tmp_path / "probe"
    pickle.loads(pickle.dumps(_Marker(str(probe))))
    assert probe.exists()
    # handed in as .pt/.pkl, and disguised as <prefix>.safetensors next to a valid-looking json
    path = tmp_path / name
    path.write_bytes(payload)
    if name == "evil":
        (tmp_path / "evil.safetensors").write_bytes(payload)
        (tmp_path / "evil.json").write_text(json.dumps({"format": "era-wolpertinger"}))
        spec = tmp_path / "evil.safetensors"
    else:
        spec = path
    with pytest.raises(CheckpointError):
        load_checkpoint_policy(spec)
    assert not marker.exists()


def test_torch_save_file_refused(agent, ckpt, tmp_path):
    marker = tmp_path / "PWNED2"
    torch.save({"w": _Marker(str(marker))}, ckpt + ".safetensors")
    with pytest.raises(CheckpointError, match="pickle / zip"):
        load_checkpoint_policy(ckpt)
    assert not marker.exists()


def test_atomic_write_leaves_no_temp(agent, tmp_path):
    save_checkpoint(tmp_path / "a", agent)
    save_checkpoint(tmp_path / "a", agent)   # overwrite
    assert sorted(os.listdir(tmp_path)) == ["a.json", "a.safetensors"]


def test_pretrained_missing_lists_shipped():
    shipped = shipped_pretrained()
    missing = max(set(range(1, 17)) - set(shipped))  # a preset with no shipped checkpoint
    with pytest.raises(CheckpointError, match=rf"no pretrained checkpoint for n={missing}; shipped: "):
        pretrained_path(missing)
    if shipped:
        with pytest.raises(CheckpointError, match="n=" + str(shipped[0])):
            pretrained_path(missing)


@pytest.mark.parametrize("path,value,field", [
    (("arm", "mass"), 10.0, "mass"), (("arm", "length"), 0.7, "length"),
    (("integration", "dt"), 0.005, "dt"), (("rewards", "goal"), 50.0, "reward_goal"),
    (("rewards", "invalid"), -100.0, "reward_invalid"), (("goal_lock", "window_deg"), 2.0, "goal_window"),
    (("integration", "max_episode_steps"), 200, "max_episode_steps")])
def test_the_fingerprint_refuses_another_physics_naming_the_field(ckpt, tmp_path, path, value, field):
    """An artifact made for the packaged actuator is refused for one whose
    mass, length, time step, rewards or episode rules differ, by name."""
    import yaml
    from era_sim.params import default_params_path
    doc = yaml.safe_load(open(default_params_path()))
    doc[path[0]][path[1]] = value
    if path == ("integration", "dt"):
        doc["integration"]["control_rate_hz"] = 20.0  # 10 substeps: still whole
    f = tmp_path / "other.yaml"
    f.write_text(yaml.safe_dump(doc))
    with pytest.raises(CheckpointError, match=rf"made for another actuator .* differs in .*\b{field}\b"):
        load_checkpoint_policy(ckpt, n=3, params_file=str(f))
    # the same file with the packaged numbers loads
    g = tmp_path / "same.yaml"
    g.write_text(yaml.safe_dump(yaml.safe_load(open(default_params_path()))))
    assert load_checkpoint_policy(ckpt, n=3, params_file=str(g)).n == 3


def test_a_version_1_artifact_is_refused_until_upgraded(ckpt):
    from era_controller.artifacts import legacy_fingerprint_v1, upgrade_artifact
    meta = json.load(open(ckpt + ".json"))
    old = dict(meta, format_version=1, actuator={"n": 3, "fingerprint": legacy_fingerprint_v1(load_params(3)),
                                                 "source": "packaged"})
    json.dump(old, open(ckpt + ".json", "w"))
    with pytest.raises(CheckpointError, match=r"format_version 1 .*era artifact upgrade"):
        load_checkpoint_policy(ckpt)
    upgrade_artifact(ckpt)
    assert load_checkpoint_policy(ckpt).n == 3
    assert json.load(open(ckpt + ".json"))["upgraded_from"]["format_version"] == 1
    # an artifact for another k/b/r is not upgraded for this actuator
    json.dump(dict(old, actuator={"n": 3, "fingerprint": "0" * 64}), open(ckpt + ".json", "w"))
    with pytest.raises(CheckpointError, match="not upgraded"):
        upgrade_artifact(ckpt)


def test_special_files_are_never_opened(ckpt, tmp_path):
    """A link to /proc/kmsg (reads block forever), a FIFO, a directory: refused
    from their stat alone, in well under a second."""
    import time
    cases = []
    if os.path.exists("/proc/kmsg"):
        d = tmp_path / "kmsg"
        d.mkdir()
        shutil.copy(ckpt + ".safetensors", d / "policy.safetensors")
        os.symlink("/proc/kmsg", d / "policy.json")
        cases.append((d, r"empty \(or a /proc-style file"))
    f = tmp_path / "fifo"
    f.mkdir()
    os.mkfifo(f / "policy.json")
    shutil.copy(ckpt + ".safetensors", f / "policy.safetensors")
    cases.append((f, "is a FIFO, not a regular file"))
    w = tmp_path / "weights_fifo"
    w.mkdir()
    shutil.copy(ckpt + ".json", w / "policy.json")
    os.mkfifo(w / "policy.safetensors")
    cases.append((w, "is a FIFO, not a regular file"))
    for path, msg in cases:
        t = time.monotonic()
        with pytest.raises(CheckpointError, match=msg):
            load_checkpoint_policy(path)
        assert time.monotonic() - t < 1.0


def test_a_sparse_oversized_weights_file_is_refused_before_any_tensor_is_read(ckpt):
    """The weights file must be exactly what the declared shapes need: a file
    grown to 1.2 GB (sparse: no disk used) is refused from its size alone."""
    with open(ckpt + ".safetensors", "r+b") as fh:
        fh.truncate(1_200_000_000)
    with pytest.raises(CheckpointError, match=r"is 1200000000 bytes \(limit"):
        load_checkpoint_policy(ckpt)


def test_declared_shapes_beyond_the_weight_limit_are_refused_from_the_metadata(ckpt):
    from era_controller.artifacts import MAX_TENSOR_BYTES

    def fn(m):
        m["actor_sizes"] = [9, 65536, 65536, 1]
    _edit_meta(ckpt, fn)
    with pytest.raises(CheckpointError, match=rf"declares \d+ bytes of weights \(limit {MAX_TENSOR_BYTES}\)"):
        load_checkpoint_policy(ckpt)
