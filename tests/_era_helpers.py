"""Test helpers: YAML constants read directly, and the published equations written out by hand."""
import json
import math
import os

import yaml

YAML_PATH = os.path.join(os.path.dirname(__file__), "..", "src", "era_sim", "era_sim", "data",
                         "era_params.yaml")


def raw_yaml():
    with open(YAML_PATH) as fh:
        return yaml.safe_load(fh)


def constants(n):
    d = raw_yaml()
    pre = d["presets"][n]
    return dict(
        g=d["arm"]["gravity"], m=d["arm"]["mass"], L=d["arm"]["length"],
        amin=math.radians(d["arm"]["angle_min_deg"]), amax=math.radians(d["arm"]["angle_max_deg"]),
        dt=d["integration"]["dt"], steps=int(round(1 / (d["integration"]["control_rate_hz"] * d["integration"]["dt"]))),
        window=math.radians(d["goal_lock"]["window_deg"]), lockv=d["goal_lock"]["velocity"],
        xmin=d["springs"]["displacement_min"], xmax=d["springs"]["displacement_max"],
        r=d["springs"]["wrap_radius"], k=list(pre["k"]), b=list(pre["b"]),
        invalid=d["rewards"]["invalid"], goal=d["rewards"]["goal"],
    )


def stress_report(test: str, **figures) -> None:
    """Append one JSON line of a fault test's figures (e.g. ``published``,
    ``received``) to ``$ERA_STRESS_REPORT``, which ``make stress`` reads; a
    no-op otherwise."""
    path = os.environ.get("ERA_STRESS_REPORT")
    if path:
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps({"test": test, **figures}) + "\n")
