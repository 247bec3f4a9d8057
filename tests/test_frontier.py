"""era frontier: the ERA's and the motor-only baseline's error/power points,
the matched-error ratio, and era energy's --scale (the sensitivity runs)."""

from __future__ import annotations

import math

import pytest

from era_sim.params import ParamsError, load_params
from era_controller.energy import run_energy, scaled_params
from era_controller.frontier import frontier, matched_ratios


def _pt(err, power, valid=True, charged=None, setting=0.0):
    return {"setting": setting, "rms_error_deg": err, "power_w": power,
            "charged_power_w": power if charged is None else charged, "valid": valid}


def test_matched_ratios_interpolate_in_log_power_and_fall_back_to_the_ideal():
    motor = [_pt(2.0, 10.0), _pt(4.0, 1000.0), _pt(8.0, 5.0, valid=False)]
    era = [_pt(3.0, 1.0, charged=2.0, setting=1), _pt(1.0, 0.5, setting=2), _pt(9.0, 0.1, setting=3),
           _pt(3.0, 0.1, valid=False, setting=4), _pt(6.0, 1.0, setting=5)]
    out = {m["setting"]: m for m in matched_ratios(era, motor, ideal_power=40.0)}
    assert 4 not in out                                   # an ERA point that lost an episode is not matched
    assert out[1]["against"] == "interpolated" and out[1]["motor_power_w"] == pytest.approx(100.0)
    assert out[1]["ratio"] == pytest.approx(2.0 / 100.0) and out[1]["motor_points_valid"]
    assert out[2]["against"] == "ideal" and out[2]["ratio"] == pytest.approx(0.5 / 40.0)
    assert out[3]["against"] == "none" and math.isnan(out[3]["ratio"])
    assert out[5]["motor_power_w"] == pytest.approx(math.sqrt(1000.0 * 5.0)) and not out[5]["motor_points_valid"]


def test_a_frontier_on_sines_puts_the_era_far_below_the_motor_alone():
    """Two weights and two bandwidths on 2 sine episodes: every point ran
    its episodes, the motor-only points draw tens of watts (holding the arm),
    the ERA's under one, and the matched ratio is the quotient of the two."""
    r = frontier("sine", n=3, weights=(0.01, 1.0), bandwidths=(5.0, 15.0), episodes=2, seed=1000, controller="greedy")
    assert all(p["valid"] for p in r["era"] + r["motor_only"])
    assert all(p["power_w"] > 10.0 for p in r["motor_only"]) and all(p["charged_power_w"] < 2.0 for p in r["era"])
    lo, hi = r["era"]
    assert lo["rms_error_deg"] < hi["rms_error_deg"] and lo["power_w"] > hi["power_w"]   # the weight trades them
    first, second = r["matched"]
    # at 0.19 deg the ERA is more accurate than either motor-only point (1.44 deg): against the ideal
    assert first["against"] == "ideal" and 0 < first["ratio"] < 0.05
    assert first["ratio"] == pytest.approx(first["era_power_w"] / r["ideal_power_w"])
    assert second["against"] == "none" and second["rms_error_deg"] > max(p["rms_error_deg"] for p in r["motor_only"])
    assert r["ideal_power_w"] > 10.0


def test_scale_multiplies_one_plant_field_and_refuses_bad_ones():
    p = load_params(5)
    assert scaled_params(5, None, []) is p
    q = scaled_params(5, None, ["spring_loss_factor=2", "motor_only.winding_resistance=0.5", "joint_coulomb=0"])
    assert q.plant.losses.spring_loss_factor == 2 * p.plant.losses.spring_loss_factor
    assert q.plant.motor_only.winding_resistance == 0.5 * p.plant.motor_only.winding_resistance
    assert q.plant.losses.joint_coulomb == 0.0 and q.plant.motor == p.plant.motor
    more = run_energy("greedy-clutch", "sine", params=q, episodes=2, timing_calls=0)
    base = run_energy("greedy-clutch", "sine", params=p, episodes=2, timing_calls=0)
    assert more.dissipated_j["coulomb"] == 0.0 < base.dissipated_j["coulomb"]
    for bad in ("spring_loss_factor", "x=2", "spring_loss_factor=nan", "spring_loss_factor=-1",
                "spring_loss_factor=1e308", "motor_only.regenerative=2", "regenerative=2",
                "motor_only.nope=2", "tracking.episode_steps=2", ""):
        with pytest.raises(ValueError, match="--scale"):
            scaled_params(5, None, [bad])
    # in range as a factor, out of range as a value: the YAML's own check names the field
    for bad, field in (("torque_constant=0", "motor.torque_constant"), ("coulomb_velocity=5e-324", "coulomb_velocity"),
                       ("motor_only.gear_ratio=1e6", "motor_only.gear_ratio")):
        with pytest.raises(ParamsError, match=field):
            scaled_params(5, None, [bad])
    from era_controller.tracking import load_tracking_controller
    with pytest.raises(ValueError, match="torque_limit must be > 0"):
        load_tracking_controller("motor-only", params=scaled_params(5, None, ["motor_only.torque_limit=0"]))


