"""Actuator parameters of the Energy-Recycling Actuator (ERA).

The single source of truth for every constant is the packaged YAML file
``era_sim/data/era_params.yaml`` (the published parameter tables of the
project report).  Nothing in this package retypes those numbers; they are read
from the file with ``yaml.safe_load`` and validated into a frozen
:class:`ActuatorParams`.

Loading
-------
``load_params(n=5)``
    The packaged preset with ``n`` springs (``n`` in 1,2,3,4,5,6,7,8,10,12,16).
``load_params(n=5, params_file="my.yaml")``
    A user file of the same shape as the packaged one.  The file must hold the
    same sections (``arm``, ``integration``, ``goal_lock``, ``rewards``,
    ``springs``, ``reset``); nothing is merged from the packaged file, so a
    missing key is an error that names it.  The actuator itself (the spring
    stiffnesses ``k`` and offsets ``b``) comes from one of:

    * a ``presets`` table ``{n: {k: [...], b: [...]}}`` -- pick one with ``n``;
    * a custom actuator: ``k`` and ``b`` lists directly inside the ``springs``
      section (``springs: {k: [...], b: [...], displacement_min: ...,
      displacement_max: ..., wrap_radius: ...}``).  Then ``n`` may be left out
      (it is ``len(k)``) or must equal ``len(k)``.

    If ``springs`` holds ``k``/``b`` *and* there is a ``presets`` table, an
    explicit ``n`` that names a preset selects the preset, otherwise the
    custom springs are used.

``wrap_radius`` may be one number (all springs) or a list of ``n`` numbers.

Spring order
------------
The springs are kept in the order of the YAML file (the packaged presets are
sorted by ascending offset ``b``, and so stiffness ``k``; report section 3.3).
Spring ``i`` is bit ``i`` (least significant first) of an action number, so
neighbouring action numbers give similar torques.  A custom file is *not*
re-sorted: its order is the bit order.

Units
-----
SI; angles in the dataclass are radians (the YAML gives the angle limits and
the goal window in degrees, suffix ``_deg``).
"""
from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import yaml

from .layout import observation_width

__all__ = [
    "ActuatorParams",
    "ParamsError",
    "available_presets",
    "default_params_path",
    "load_params",
    "load_yaml",
    "params_from_dict",
    "LIMITS",
    "MAX_SPRINGS",
    "actuator_fields",
    "actuator_fingerprint",
    "fields_fingerprint",
    "fingerprint_differences",
    "velocity_limit",
    "Losses",
    "Motor",
    "Tracking",
    "PlantParams",
    "with_plant",
    "plant_fields",
]

#: largest supported number of springs (2^16 actions)
MAX_SPRINGS = 16


class ParamsError(ValueError):
    """Invalid actuator parameters; the message names the offending field."""


def default_params_path() -> str:
    """Path of the packaged ``era_params.yaml`` (next to this module)."""
    try:  # importlib.resources works for zipped installs too
        from importlib.resources import files

        p = files("era_sim").joinpath("data", "era_params.yaml")
        return str(p)
    except Exception:  # pragma: no cover - fallback for odd installs
        return os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "era_params.yaml")


