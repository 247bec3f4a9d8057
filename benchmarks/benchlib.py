"""What a benchmark hands to ``benchmarks/run_all.py``: one JSON line a figure.

A benchmark prints its figures for a person and, beside each print, calls
:func:`record` with the same figure, its same-run baseline and their ratio.
``run_all.py`` (``make bench``) sets ``ERA_BENCH_RECORD`` to a file and builds
docs/benchmarks.md and the README's performance table from the lines; a
benchmark run by hand (the variable unset) records nothing and prints as
before.

    from benchlib import record
    record("batched_n10_b1024", "batched control steps, n = 10, 1,024 arms", 3.46, "M control-steps/s",
           baseline=0.0364, baseline_what="per-arm Python loop", ratio=95.0,
           ratio_what="the per-arm Python loop", readme=True)
"""
from __future__ import annotations

import json
import math
import numbers
import os
import shlex
import sys

#: the environment variable that names the file the lines are appended to
ENV = "ERA_BENCH_RECORD"
_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _number(name: str, value, notes: list) -> float | int | None:
    """``value`` as a float (an int if it is one), or None (with a note) when it is NaN or infinite:
    a benchmark whose figure came out non-finite still finishes."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"record: {name} must be a real number or None, not {type(value).__name__} {value!r}")
    if isinstance(value, numbers.Integral):
        return int(value)                 # a count stays a count
    value = float(value)
    if not math.isfinite(value):
        notes.append(f"{name} was {value}")
        return None
    return value


def _command() -> str:
    """The benchmark's command line, its script relative to the repository."""
    argv = list(sys.argv) or [""]
    script = os.path.abspath(argv[0]) if argv[0] else ""
    if script.startswith(_REPO + os.sep):
        script = os.path.relpath(script, _REPO)
    return shlex.join(["python", script or argv[0], *argv[1:]])


def record(key: str, what: str, figure: float, unit: str, *, baseline: float | None = None,
           baseline_what: str = "", ratio: float | None = None, ratio_what: str = "", target: str = "",
           met: bool | None = None, readme: bool = False, baseline_unit: str | None = None) -> None:
    """Append one figure to the file named by ``ERA_BENCH_RECORD``; nothing when it is unset.

    ``key`` names the figure uniquely within its benchmark, ``what`` says what
    was measured, ``figure`` is the number as printed, in ``unit``.
    ``baseline`` is the same-run baseline or ceiling, in ``baseline_unit``
    (default: ``unit``; a lockstep step is one round trip of a ping-pong),
    named by ``baseline_what``; ``ratio`` is their ratio as the benchmark computes it,
    read as "x{ratio} {ratio_what}". ``target`` and ``met``: a target the
    figure is held to and whether this run met it. ``readme``: a row of the
    README's performance table. A NaN or infinite figure, baseline or ratio is
    recorded as null with a note. The arguments are checked even when nothing
    is recorded, so a wrong call fails in a run by hand too.
    """
    if not isinstance(key, str) or not key:
        raise TypeError(f"record: key must be a non-empty string, not {key!r}")
    baseline_unit = unit if baseline_unit is None else baseline_unit
    for name, text in (("what", what), ("unit", unit), ("baseline_unit", baseline_unit),
                       ("baseline_what", baseline_what), ("ratio_what", ratio_what), ("target", target)):
        if not isinstance(text, str):
            raise TypeError(f"record: {name} must be a string, not {type(text).__name__} {text!r}")
    if getattr(met, "ndim", None) == 0 and getattr(getattr(met, "dtype", None), "kind", "") == "b":
        met = bool(met)                   # numpy's bool, from a comparison of numpy figures
    if met is not None and not isinstance(met, bool):
        raise TypeError(f"record: met must be a bool or None, not {type(met).__name__} {met!r}")
    notes: list[str] = []
    row = {"key": key, "what": what,
           "figure": _number("figure", figure, notes), "unit": unit,
           "baseline": _number("baseline", baseline, notes), "baseline_unit": baseline_unit,
           "baseline_what": baseline_what,
           "ratio": _number("ratio", ratio, notes), "ratio_what": ratio_what,
           "target": target, "met": met, "readme": bool(readme)}
    path = os.environ.get(ENV)
    if not path:
        return
    row.update(notes=notes, script=os.path.basename(sys.argv[0]) if sys.argv else "", command=_command())
    line = json.dumps(row, allow_nan=False) + "\n"
    with open(path, "a", encoding="utf-8") as fh:   # one write a line: lines never interleave
        fh.write(line)