def test_an_ideal_beyond_the_motor_limit_is_flagged_and_a_worse_era_prints_as_a_multiple():
    from era_controller.frontier import _table

    era = [_pt(1.0, 0.5, setting=1), _pt(3.0, 90.0, setting=2)]
    motor = [_pt(2.0, 10.0), _pt(4.0, 1000.0)]
    out = matched_ratios(era, motor, ideal_power=40.0, ideal_valid=False)
    assert out[0]["against"] == "ideal" and not out[0]["motor_points_valid"]
    r = {"task": "t", "n": 3, "episodes": 1, "seed": 0, "controller": "beam", "ideal_power_w": 40.0,
         "ideal_within_limit": 0, "era": [], "motor_only": [], "matched": out}
    text = _table(r)
    assert "beyond its torque limit" in text and "ratio x0.90" in text and "1/80" in text


@pytest.mark.parametrize("spec", ["rollout:learned", "rollout+greedy:learned"])
def test_era_frontier_runs_a_learned_controller_at_its_own_weight_and_refuses_another(capsys, spec):
    """The learned networks were trained at the YAML's energy weight: that is the
    default for them, and another weight is one clear error (exit 2), not a traceback."""
    import json

    from era_controller.cli import main
    argv = ["frontier", "--controller", spec, "--tasks", "sine", "--bandwidths", "15",
            "--episodes", "1", "--seed", "1000"]
    assert main(argv + ["--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert [p["setting"] for p in row["era"]] == [load_params(5).plant.tracking.energy_weight]
    assert row["controller"] == spec and row["era"][0]["valid"]
    assert main(argv + ["--weights", "0.01", "0.1"]) == 2           # refused before anything runs
    captured = capsys.readouterr()
    assert "tracking.energy_weight" in captured.err and captured.out == ""


def test_era_frontier_refuses_an_actuator_file_without_a_tracking_section(tmp_path, capsys):
    import yaml

    from era_controller.cli import main
    from era_sim.params import default_params_path
    data = yaml.safe_load(open(default_params_path()))
    data.pop("tracking", None)
    path = tmp_path / "no_tracking.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["frontier", "--params-file", str(path), "--tasks", "sine", "--episodes", "1"]) == 2
    assert "no tracking section" in capsys.readouterr().err


def test_era_frontier_also_runs_more_controllers_on_the_same_episodes_tables_and_plots_them(tmp_path, capsys):
    """--also: each extra ERA controller's points (a learned one at its own weight,
    one given twice or as --controller once) and matched ratios beside the main
    one's, in the table, the JSON and the plot."""
    import json

    from era_controller.cli import main
    from era_controller.frontier import _table
    argv = ["frontier", "--controller", "greedy", "--weights", "0.01", "0.1", "--also", "rollout:learned",
            "greedy-clutch", "greedy-clutch", "greedy", "--tasks", "sine", "--bandwidths", "15", "--episodes", "1",
            "--seed", "1000"]
    out = tmp_path / "f.png"
    assert main(argv + ["--json", "--out", str(out)]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert [p["setting"] for p in row["era"]] == [0.01, 0.1]
    assert [a["controller"] for a in row["also"]] == ["rollout:learned", "greedy-clutch"]
    also = {a["controller"]: a for a in row["also"]}
    assert [p["setting"] for p in also["rollout:learned"]["era"]] == [0.01]        # its own weight
    assert [p["setting"] for p in also["greedy-clutch"]["era"]] == [0.01, 0.1]
    alone = run_energy("rollout:learned", "sine", 5, 1, 1000, timing_calls=0)
    assert also["rollout:learned"]["era"][0]["rms_error_deg"] == alone.rms_error_deg
    assert len(also["greedy-clutch"]["matched"]) == 2 and out.stat().st_size > 10_000
    table = _table(row)
    assert "ERA rollout:learned" in table and "matched: ERA rollout:learned weight 0.01" in table
    assert "matched: ERA weight 0.1" in table               # the main controller's lines keep their form
    widths = {len(line.split(" 0.01 ")[0]) for line in table.splitlines() if line.startswith("ERA ")
              and " 0.01 " in line}
    assert len(widths) == 1                                  # one column for every controller's name


def test_era_frontier_also_runs_a_searching_controller_at_the_default_weights_beside_a_learned_one(capsys):
    import json

    from era_controller.cli import main
    from era_controller.frontier import WEIGHTS
    assert main(["frontier", "--controller", "rollout:learned", "--also", "greedy-clutch", "--tasks", "sine",
                 "--bandwidths", "15", "--episodes", "1", "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert [p["setting"] for p in row["era"]] == [0.01]
    assert [p["setting"] for p in row["also"][0]["era"]] == list(WEIGHTS)


def test_era_frontier_refuses_a_missing_learned_controller_before_running_anything(capsys):
    from era_controller.cli import main
    assert main(["frontier", "--n", "3", "--controller", "greedy", "--also", "learned", "--tasks", "sine",
                 "--episodes", "1"]) == 2
    captured = capsys.readouterr()
    assert "no learned tracking controller shipped for n=3" in captured.err and captured.out == ""


# --- --plant-scale: the simulated plant differs from the controllers' model ---------------------------------------

def test_a_mismatched_plant_is_simulated_while_the_controller_keeps_its_model():
    """run_energy(plant=q): the env is q (no Coulomb friction dissipated), the
    controller's decisions are those of its own model p, step for step: the
    same as a loop of q's env driven by a controller built on p."""
    import numpy as np

    from era_sim.track_env import ERATrackVectorEnv
    from era_controller.tracking import load_tracking_controller
    p, q = load_params(5), scaled_params(5, None, ["joint_coulomb=0"])
    row = run_energy("greedy-clutch", "sine", params=p, plant=q, episodes=2, seed=1000, timing_calls=0)
    assert row.dissipated_j["coulomb"] == 0.0 and row.plant == q.source
    ctl = load_tracking_controller("greedy-clutch", params=p)
    assert ctl.params is p
    env = ERATrackVectorEnv(2, params=q, reference="sine", load="none", autoreset_mode="Disabled")
    obs, _ = env.reset(seed=1000)
    se, steps, alive = 0.0, 0, np.ones(2, dtype=bool)
    while alive.any():
        obs, _, term, trunc, info = env.step(ctl.act_batch(obs))
        se += float(np.sum(np.where(alive, info["tracking_error"], 0.0) ** 2))
        steps += int(alive.sum())
        alive &= ~(term | trunc)
    assert row.rms_error_deg == pytest.approx(math.degrees(math.sqrt(se / steps)), rel=1e-12)
    known = run_energy("greedy-clutch", "sine", params=q, episodes=2, seed=1000, timing_calls=0)
    assert known.plant is None and known.rms_error_deg != row.rms_error_deg     # the model that knows decides otherwise


def test_a_mismatched_plant_scales_the_motor_only_baselines_own_motor():
    """The motor-only controller drives the big motor of the simulated plant
    (TrackingController.plant_of): its resistance doubled there doubles the
    copper loss and leaves the motion (a torque source) as it was."""
    p, q = load_params(5), scaled_params(5, None, ["motor_only.winding_resistance=2"])
    base = run_energy("motor-only", "gait", params=p, episodes=2, seed=1000, timing_calls=0)
    hot = run_energy("motor-only", "gait", params=p, plant=q, episodes=2, seed=1000, timing_calls=0)
    assert hot.rms_error_deg == base.rms_error_deg
    assert hot.dissipated_j["copper"] == pytest.approx(2.0 * base.dissipated_j["copper"], rel=1e-12)


def test_a_learned_artifact_runs_on_a_mismatched_plant_and_is_refused_as_its_model():
    q = scaled_params(5, None, ["spring_loss_factor=2"])
    row = run_energy("learned", "sine", params=load_params(5), plant=q, episodes=1, seed=1000, timing_calls=0)
    assert row.completed == 1 and row.plant == q.source
    with pytest.raises(ValueError, match="another plant"):
        run_energy("learned", "sine", params=q, episodes=1, seed=1000, timing_calls=0)


def test_a_plant_with_another_n_or_tracking_section_is_refused():
    from dataclasses import replace

    from era_sim.params import with_plant
    from era_controller.energy import mismatch_check
    p = load_params(5)
    other_weight = with_plant(p, tracking=replace(p.plant.tracking, energy_weight=0.5))
    heavier = replace(p, mass=2 * p.mass)
    for bad, match in ((load_params(3), "n = 3"), (other_weight, "tracking section"), (heavier, "differs in mass")):
        with pytest.raises(ValueError, match=match):
            mismatch_check(p, bad)
        with pytest.raises(ValueError, match=match):
            run_energy("greedy-clutch", "sine", params=p, plant=bad, episodes=1, timing_calls=0)
    mismatch_check(p, scaled_params(5, None, ["joint_viscous=2"]))      # losses and motors may differ
    from era_controller.energy import energy_row
    with pytest.raises(ValueError, match="differs in mass"):                # the computed baseline too
        energy_row(("sine", "motor-ideal"), params=p, plant=heavier, episodes=1)
    with pytest.raises(ValueError, match="differs in mass"):
        frontier("sine", n=5, weights=(0.01,), bandwidths=(), episodes=1, controller="greedy-clutch",
                 params=p, plant=heavier)                                   # its runs check (run_energy)


def nominal_model_source() -> str:
    return load_params(5).source


def test_plant_scale_in_the_cli_runs_the_learned_controller_and_refuses_bad_factors(capsys):
    """era frontier --plant-scale: the learned controller runs (under --scale it
    is refused), the ideal motor-only floor is computed on the scaled plant, the
    JSON and table name the plant; a bad factor is one clear error (exit 2)."""
    import json

    from era_controller.cli import main
    argv = ["frontier", "--controller", "rollout:learned", "--tasks", "sine", "--bandwidths", "15",
            "--episodes", "1", "--seed", "1000"]
    assert main(argv + ["--json"]) == 0
    (nominal,) = json.loads(capsys.readouterr().out)
    assert main(argv + ["--json", "--plant-scale", "joint_viscous=4"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert nominal["plant"] is None and "joint_viscous=4" in row["plant"] and row["era"][0]["valid"]
    assert row["ideal_power_w"] > nominal["ideal_power_w"]             # more friction for the ideal motor to beat
    assert row["era"][0]["rms_error_deg"] != nominal["era"][0]["rms_error_deg"]
    assert row["model"] == nominal_model_source() and nominal.get("model") is None
    assert main(argv + ["--plant-scale", "joint_viscous=4"]) == 0
    assert "simulated plant: " in capsys.readouterr().out
    assert main(argv + ["--scale", "joint_viscous=4"]) == 2                 # the artifact refuses the model
    captured = capsys.readouterr()
    assert "another plant" in captured.err and "--plant-scale changes the simulated plant" in captured.err
    assert captured.out == ""
    for bad in ("joint_viscous=nan", "joint_viscous=1e308", "joint_viscous=inf", "joint_viscous", "=2", "",
                "nope=2", "torque_constant=0", "coulomb_velocity=5e-324", "gear_ratio=0",
                "torque_limit=2", "motor_only.torque_limit=0.5", "motor.torque_limit=2"):
        for prog in (["frontier", "--tasks", "sine", "--episodes", "1"], ["energy", "--tasks", "sine",
                                                                          "--episodes", "1"]):
            assert main(prog + ["--plant-scale", bad]) == 2, (prog, bad)
            captured = capsys.readouterr()
            assert captured.out == "" and captured.err.count("\n") == 1, (prog, bad, captured.err)
            assert "--plant-scale" in captured.err and (bad == "" or bad in captured.err
                                                        or "must be within" in captured.err), captured.err


def test_era_energy_plant_scale_names_the_plant_and_its_rows_carry_it(capsys):
    import json

    from era_controller.cli import main
    assert main(["energy", "--controller", "learned", "motor-ideal", "--tasks", "gait", "--episodes", "1",
                 "--plant-scale", "motor_only.winding_resistance=2", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["controller"] for r in rows] == ["learned", "motor-ideal"]
    assert all(r["model"] == load_params(5).source for r in rows)
    assert "motor_only.winding_resistance=2" in rows[0]["plant"] and rows[0]["completed"] == 1
    from era_controller.energy import ideal_motor_only
    ideal = next(r for r in rows if r["controller"] == "motor-ideal")
    nominal = ideal_motor_only("gait", episodes=1, seed=1000)
    assert "motor_only.winding_resistance=2" in ideal["plant"] and nominal.plant is None
    assert ideal["dissipated_j"]["copper"] == pytest.approx(2 * nominal.dissipated_j["copper"], rel=1e-12)


def test_a_frontier_on_a_mismatched_plant_sweeps_the_weight_in_the_model_and_the_plant_alike():
    """Each ERA point's weight is set in the model and in the simulated plant
    (the cost compared is the same), so a sweep of weights runs on a plant
    whose losses differ from the model's."""
    p3, q3 = load_params(3), scaled_params(3, None, ["spring_loss_factor=2"])
    r = frontier("sine", n=3, weights=(0.01, 1.0), bandwidths=(15.0,), episodes=1, seed=1000,
                 controller="greedy-clutch", params=p3, plant=q3)
    alone = frontier("sine", n=3, weights=(0.01, 1.0), bandwidths=(15.0,), episodes=1, seed=1000,
                     controller="greedy-clutch", params=p3)
    assert [e["setting"] for e in r["era"]] == [0.01, 1.0] and r["plant"] == q3.source
    assert [e["rms_error_deg"] for e in r["era"]] != [e["rms_error_deg"] for e in alone["era"]]
