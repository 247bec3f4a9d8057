"""Numbers on the command line, checked to the extremes (one place for every CLI).

:class:`ArgumentParser` is argparse's, with one change: an option declared
``type=int`` or ``type=float`` is parsed by a checker that refuses, with one
line naming the option and the allowed range (``era eval: error: argument
--episodes: ...``, exit 2), whatever is not a plain finite number in range:
``nan``, ``inf``, ``1e400``, subnormals (``5e-324``), integers beyond int64
(``10**400``), text. The ranges come from :data:`BOUNDS` by the option's
destination name, else the defaults below. Subcommand parsers inherit the
class (argparse builds them with the parent's class), so every ``era``
subcommand and ``closed_loop`` get it without naming it.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from typing import Callable, Dict, Tuple

from era_sim.params import LIMITS

INT64_MAX = 2**63 - 1

#: option destination -> (lowest, highest) allowed; sanity bounds, generous
#: around any use (the simulator, the policy and the YAML check the rest)
BOUNDS: Dict[str, Tuple[float, float]] = {
    "n": (1, 16),                                   # spring count (era_sim.params.MAX_SPRINGS)
    "k": (0, 1 << 16),                              # neighbours (0: the checkpoint's / all)
    "seed": (0, INT64_MAX), "eval_seed": (0, INT64_MAX),
    "episodes": (0, 10**8), "eval_episodes": (1, 10**7), "score_episodes": (1, 10**7),
    "arms": (1, 64),
    "workers": (1, 1 << 16),                        # --ray: tasks at once (era_controller.distributed)
    "threads": (1, 1024),
    "control_rate": LIMITS["control_rate_hz"][:2],  # Hz, as the YAML and sim_node's parameter
    "target_score": (-1e9, 1e9),
    "gamma": (0.0, 1.0), "tau": (0.0, 1.0), "random_action_prob": (0.0, 1.0),
}
#: counts that make no sense at 0 (0 would mean an empty run, a zero-width
#: layer or no label at all): at least 1, at most the default's 10**12
BOUNDS.update({name: (1, 10**12) for name in (
    "label_steps", "hidden", "num_envs", "max_episode_steps", "iterations", "epochs", "batch_size", "steps",
    "updates", "save_every", "replay_size", "planner_width", "planner_horizon", "reps", "patience",
    "policy_delay", "frontier_limit")})
DEFAULT_INT = (0, 10**12)
DEFAULT_FLOAT = (0.0, 1e12)


def checked_int(lo: int, hi: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(str(text).strip(), 10)
        except ValueError:
            value = None
        if value is None or not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be a whole number within [{lo}, {hi}], got {_show(text)}")
        return value
    parse.__name__ = "int"  # argparse names the type in its messages
    parse.checked_range = (lo, hi)
    return parse


def checked_float(lo: float, hi: float) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except (TypeError, ValueError, OverflowError):
            value = math.nan
        ok = (math.isfinite(value) and (value == 0.0 or abs(value) >= sys.float_info.min)
              and lo <= value <= hi)
        if not ok:
            raise argparse.ArgumentTypeError(
                f"must be a finite number within [{lo:g}, {hi:g}] (not subnormal), got {_show(text)}")
        return value
    parse.__name__ = "float"
    parse.checked_range = (lo, hi)
    return parse


def checked_bool(text: str) -> bool:
    """argparse type: a switch's value, ``1``/``true``/``yes``/``on`` or
    ``0``/``false``/``no``/``off`` (any case); anything else refused."""
    word = str(text).strip().lower()
    if word in ("1", "true", "yes", "on"):
        return True
    if word in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"must be true or false, got {_show(text)}")


def checker_for(name: str, typ: type) -> Callable[[str], float]:
    """The checked parser of a number named ``name`` (``int`` or ``float``): its
    range from :data:`BOUNDS`, else the defaults."""
    lo, hi = BOUNDS.get(name, DEFAULT_INT if typ is int else DEFAULT_FLOAT)
    return checked_int(int(lo), int(hi)) if typ is int else checked_float(float(lo), float(hi))


def output_file(text: str) -> str:
    """argparse type: a file to write, in a folder that exists (refused at
    once, before a run whose result it would lose)."""
    folder = os.path.dirname(os.path.abspath(text)) if text else ""
    if not text or os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"expected a file name, got {_show(text)}")
    if not os.path.isdir(folder):
        raise argparse.ArgumentTypeError(f"no folder {folder!r} to write {_show(text)} in")
    return text


def _show(text: str) -> str:
    s = str(text)
    return repr(s if len(s) <= 40 else s[:20] + "..." + s[-8:])


class ArgumentParser(argparse.ArgumentParser):
    """argparse.ArgumentParser whose int and float options are range-checked.

    ``checked_options`` lists this parser's checked option strings and
    ``subcommands`` its subcommand parsers by name (for tests and tools).
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.checked_options: list = []
        self.subcommands: dict = {}
        self._subparser_actions: list = []

    def add_subparsers(self, **kwargs):
        action = super().add_subparsers(**kwargs)
        self._subparser_actions.append(action)
        self.subcommands = action.choices  # the name -> parser dict argparse fills
        return action

    def add_argument(self, *args, **kwargs):
        typ = kwargs.get("type")
        if typ is int or typ is float:
            dest = kwargs.get("dest") or next(
                (a.lstrip("-").replace("-", "_") for a in args if a.startswith("--")),
                args[0].lstrip("-").replace("-", "_") if args else "")
            kwargs["type"] = checker_for(dest, typ)
        if getattr(kwargs.get("type"), "checked_range", None) is not None:     # ours, or given as checked_*
            self.checked_options.append(next((a for a in args if a.startswith("--")), args[0]))
        return super().add_argument(*args, **kwargs)
