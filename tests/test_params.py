import copy
import math

import numpy as np
import pytest
import yaml

from era_sim.params import ActuatorParams, ParamsError, available_presets, load_params

from _era_helpers import raw_yaml

PRESETS = (1, 2, 3, 4, 5, 6, 7, 8, 10, 12, 16)


def test_presets_listed():
    assert available_presets() == PRESETS


@pytest.mark.parametrize("n", PRESETS)
def test_preset_matches_yaml(n):
    d = raw_yaml()
    p = load_params(n)
    assert isinstance(p, ActuatorParams)
    assert p.n == n and p.preset == n
    np.testing.assert_array_equal(p.k, d["presets"][n]["k"])
    np.testing.assert_array_equal(p.b, d["presets"][n]["b"])
    np.testing.assert_array_equal(p.r, [d["springs"]["wrap_radius"]] * n)
    assert np.all(np.diff(p.b) > 0), "spring order must stay ascending b as in the YAML"
    assert p.angle_min == pytest.approx(math.radians(d["arm"]["angle_min_deg"]))
    assert p.angle_max == pytest.approx(math.radians(d["arm"]["angle_max_deg"]))
    assert p.goal_window == pytest.approx(math.radians(d["goal_lock"]["window_deg"]))
    assert p.substeps == 5 and p.dt == d["integration"]["dt"]
    assert p.max_episode_steps == d["integration"]["max_episode_steps"]
    assert p.reward_invalid == -200.0 and p.reward_goal == 100.0
    assert p.inertia == pytest.approx(d["arm"]["mass"] * d["arm"]["length"] ** 2)


def test_frozen_and_readonly():
    p = load_params(3)
    with pytest.raises(Exception):
        p.n = 4
    with pytest.raises(ValueError):
        p.k[0] = 1.0


def _write(tmp_path, doc):
    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump(doc))
    return str(f)


def test_user_file_same_shape(tmp_path):
    f = _write(tmp_path, raw_yaml())
    p = load_params(5, f)
    np.testing.assert_array_equal(p.k, load_params(5).k)


def test_custom_springs(tmp_path):
    d = raw_yaml()
    del d["presets"]
    d["springs"]["k"] = [100.0, 200.0, 300.0]
    d["springs"]["b"] = [10.0, 20.0, 30.0]
    d["springs"]["wrap_radius"] = [0.04, 0.05, 0.06]
    f = _write(tmp_path, d)
    p = load_params(None, f)
    assert p.n == 3 and p.preset is None
    np.testing.assert_array_equal(p.r, [0.04, 0.05, 0.06])
    assert load_params(3, f).n == 3
    with pytest.raises(ParamsError, match="n"):
        load_params(4, f)


def _mutate(fn):
    d = copy.deepcopy(raw_yaml())
    fn(d)
    return d


BAD = [
    ("b length", lambda d: d["presets"][3].__setitem__("b", [1.0, 2.0]), 3, r"presets\.3\.b"),
    ("k length", lambda d: d["presets"][3].__setitem__("k", [1.0, 2.0, 3.0, 4.0]), 3, r"presets\.3\.k"),
    ("negative k", lambda d: d["presets"][3].__setitem__("k", [-1.0, 2.0, 3.0]), 3,
     r"presets\.3\.k\[0\]: must be within \(0, "),
    ("zero radius", lambda d: d["springs"].__setitem__("wrap_radius", 0.0), 3, r"springs\.wrap_radius"),
    ("angle order", lambda d: d["arm"].__setitem__("angle_min_deg", 50.0), 3, r"arm\.angle_min_deg"),
    ("spring order", lambda d: d["springs"].__setitem__("displacement_min", 0.1), 3, r"springs\.displacement_min"),
    ("missing mass", lambda d: d["arm"].pop("mass"), 3, r"missing key arm\.mass"),
    ("missing section", lambda d: d.pop("goal_lock"), 3, r"goal_lock"),
    ("non numeric dt", lambda d: d["integration"].__setitem__("dt", "fast"), 3, r"integration\.dt"),
    ("non numeric k entry", lambda d: d["presets"][3].__setitem__("k", [1.0, "x", 3.0]), 3, r"presets\.3\.k\[1\]"),
    ("bool value", lambda d: d["arm"].__setitem__("gravity", True), 3, r"arm\.gravity"),
    ("bad frame skip", lambda d: d["integration"].__setitem__("control_rate_hz", 30.0), 3, r"control_rate_hz"),
]


@pytest.mark.parametrize("name,fn,n,pattern", BAD, ids=[b[0] for b in BAD])
def test_bad_yaml_names_field(tmp_path, name, fn, n, pattern):
    f = _write(tmp_path, _mutate(fn))
    with pytest.raises(ParamsError, match=pattern):
        load_params(n, f)


def test_params_error_is_value_error():
    assert issubclass(ParamsError, ValueError)


@pytest.mark.parametrize("n", [0, 17, 9, 11])
def test_bad_n(n):
    with pytest.raises(ParamsError, match="n"):
        load_params(n)


def test_unknown_preset_message():
    with pytest.raises(ParamsError, match=r"unknown preset n=9"):
        load_params(9)


def test_not_yaml(tmp_path):
    f = tmp_path / "x.yaml"
    f.write_text("- just\n- a list\n")
    with pytest.raises(ParamsError, match="mapping"):
        load_params(3, str(f))
    with pytest.raises(ParamsError, match="cannot read"):
        load_params(3, str(tmp_path / "missing.yaml"))


@pytest.mark.parametrize("key", [".inf", 5.7, True, 10**400, "²", "05x", -3, 0, 17, "1" * 7])
def test_preset_and_table_keys_must_be_whole_spring_counts(tmp_path, key):
    d = raw_yaml()
    if key is True:
        del d["presets"][1]   # True and 1 are one dict key: keep True alone
    d["presets"][key if not isinstance(key, str) or key != ".inf" else float("inf")] = d["presets"][3]
    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump(d))
    with pytest.raises(ParamsError, match="presets: key .* is not a whole number in"):
        load_params(3, str(f))
    with pytest.raises(ParamsError, match="presets: key"):
        available_presets(str(f))


def test_two_keys_naming_one_preset_are_refused(tmp_path):
    d = raw_yaml()
    d["presets"]["5"] = d["presets"][3]           # 5 and "5": which table is n=5?
    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump(d))
    with pytest.raises(ParamsError, match=r"presets: keys .* both name 5"):
        load_params(5, str(f))


@pytest.mark.parametrize("n", [True, 5.0, "5", 2**70])
def test_a_spring_count_is_checked_before_the_cache(n):
    load_params(1)
    load_params(5)   # warm the cache: True == 1 and 5.0 == 5 must still be refused
    with pytest.raises(ParamsError, match="n: (expected an integer spring count|must be between)"):
        load_params(n)
