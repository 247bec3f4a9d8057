"""ERA policies behind one loader.

``load_policy(spec, n=..., params_file=None, **kw)`` returns a :class:`Policy`
(``.name``, ``.n``, ``act(obs) -> int``, ``act_batch(obs[B, width]) -> int64[B]``).

=========  ==============================================================
spec       policy
=========  ==============================================================
greedy     1-step greedy (report): simulate every action for one control
           step, take the highest reward (lowest action number on ties)
pd         PD torque matching: target = kp (goal-theta) - kd omega; the
           valid action (one-step reward > -200) whose start torque is
           closest to it (lowest number on ties); greedy if none is valid
random     uniform random action (``seed=`` kw)
planner    receding-horizon beam search over the model (``horizon=``,
           ``width=`` kw): a reference return, too slow for a 20 Hz loop
lock:SPEC  SPEC (any spec here), except that it takes the goal lock
           whenever one step can reach it (exact: see ``goal_lock``)
=========  ==============================================================

Extension points: ``register_policy(name, factory)`` adds a spec (``factory(n=,
params_file=, **kw) -> Policy``); ``register_spec_resolver(fn)`` adds a
resolver tried for specs not in the registry: ``fn(spec, n=, params_file=,
**kw)`` returns a Policy or ``None`` to pass, and ``fn.spec_forms`` lists
the forms it accepts (for messages). Packages add resolvers through the
``era_controller.policy_specs`` entry points (``setup.py``), loaded on the
first spec the registry does not know: the learned-policy artifacts
(``pretrained``, ``pretrained:<n>``, an artifact path) and the peer baselines
(``peer:[<method>:]<path>``) come in that way. This module knows no format.
"""
from __future__ import annotations

import os

from typing import Callable, Dict, List, Optional

from .base import Policy
from .goal_lock import PREFIX as GOAL_LOCK_PREFIX
from .goal_lock import GoalLockPolicy
from .greedy import GreedyPolicy, PDPolicy
from .planner import BeamPlanner
from .random_policy import RandomPolicy

__all__ = ["Policy", "GoalLockPolicy", "GreedyPolicy", "PDPolicy", "RandomPolicy", "BeamPlanner", "load_policy",
           "register_policy", "register_spec_resolver", "POLICY_REGISTRY", "known_specs"]

PolicyFactory = Callable[..., Policy]

#: spec -> factory(n=..., params_file=..., **kw)
POLICY_REGISTRY: Dict[str, PolicyFactory] = {
    "greedy": GreedyPolicy,
    "pd": PDPolicy,
    "random": RandomPolicy,
    "planner": BeamPlanner,
}
_RESOLVERS: List[Callable[..., Optional[Policy]]] = []


def register_policy(name: str, factory: PolicyFactory, overwrite: bool = False) -> None:
    """Add a named spec to :data:`POLICY_REGISTRY`."""
    if name in POLICY_REGISTRY and not overwrite:
        raise ValueError(f"policy spec {name!r} is already registered")
    POLICY_REGISTRY[name] = factory


def register_spec_resolver(fn: Callable[..., Optional[Policy]]) -> None:
    """Add a resolver for specs that are not registry names (paths, URIs...)."""
    _RESOLVERS.append(fn)


def _entry_point_resolvers() -> None:
    """Register the ``era_controller.policy_specs`` entry points, once."""
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    from importlib.metadata import entry_points

    for ep in sorted(entry_points(group="era_controller.policy_specs"), key=lambda e: e.name):
        fn = ep.load()
        if fn not in _RESOLVERS:
            _RESOLVERS.append(fn)


_ENTRY_POINTS_LOADED = False


def known_specs() -> List[str]:
    """The registry's names, then the forms every resolver accepts."""
    _entry_point_resolvers()
    forms = [f for fn in _RESOLVERS for f in getattr(fn, "spec_forms", ())]
    return sorted(POLICY_REGISTRY) + [f"{GOAL_LOCK_PREFIX}<spec>"] + forms


def load_policy(spec: str, n: int = 5, params_file=None, **kw) -> Policy:
    """Build the policy named by ``spec`` for ``n`` springs (see the module table)."""
    if not isinstance(spec, str):
        raise ValueError(f"policy spec must be a string, got {spec!r}")
    key = spec.strip().lower()
    if key.startswith(GOAL_LOCK_PREFIX):
        inner = spec.strip()[len(GOAL_LOCK_PREFIX):]
        if not inner or inner.lower().startswith(GOAL_LOCK_PREFIX):
            raise ValueError(f"policy spec {spec!r}: 'lock:' needs one policy spec after it")
        return GoalLockPolicy(load_policy(inner, n=n, params_file=params_file, **kw))
    if key in POLICY_REGISTRY:
        return POLICY_REGISTRY[key](n=n, params_file=params_file, **kw)
    _entry_point_resolvers()
    for fn in _RESOLVERS:
        pol = fn(spec, n=n, params_file=params_file, **kw)
        if pol is not None:
            return pol
    text = spec.strip()
    if os.sep in text or "/" in text or text.startswith((".", "~")):
        # it reads as a path: say that, not "unknown spec"
        raise ValueError(f"no artifact at {text!r}: {os.path.expanduser(text)} does not exist")
    raise ValueError(f"unknown policy spec {spec!r}; known specs: {', '.join(known_specs())}")
