"""The books of one followed trajectory (sim_node's ``follow_trajectory`` action).

A trajectory replaces the tracking task's reference over control steps
``first_step .. last_step`` of one episode. :class:`FollowProgress` counts,
over the states of those steps, the squared tracking error and the
electrical and dissipated energy drawn since the first of them; the action's
feedback and result are read from it. Core (no ROS), so it is tested without
a graph.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

#: the longest trajectory sim_node follows (topic or action), s
MAX_TRAJECTORY_S = 3600.0

#: how a followed trajectory ends (FollowTrajectory result ``message`` starts with one)
ENDINGS = SUCCEEDED, CANCELED, REPLACED, EPISODE_ENDED, REFUSED = (
    "succeeded", "canceled", "replaced", "episode_ended", "refused")


@dataclass
class FollowProgress:
    """Error and energy over the states of steps ``first_step .. last_step``
    of ``episode`` (each state: its reference minus its angle; the energy:
    the episode's running totals less their value at ``first_step``, so drawn
    over the ``last_step - first_step`` control steps between). ``steps``
    counts the states (the trajectory's samples), one more than those steps."""

    episode: int
    first_step: int
    last_step: int
    steps: int = 0
    squared_error: float = 0.0
    last_error: float = 0.0
    electrical: float = 0.0
    dissipated: float = 0.0
    _electrical_start: float = field(default=math.nan, init=False, repr=False, compare=False)
    _dissipated_start: float = field(default=math.nan, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not 0 <= self.first_step <= self.last_step:
            raise ValueError(f"steps {self.first_step}..{self.last_step}: need 0 <= first <= last")

    @property
    def rms_error(self) -> float:
        return math.sqrt(self.squared_error / self.steps) if self.steps else 0.0

    @property
    def complete(self) -> bool:
        """Every step of the trajectory has been counted."""
        return self.steps == self.last_step - self.first_step + 1

    def count(self, snap) -> bool:
        """Count one state (an :class:`era_sim.session.StateSnapshot`) if it is
        one of the trajectory's steps in its episode; True if it was counted."""
        if snap.episode != self.episode or not self.first_step <= snap.step <= self.last_step:
            return False
        if self.steps == 0:
            self._electrical_start, self._dissipated_start = snap.electrical_energy, snap.dissipated_energy
        err = snap.reference - snap.angle
        self.steps += 1
        self.squared_error += err * err
        self.last_error = err
        self.electrical = snap.electrical_energy - self._electrical_start
        self.dissipated = snap.dissipated_energy - self._dissipated_start
        return True
