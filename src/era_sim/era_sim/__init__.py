"""ERA simulator core: parameters, dynamics model and Gymnasium environments.

``import era_sim`` registers ``era_sim/ERA-v0`` (``gymnasium.make`` and
``gymnasium.make_vec``; kwargs ``n``, ``params_file``, ``max_episode_steps``,
``render_mode``, ``starts``; vector: also ``autoreset_mode``) and
``era_sim/ERA-track-v0`` (the tracking task with losses and a motor:
:mod:`era_sim.track_env`; also ``reference``, ``load``).  No ROS imports here.
"""
from .params import ActuatorParams, ParamsError, load_params, available_presets  # noqa: F401
from .model import (ERAModel, Outcome, StepResult, reference_step, training_start,  # noqa: F401
                    report_test_starts)

ENV_ID = "era_sim/ERA-v0"
TRACK_ENV_ID = "era_sim/ERA-track-v0"


def _register() -> None:
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="era_sim.env:ERAEnv",
            vector_entry_point="era_sim.env:ERAVectorEnv",
            # the packaged YAML's episode length, as Gymnasium's TimeLimit (the env
            # made by gymnasium.make leaves truncation to it: era_sim.env)
            max_episode_steps=load_params(5).max_episode_steps,
            kwargs={"n": 5},
        )
    if TRACK_ENV_ID not in gym.registry:
        gym.register(
            id=TRACK_ENV_ID,
            entry_point="era_sim.track_env:ERATrackEnv",
            vector_entry_point="era_sim.track_env:ERATrackVectorEnv",
            max_episode_steps=load_params(5).plant.tracking.episode_steps,
            kwargs={"n": 5},
        )


_register()

#: the submodules of the Python API (none imports ROS) that ``era_sim.<name>`` imports on
#: first use (PEP 562), so ``import era_sim; era_sim.env.ERAEnv`` works as it reads; the
#: others (the nodes, their DDS and wire helpers) are imported by name
LAZY_SUBMODULES = ("env", "track_env", "plant", "layout", "rollout", "tasks", "session", "figures", "render",
                   "video", "bag")


def __getattr__(name: str):
    if name in LAZY_SUBMODULES:
        import importlib
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["ActuatorParams", "ParamsError", "load_params", "available_presets", "ERAModel",
           "Outcome", "StepResult", "reference_step", "training_start", "report_test_starts",
           "ENV_ID", "TRACK_ENV_ID"]