def load_yaml(path: Optional[Union[str, os.PathLike]] = None) -> dict:
    """``yaml.safe_load`` of ``path`` (default: the packaged file)."""
    path = default_params_path() if path is None else os.fspath(path)
    try:
        with open(path, "r", encoding="utf-8") as fh:
            doc = yaml.safe_load(fh)
    except OSError as exc:
        raise ParamsError(f"cannot read parameter file {path!r}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ParamsError(f"parameter file {path!r} is not valid YAML: {exc}") from exc
    if not isinstance(doc, dict):
        raise ParamsError(f"parameter file {path!r}: top level must be a mapping")
    return doc


@dataclass(frozen=True)
class Losses:
    """Where energy goes besides the report's lossless model (all zero: none).

    ``spring_loss_factor`` (eta) and ``spring_loss_frequency_hz`` (f): each
    engaged spring is damped by ``c_i = eta k_i / (2 pi f)`` (N s/m);
    ``clutch_switch_energy`` J per clutch state change; ``joint_viscous``
    (N m s/rad) and ``joint_coulomb`` (N m, smoothed by
    ``tanh(omega / coulomb_velocity)``) at the joint.
    """

    spring_loss_factor: float = 0.0
    spring_loss_frequency_hz: float = 1.0
    clutch_switch_energy: float = 0.0
    joint_viscous: float = 0.0
    joint_coulomb: float = 0.0
    coulomb_velocity: float = 0.01


@dataclass(frozen=True)
class Motor:
    """The motor at the joint: ``torque_limit`` (N m at the joint; 0: no
    motor), ``gear_ratio``, ``torque_constant`` (N m/A at the motor),
    ``winding_resistance`` (ohm), ``regenerative`` (braking energy returned
    to the supply, else burnt in the driver)."""

    torque_limit: float = 0.0
    gear_ratio: float = 1.0
    torque_constant: float = 1.0
    winding_resistance: float = 0.0
    regenerative: bool = False

    def current(self, joint_torque):
        """Winding current (A) for a joint torque (N m): ``tau / (G k_t)``."""
        return joint_torque / (self.gear_ratio * self.torque_constant)


@dataclass(frozen=True)
class Tracking:
    """The tracking task's rules (YAML ``tracking``): episode length, reference
    look-ahead, the energy weight of the reward, and the reference and load
    generators' settings (plain validated mappings, read by :mod:`era_sim.tasks`)."""

    episode_steps: int
    lookahead: int
    energy_weight: float
    references: Mapping[str, Mapping[str, Any]]
    loads: Mapping[str, Mapping[str, Any]]
    integrator: str = "rk4"       # era_sim.plant.SCHEMES: "rk4" or the report's "report" (explicit Euler)
    rk4_substeps: int = 0         # RK4 steps per control step; 0: integration.substeps (the Euler's)


@dataclass(frozen=True)
class PlantParams:
    """The physics beyond the report's model: losses, motor, tracking task."""

    losses: Losses = field(default_factory=Losses)
    motor: Motor = field(default_factory=Motor)
    tracking: Optional[Tracking] = None
    #: the baseline: the same joint with a motor sized to do the whole task alone
    #: (YAML ``motor_only``; the springs stay locked), or None
    motor_only: Optional[Motor] = None

    @property
    def lossless(self) -> bool:
        """True when nothing dissipates energy and there is no motor."""
        L = self.losses
        return (L.spring_loss_factor == 0.0 and L.clutch_switch_energy == 0.0 and L.joint_viscous == 0.0
                and L.joint_coulomb == 0.0 and self.motor.torque_limit == 0.0)


@dataclass(frozen=True, eq=False)
class ActuatorParams:
    """Validated, immutable ERA parameters (SI units, angles in radians).

    Arrays (``k``, ``b``, ``r``) are read-only float64 of length ``n``, in the
    file's spring order (bit ``i`` of an action engages spring ``i``).
    """

    n: int
    k: np.ndarray               # stiffness, N/m
    b: np.ndarray               # force offset at x = 0, N
    r: np.ndarray               # wrap radius, m
    gravity: float
    mass: float
    length: float
    angle_min: float            # rad
    angle_max: float            # rad
    x_min: float                # m, spring displacement limits
    x_max: float
    dt: float                   # s, Euler substep
    control_rate_hz: float
    substeps: int               # 1 / (rate * dt)
    max_episode_steps: int
    goal_window: float          # rad
    lock_velocity: float        # rad/s
    reward_invalid: float
    reward_goal: float
    discount: float
    theta_fraction: float       # theta ~ U(f*angle_min, f*angle_max)
    omega_low: float            # omega ~ U(omega_low, omega_high)
    omega_high: float
    goal_fraction: float        # goal ~ U(f*angle_min, f*angle_max)
    preset: Optional[int] = None
    source: str = "<dict>"
    published: Mapping[str, Any] = field(default_factory=dict)
    #: losses, motor and tracking task (YAML ``losses``, ``motor``,
    #: ``tracking``): read by era_sim.plant and the tracking task only, so not
    #: in the actuator fingerprint of the goal task (see :func:`plant_fields`)
    plant: PlantParams = field(default_factory=PlantParams)

    @property
    def inertia(self) -> float:
        """J = m L^2 (point mass at the end of the arm)."""
        return self.mass * self.length * self.length

    @property
    def gravity_torque_coeff(self) -> float:
        """g m L: gravity torque is ``-g m L cos(theta)``."""
        return self.gravity * self.mass * self.length

    @property
    def velocity_limit(self) -> float:
        """See :func:`velocity_limit`: the largest sane |velocity|, rad/s."""
        return velocity_limit(self.angle_min, self.angle_max, self.dt)

    @property
    def num_actions(self) -> int:
        return 1 << self.n

    @property
    def obs_dim(self) -> int:
        """Observation width (:func:`era_sim.layout.observation_width`)."""
        return observation_width(self.n)

    def __repr__(self) -> str:  # compact
        return (f"ActuatorParams(n={self.n}, preset={self.preset}, source={self.source!r}, "
                f"k={self.k.tolist()}, b={self.b.tolist()})")


#: The range every numeric field of the YAML must lie in, as
#: ``(low, high, low_open)``; a value outside is refused with a
#: :class:`ParamsError` naming the field and the range. These are sanity
#: bounds (generous around any actuator this model describes), not design
#: values: they keep every derived quantity finite (``1/(rate*dt)``, the
#: inertia, a step's torque) so that nothing overflows later.
LIMITS: Mapping[str, Tuple[float, float, bool]] = {
    "k": (0.0, 1e7, True),                  # N/m, stiffness
    "b": (-1e7, 1e7, False),                # N, force offset
    "wrap_radius": (1e-6, 10.0, False),     # m
    "displacement": (-10.0, 10.0, False),   # m, spring displacement limits
    "gravity": (-1e3, 1e3, False),          # m/s^2
    "mass": (1e-6, 1e6, False),             # kg
    "length": (1e-6, 100.0, False),         # m
    "angle_deg": (-180.0, 180.0, False),    # deg, arm angle limits
    "dt": (1e-6, 1.0, False),               # s, Euler substep
    "control_rate_hz": (0.1, 1e4, False),   # Hz (sim_node's control_rate parameter has the same range)
    "substeps": (1.0, 1e5, False),          # 1 / (rate * dt)
    "max_episode_steps": (1.0, 1e9, False),
    "window_deg": (0.0, 180.0, True),       # deg, goal-lock window
    "lock_velocity": (0.0, 1e3, True),      # rad/s
    "reward": (-1e9, 1e9, False),
    "fraction": (0.0, 1.0, False),          # discount, reset fractions
    # losses, motor, tracking (issue: the report's whole problem)
    "loss_factor": (0.0, 10.0, False),      # eta = tan(delta) of the elastomer
    "frequency_hz": (1e-3, 1e3, False),     # Hz
    "switch_energy": (0.0, 1e3, False),     # J per clutch switch
    "joint_viscous": (0.0, 1e4, False),     # N m s/rad
    "joint_coulomb": (0.0, 1e4, False),     # N m
    "coulomb_velocity": (1e-6, 1e3, False),  # rad/s
    "torque_limit": (0.0, 1e6, False),      # N m at the joint
    "gear_ratio": (1e-3, 1e5, False),
    "torque_constant": (1e-6, 1e3, False),  # N m/A
    "winding_resistance": (0.0, 1e4, False),  # ohm
    "energy_weight": (0.0, 1e6, False),     # reward per J
    "lookahead": (0.0, 1000.0, False),      # reference points
    "rk4_substeps": (1.0, 100.0, False),    # RK4 steps per control step (2 x + 1 load samples each)
    "seconds": (1e-3, 1e4, False),          # durations, periods
    "load_torque": (-1e6, 1e6, False),      # N m
}


def velocity_limit(angle_min: float, angle_max: float, dt: float) -> float:
    """The largest sane arm speed, rad/s: one that crosses the whole angle
    range in one substep, ``(angle_max - angle_min) / dt``. A faster arm
    leaves its range before the integrator has seen it move, so no state,
    reset or YAML bound may exceed it (227 rad/s for the packaged arm).
    """
    return (angle_max - angle_min) / dt


# --------------------------------------------------------------------------
# the actuator fingerprint (its one owner)
# --------------------------------------------------------------------------
#: ActuatorParams fields that do not change the dynamics, the rewards or the
#: episode rules (where the numbers came from, and the published table)
_NOT_FINGERPRINTED = ("preset", "source", "published", "plant")


def actuator_fields(params: "ActuatorParams") -> dict:
    """Every field of ``params`` that changes the dynamics, the rewards or the
    episode rules, as plain JSON values (arrays as lists of floats): what an
    artifact records, so that a mismatch can be named field by field."""
    from dataclasses import fields as dc_fields

    out = {}
    for f in dc_fields(params):
        if f.name in _NOT_FINGERPRINTED:
            continue
        v = getattr(params, f.name)
        out[f.name] = [float(x) for x in np.asarray(v).ravel()] if isinstance(v, np.ndarray) else v
    return out


def actuator_fingerprint(params: "ActuatorParams") -> str:
    """sha256 hex over :func:`actuator_fields` (canonical JSON, exact float
    reprs): equal only for actuators that behave identically."""
    return fields_fingerprint(actuator_fields(params))


def fields_fingerprint(fields: Mapping[str, Any]) -> str:
    """The fingerprint of recorded :func:`actuator_fields` (ValueError if they
    are not plain JSON numbers / lists of numbers)."""
    import hashlib
    import json

    text = json.dumps({"era-actuator": 2, **fields}, sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def plant_fields(params: "ActuatorParams") -> dict:
    """The losses, motor and tracking settings as plain JSON values: what a
    tracking-task artifact records beside :func:`actuator_fields`."""
    from dataclasses import asdict

    return json_plain(asdict(params.plant))


def json_plain(v: Any) -> Any:
    """Mappings, tuples and numpy values as plain JSON (dicts, lists, floats)."""
    if isinstance(v, Mapping):
        return {str(k): json_plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [json_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def with_plant(params: "ActuatorParams", **changes: Any) -> "ActuatorParams":
    """``params`` with some plant settings replaced: ``losses=Losses(...)``,
    ``motor=Motor(...)``, ``tracking=...``, or single fields by name
    (``joint_viscous=0.0``, ``torque_limit=0.0``, ...)."""
    from dataclasses import fields as dc_fields, replace

    plant = params.plant
    top = {k: changes.pop(k) for k in ("losses", "motor", "tracking", "motor_only") if k in changes}
    plant = replace(plant, **top)
    for part in ("losses", "motor"):
        obj = getattr(plant, part)
        names = {f.name for f in dc_fields(obj)}
        mine = {k: changes.pop(k) for k in list(changes) if k in names}
        if mine:
            plant = replace(plant, **{part: replace(obj, **mine)})
    if changes:
        raise ParamsError(f"with_plant: unknown plant field(s) {sorted(changes)}")
    return replace(params, plant=plant)


def fingerprint_differences(recorded: Mapping[str, Any], params: "ActuatorParams") -> list:
    """The names of the fields whose recorded values differ from ``params``
    (missing or extra names count too), sorted."""
    now = actuator_fields(params)
    names = set(now) | set(recorded)
    return sorted(name for name in names if recorded.get(name, object()) != now.get(name, object()))


# --------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------

def _get(section: Mapping, key: str, where: str) -> Any:
    if not isinstance(section, Mapping):
        raise ParamsError(f"{where}: must be a mapping, got {type(section).__name__}")
    if key not in section:
        raise ParamsError(f"missing key {where}.{key}")
    return section[key]


def _num(value: Any, name: str, lo: Optional[float] = None, hi: Optional[float] = None,
         lo_open: bool = False) -> float:
    """A finite, representable number within ``[lo, hi]`` (``(lo, hi]`` if
    ``lo_open``), or a :class:`ParamsError` naming ``name`` and the range.

    Refused besides non-numbers and non-finite values: integers too large for
    a float (``10**400``) and subnormals (``5e-324``, ``2.2e-309``), which
    lose their precision and turn into ``inf`` as soon as something divides by
    them (``1 / (rate * dt)``).
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParamsError(f"{name}: expected a number, got {value!r}")
    try:
        v = float(value)
    except OverflowError:
        raise ParamsError(f"{name}: {value!r} is too large to be a number here") from None
    if not math.isfinite(v):
        raise ParamsError(f"{name}: must be finite, got {value!r}")
    if v != 0.0 and abs(v) < sys.float_info.min:
        raise ParamsError(f"{name}: {value!r} is subnormal (too close to zero to compute with)")
    if lo is not None and hi is not None:
        inside = (lo < v if lo_open else lo <= v) and v <= hi
        if not inside:
            low = "(" if lo_open else "["
            raise ParamsError(f"{name}: must be within {low}{lo:g}, {hi:g}], got {value!r}")
    return v


def _num_list(value: Any, name: str, lo: Optional[float] = None, hi: Optional[float] = None,
              lo_open: bool = False) -> np.ndarray:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ParamsError(f"{name}: expected a list of numbers, got {value!r}")
    arr = np.array([_num(v, f"{name}[{i}]", lo, hi, lo_open) for i, v in enumerate(value)],
                   dtype=np.float64)
    return arr


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def whole_key(key: Any, where: str, hi: int) -> int:
    """A table key that is a whole number in [1, ``hi``]: an int (not a bool) or
    a short string of ASCII digits; a ParamsError naming ``where`` otherwise."""
    if isinstance(key, bool):
        ok = False
    elif isinstance(key, int):
        ok = 1 <= key <= hi
    else:
        ok = isinstance(key, str) and 0 < len(key) <= 6 and key.isascii() and key.isdigit() and 1 <= int(key) <= hi
    if not ok:
        raise ParamsError(f"{where}: key {key!r} is not a whole number in [1, {hi}]")
    return int(key)


def _count_keys(table: Mapping, where: str, hi: int) -> dict:
    """{whole number: original key} of a table's keys; two keys naming one number are refused."""
    out: dict = {}
    for key in table:
        k = whole_key(key, where, hi)
        if k in out:
            raise ParamsError(f"{where}: keys {out[k]!r} and {key!r} both name {k}")
        out[k] = key
    return out


def is_whole(value: Any, lo: float, hi: float) -> bool:
    """Whether ``value`` is an integer (Python's or numpy's, not a bool) within [``lo``, ``hi``]."""
    return not isinstance(value, bool) and isinstance(value, (int, np.integer)) and lo <= value <= hi


def episode_steps_arg(value: Any, where: str = "max_episode_steps") -> Optional[int]:
    """A constructor's or a node's ``max_episode_steps``: None or 0 (the YAML's:
    None), else a whole number within :data:`LIMITS`' range, or a ParamsError."""
    if value is None or is_whole(value, 0, 0):
        return None
    lo, hi = LIMITS["max_episode_steps"][:2]
    if not is_whole(value, lo, hi):
        raise ParamsError(f"{where}: expected a whole number within [{lo:.0f}, {hi:.0f}] control steps "
                          f"(0 or None: the actuator YAML's), got {value!r:.40}")
    return int(value)


def check_spring_count(n: Any) -> int:
    """``n`` as a spring count in [1, MAX_SPRINGS], or a ParamsError."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise ParamsError(f"n: expected an integer spring count, got {n!r}")
    if not 1 <= int(n) <= MAX_SPRINGS:
        raise ParamsError(f"n: must be between 1 and {MAX_SPRINGS}, got {n}")
    return int(n)


def available_presets(params_file: Optional[Union[str, os.PathLike]] = None) -> Tuple[int, ...]:
    """Spring counts that have a preset in ``params_file`` (default packaged)."""
    doc = load_yaml(params_file)
    presets = doc.get("presets") or {}
    if not isinstance(presets, Mapping):
        raise ParamsError("presets: must be a mapping {n: {k: [...], b: [...]}}")
    return tuple(sorted(_count_keys(presets, "presets", MAX_SPRINGS)))


def params_from_dict(doc: Mapping, n: Optional[int] = None, source: str = "<dict>") -> ActuatorParams:
    """Validate a parsed YAML document into :class:`ActuatorParams`."""
    if not isinstance(doc, Mapping):
        raise ParamsError("top level must be a mapping")
    if n is not None:
        n = check_spring_count(n)

    arm = _get(doc, "arm", "<root>")
    integ = _get(doc, "integration", "<root>")
    lock = _get(doc, "goal_lock", "<root>")
    rew = _get(doc, "rewards", "<root>")
    spr = _get(doc, "springs", "<root>")
    rst = _get(doc, "reset", "<root>")

    # ---- which springs -------------------------------------------------
    presets = doc.get("presets")
    custom = isinstance(spr, Mapping) and ("k" in spr or "b" in spr)
    preset_id: Optional[int] = None
    table: Optional[Mapping] = None
    prefix = "springs"
    if presets is not None and not isinstance(presets, Mapping):
        raise ParamsError("presets: must be a mapping {n: {k: [...], b: [...]}}")
    preset_keys = _count_keys(presets, "presets", MAX_SPRINGS) if presets else {}
    if n is not None and n in preset_keys:
        preset_id = n
        table = presets[preset_keys[n]]
        prefix = f"presets.{n}"
        if not isinstance(table, Mapping):
            raise ParamsError(f"{prefix}: must be a mapping with k and b lists")
    elif custom:
        table = spr
    elif n is None:
        raise ParamsError("n: no spring count given and the file has no custom springs.k/springs.b")
    else:
        known = ", ".join(str(p) for p in sorted(preset_keys)) or "none"
        raise ParamsError(f"n: unknown preset n={n} (presets in file: {known})")

    k = _num_list(_get(table, "k", prefix), f"{prefix}.k", *LIMITS["k"])
    b = _num_list(_get(table, "b", prefix), f"{prefix}.b", *LIMITS["b"])
    n_file = len(k)
    if n is None:
        n = n_file
    if not 1 <= n <= MAX_SPRINGS:
        raise ParamsError(f"n: must be between 1 and {MAX_SPRINGS}, got {n} ({prefix}.k has {n_file} entries)")
    if len(k) != n:
        raise ParamsError(f"{prefix}.k: length {len(k)} does not match n={n}")
    if len(b) != n:
        raise ParamsError(f"{prefix}.b: length {len(b)} does not match n={n}")

    r_raw = _get(spr, "wrap_radius", "springs")
    if isinstance(r_raw, (list, tuple)):
        r = _num_list(r_raw, "springs.wrap_radius", *LIMITS["wrap_radius"])
        if len(r) != n:
            raise ParamsError(f"springs.wrap_radius: length {len(r)} does not match n={n}")
    else:
        r = np.full(n, _num(r_raw, "springs.wrap_radius", *LIMITS["wrap_radius"]))

    x_min = _num(_get(spr, "displacement_min", "springs"), "springs.displacement_min",
                 *LIMITS["displacement"])
    x_max = _num(_get(spr, "displacement_max", "springs"), "springs.displacement_max",
                 *LIMITS["displacement"])
    if not x_min < x_max:
        raise ParamsError(f"springs.displacement_min ({x_min}) must be < springs.displacement_max ({x_max})")

    # ---- arm --------------------------------------------------------------
    g = _num(_get(arm, "gravity", "arm"), "arm.gravity", *LIMITS["gravity"])
    m = _num(_get(arm, "mass", "arm"), "arm.mass", *LIMITS["mass"])
    L = _num(_get(arm, "length", "arm"), "arm.length", *LIMITS["length"])
    amin = _num(_get(arm, "angle_min_deg", "arm"), "arm.angle_min_deg", *LIMITS["angle_deg"])
    amax = _num(_get(arm, "angle_max_deg", "arm"), "arm.angle_max_deg", *LIMITS["angle_deg"])
    if not amin < amax:
        raise ParamsError(f"arm.angle_min_deg ({amin}) must be < arm.angle_max_deg ({amax})")

    # ---- integration ------------------------------------------------------
    dt = _num(_get(integ, "dt", "integration"), "integration.dt", *LIMITS["dt"])
    rate = _num(_get(integ, "control_rate_hz", "integration"), "integration.control_rate_hz",
                *LIMITS["control_rate_hz"])
    frame_skip = 1.0 / (rate * dt)
    max_sub = LIMITS["substeps"][1]
    if not 1.0 - 1e-6 <= frame_skip <= max_sub or abs(frame_skip - round(frame_skip)) > 1e-6:
        raise ParamsError(
            f"integration.control_rate_hz: 1/(rate*dt) = {frame_skip:g} must be a whole number of "
            f"substeps in [1, {max_sub:g}]")
    substeps = int(round(frame_skip))
    mes = _num(_get(integ, "max_episode_steps", "integration"), "integration.max_episode_steps",
               *LIMITS["max_episode_steps"])
    if mes != int(mes):
        raise ParamsError(f"integration.max_episode_steps: must be a whole number, got {mes}")

    # ---- goal lock, rewards, reset ----------------------------------------
    window = _num(_get(lock, "window_deg", "goal_lock"), "goal_lock.window_deg", *LIMITS["window_deg"])
    lockv = _num(_get(lock, "velocity", "goal_lock"), "goal_lock.velocity", *LIMITS["lock_velocity"])
    r_inv = _num(_get(rew, "invalid", "rewards"), "rewards.invalid", *LIMITS["reward"])
    r_goal = _num(_get(rew, "goal", "rewards"), "rewards.goal", *LIMITS["reward"])
    disc = _num(rew.get("discount", 0.99), "rewards.discount", *LIMITS["fraction"])

    tf = _num(_get(rst, "theta_fraction_of_limits", "reset"), "reset.theta_fraction_of_limits",
              *LIMITS["fraction"])
    gf = _num(_get(rst, "goal_fraction_of_limits", "reset"), "reset.goal_fraction_of_limits",
              *LIMITS["fraction"])
    vmax = velocity_limit(math.radians(amin), math.radians(amax), dt)
    om = _num_list(_get(rst, "omega", "reset"), "reset.omega", -vmax, vmax)
    if len(om) != 2 or not om[0] <= om[1]:
        raise ParamsError(f"reset.omega: expected [low, high] with low <= high, got {om.tolist()}")

    plant = _plant_from_doc(doc, amin, amax)

    return ActuatorParams(
        n=n, k=_ro(k), b=_ro(b), r=_ro(r),
        gravity=g, mass=m, length=L,
        angle_min=math.radians(amin), angle_max=math.radians(amax),
        x_min=x_min, x_max=x_max,
        dt=dt, control_rate_hz=rate, substeps=substeps, max_episode_steps=int(mes),
        goal_window=math.radians(window), lock_velocity=lockv,
        reward_invalid=r_inv, reward_goal=r_goal, discount=disc,
        theta_fraction=tf, omega_low=float(om[0]), omega_high=float(om[1]), goal_fraction=gf,
        preset=preset_id, source=source,
        published=_published_table(doc.get("published_table1")),
        plant=plant,
    )


def _section_num(sec: Mapping, key: str, where: str, limit: str) -> float:
    return _num(_get(sec, key, where), f"{where}.{key}", *LIMITS[limit])


def _pair(sec: Mapping, key: str, where: str, limit: str) -> Tuple[float, float]:
    v = _num_list(_get(sec, key, where), f"{where}.{key}", *LIMITS[limit])
    if len(v) != 2 or not v[0] <= v[1]:
        raise ParamsError(f"{where}.{key}: expected [low, high] with low <= high, got {v.tolist()}")
    return float(v[0]), float(v[1])


def _no_extra(sec: Mapping, keys: Sequence[str], where: str) -> None:
    extra = sorted(str(k) for k in sec if k not in keys)
    if extra:
        raise ParamsError(f"{where}: unknown key(s) {extra}; known: {list(keys)}")


#: the tracking task's generators and the keys each takes (era_sim.tasks reads them)
REFERENCE_KEYS = {"steps": ("levels_fraction", "dwell_s", "transition_s"),
                  "sine": ("amplitude_deg", "frequency_hz", "center_fraction"),
                  "gait": ("low_deg", "high_deg", "period_s"),
                  "stair": ("low_deg", "high_deg", "period_s", "stance_fraction")}
LOAD_KEYS = {"constant": ("torque",), "gait": ("amplitude",), "stair": ("amplitude",)}


def _motor_section(sec: Any, w: str) -> Motor:
    _get(sec, "torque_limit", w)
    _no_extra(sec, ("torque_constant", "winding_resistance", "gear_ratio", "torque_limit", "regenerative"), w)
    regen = _get(sec, "regenerative", w)
    if not isinstance(regen, bool):
        raise ParamsError(f"{w}.regenerative: expected true or false, got {regen!r}")
    return Motor(torque_limit=_section_num(sec, "torque_limit", w, "torque_limit"),
                 gear_ratio=_section_num(sec, "gear_ratio", w, "gear_ratio"),
                 torque_constant=_section_num(sec, "torque_constant", w, "torque_constant"),
                 winding_resistance=_section_num(sec, "winding_resistance", w, "winding_resistance"),
                 regenerative=regen)


def _plant_from_doc(doc: Mapping, amin_deg: float, amax_deg: float) -> PlantParams:
    """The optional ``losses``, ``motor`` and ``tracking`` sections (absent:
    none of it); a present section must hold every key, validated."""
    losses, motor, tracking = Losses(), Motor(), None
    if doc.get("losses") is not None:
        w = "losses"
        sec = doc["losses"]
        _get(sec, "spring_loss_factor", w)   # a mapping, or the error says so
        keys = ("spring_loss_factor", "spring_loss_frequency_hz", "clutch_switch_energy", "joint_viscous",
                "joint_coulomb", "coulomb_velocity")
        _no_extra(sec, keys, w)
        losses = Losses(
            spring_loss_factor=_section_num(sec, "spring_loss_factor", w, "loss_factor"),
            spring_loss_frequency_hz=_section_num(sec, "spring_loss_frequency_hz", w, "frequency_hz"),
            clutch_switch_energy=_section_num(sec, "clutch_switch_energy", w, "switch_energy"),
            joint_viscous=_section_num(sec, "joint_viscous", w, "joint_viscous"),
            joint_coulomb=_section_num(sec, "joint_coulomb", w, "joint_coulomb"),
            coulomb_velocity=_section_num(sec, "coulomb_velocity", w, "coulomb_velocity"))
    if doc.get("motor") is not None:
        motor = _motor_section(doc["motor"], "motor")
    motor_only = _motor_section(doc["motor_only"], "motor_only") if doc.get("motor_only") is not None else None
    if doc.get("tracking") is not None:
        w = "tracking"
        sec = doc["tracking"]
        _get(sec, "episode_steps", w)
        _no_extra(sec, ("episode_steps", "lookahead", "energy_weight", "integrator", "rk4_substeps", "references",
                        "loads"), w)
        integrator = _get(sec, "integrator", w)
        if integrator not in ("rk4", "report"):
            raise ParamsError(f"tracking.integrator: must be 'rk4' or 'report', got {integrator!r}")
        steps = _section_num(sec, "episode_steps", w, "max_episode_steps")
        look = _section_num(sec, "lookahead", w, "lookahead")
        rk4_sub = _section_num(sec, "rk4_substeps", w, "rk4_substeps") if "rk4_substeps" in sec else 0
        for name, v in (("episode_steps", steps), ("lookahead", look), ("rk4_substeps", rk4_sub)):
            if v != int(v):
                raise ParamsError(f"tracking.{name}: must be a whole number, got {v}")
        refs = _get(sec, "references", w)
        loads = _get(sec, "loads", w)
        for what, table, known in (("references", refs, REFERENCE_KEYS), ("loads", loads, LOAD_KEYS)):
            if not isinstance(table, Mapping):
                raise ParamsError(f"tracking.{what}: must be a mapping")
            if sorted(table) != sorted(known):
                raise ParamsError(f"tracking.{what}: expected exactly {sorted(known)}, got {sorted(map(str, table))}")
        def sub(table: Mapping, kind: str, keys: Sequence[str], where: str) -> Mapping:
            t = table[kind]
            _get(t, keys[0], where)      # a mapping, or the error says so
            _no_extra(t, keys, where)
            return t

        r_out: dict = {}
        for kind, keys in REFERENCE_KEYS.items():
            where = f"tracking.references.{kind}"
            t = sub(refs, kind, keys, where)
            out: dict = {}
            for key in keys:
                if key.endswith("_deg") and kind == "sine":
                    out[key] = _pair(t, key, where, "angle_deg")
                elif key.endswith("_deg"):
                    v = _section_num(t, key, where, "angle_deg")
                    if not amin_deg <= v <= amax_deg:
                        raise ParamsError(f"{where}.{key}: {v} lies outside the arm's range [arm.angle_min_deg, "
                                          f"arm.angle_max_deg] = [{amin_deg}, {amax_deg}] deg")
                    out[key] = v
                elif key in ("dwell_s", "transition_s"):
                    out[key] = _pair(t, key, where, "seconds")
                elif key == "frequency_hz":
                    out[key] = _pair(t, key, where, "frequency_hz")
                elif key == "period_s":
                    out[key] = _section_num(t, key, where, "seconds")
                else:   # fractions
                    out[key] = _section_num(t, key, where, "fraction")
            if "low_deg" in out and not out["low_deg"] < out["high_deg"]:
                raise ParamsError(f"{where}: low_deg ({out['low_deg']}) must be < high_deg ({out['high_deg']})")
            if kind == "stair" and not 0.0 < out["stance_fraction"] < 1.0:
                raise ParamsError(f"{where}.stance_fraction: must be within (0, 1), got {out['stance_fraction']}")
            r_out[kind] = out
        l_out: dict = {}
        for kind, keys in LOAD_KEYS.items():
            where = f"tracking.loads.{kind}"
            t = sub(loads, kind, keys, where)
            if kind == "constant":
                l_out[kind] = {"torque": _pair(t, "torque", where, "load_torque")}
            else:
                l_out[kind] = {"amplitude": _section_num(t, "amplitude", where, "load_torque")}
        tracking = Tracking(episode_steps=int(steps), lookahead=int(look),
                            energy_weight=_section_num(sec, "energy_weight", w, "energy_weight"),
                            references=r_out, loads=l_out, integrator=integrator, rk4_substeps=int(rk4_sub))
    return PlantParams(losses=losses, motor=motor, tracking=tracking, motor_only=motor_only)


def _published_table(table: Any) -> dict:
    """``published_table1`` validated: ``{n: {"greedy": float, "trained": {k: float}}}``
    with integer ``n`` and ``k`` (both optional per row)."""
    name = "published_table1"
    if table is None:
        return {}
    if not isinstance(table, Mapping):
        raise ParamsError(f"{name}: must be a mapping {{n: {{greedy: ..., trained: {{k: ...}}}}}}")

    out: dict = {}
    for n, n_key in _count_keys(table, name, MAX_SPRINGS).items():
        row = table[n_key]
        where = f"{name}.{n_key}"
        if not isinstance(row, Mapping):
            raise ParamsError(f"{where}: must be a mapping with greedy and/or trained")
        entry: dict = {}
        if "greedy" in row:
            entry["greedy"] = _num(row["greedy"], f"{where}.greedy", *LIMITS["reward"])
        trained = row.get("trained", {})
        if not isinstance(trained, Mapping):
            raise ParamsError(f"{where}.trained: must be a mapping {{k: mean return}}")
        entry["trained"] = {k: _num(trained[key], f"{where}.trained.{key}", *LIMITS["reward"])
                            for k, key in _count_keys(trained, f"{where}.trained", 1 << MAX_SPRINGS).items()}
        out[n] = entry
    return out


_CACHE: dict = {}


def load_params(n: Optional[int] = 5, params_file: Optional[Union[str, os.PathLike]] = None) -> ActuatorParams:
    """Load and validate parameters.

    ``n``: spring count (preset key); may be ``None`` for a custom-springs file.
    ``params_file``: a YAML file of the packaged file's shape (default: packaged).
    The packaged presets are cached (the result is immutable).
    """
    if n is not None:
        n = check_spring_count(n)   # before the cache: True or 5.0 must not find n=1 or n=5
    if params_file is None:
        key = n
        if key in _CACHE:
            return _CACHE[key]
        p = params_from_dict(load_yaml(None), n=n, source="packaged:era_params.yaml")
        _CACHE[key] = p
        return p
    return params_from_dict(load_yaml(params_file), n=n, source=os.fspath(params_file))
