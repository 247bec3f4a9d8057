"""Learned-policy artifacts: one container, one loader, one directory convention.

Every learned policy (the Wolpertinger networks, the peer baselines, whatever
comes next) is stored the same way and loaded by :func:`load_artifact_policy`.

Container
---------
An artifact is a path *prefix* ``P``: the weights are ``P.safetensors``
(float32 tensors) and the metadata ``P.json``. Anything that names it is
accepted: ``P``, ``P.safetensors``, ``P.json``, or a directory ``D``, which
always means ``D/policy``. Training runs write ``<out>/best`` and
``<out>/last``; the shipped artifacts are ``era_controller/pretrained/n<N>.*``.

Metadata every format has (the format adds its own keys):

=================  ========================================================
format             the format's name (``era-wolpertinger``, ``era-peer``)
format_version     the format's version
n                  spring count
obs_offset/scale   ``(obs - offset) / scale``, one entry per observation column
actuator           ``{"fingerprint", "fields", "source"}``: the actuator it was
                   made for (:func:`era_sim.params.actuator_fields`, every field
                   that changes the dynamics, the rewards or the episode rules)
training_config    how it was trained (a dict)
versions           python / torch / numpy / ... / git commit at save time
evaluation         the score recorded at save time, or ``null``
tensors_sha256     sha256 of the weights file (checked before use)
=================  ========================================================

Formats
-------
A format is an :class:`ArtifactFormat`: its name and version, ``validate(meta)``
for its own keys, ``shapes(meta)`` (the exact tensor names and shapes the
metadata declares) and ``build(meta, tensors, params, **kw)`` (the numpy
policy). A format registers itself with :func:`register_format`; the loader
finds the one a file names through the ``era_controller.artifact_formats``
entry points (``setup.py``), importing only that format's module. This module
knows no format.

Safety
------
Loading never unpickles: metadata through ``json.loads``, weights through
``safetensors.safe_open``; pickle-style suffixes are refused before anything
is opened. Both files must be regular files (links resolved) of a plausible
size before a byte is read: the JSON at most 4 MiB and not empty (a
``/proc`` file reads as size 0 and may block), the weights exactly the size
the declared shapes need, at most :data:`MAX_TENSOR_BYTES`. Every problem is
one :class:`CheckpointError` (a ``ValueError``) that names it. Writes are
atomic (a temporary file in the same directory, then ``os.replace``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import stat
import sys
import tempfile
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple

import numpy as np

from era_sim.layout import observation_width
from era_sim.params import actuator_fields, actuator_fingerprint, fields_fingerprint, fingerprint_differences

__all__ = ["CheckpointError", "ArtifactFormat", "register_format", "artifact_format", "resolve_prefix",
           "atomic_write", "sha256_file", "write_artifact", "read_artifact", "load_artifact_policy",
           "resolve_spec", "pretrained_dir", "pretrained_path", "shipped_pretrained", "versions",
           "upgrade_artifact", "MAX_TENSOR_BYTES", "MAX_JSON_BYTES", "finite_number", "check_int"]

PICKLE_SUFFIXES = (".pt", ".pth", ".pkl", ".pickle", ".bin", ".ckpt", ".npz", ".npy")
MAX_JSON_BYTES = 4 << 20
#: the most tensor data an artifact may declare (the largest shipped: 4.8 MB)
MAX_TENSOR_BYTES = 256 << 20
_MAX_HEADER_BYTES = 1 << 20
ENTRY_POINT_GROUP = "era_controller.artifact_formats"


class CheckpointError(ValueError):
    """An artifact is missing, malformed, or does not fit the requested actuator."""


@dataclass(frozen=True)
class ArtifactFormat:
    """One kind of learned policy in the artifact container (see the module doc)."""

    name: str
    version: int
    validate: Callable[[dict], None]                         # the format's own keys
    shapes: Callable[[dict], Dict[str, Tuple[int, ...]]]     # tensor name -> shape
    build: Callable[..., Any]                                # (meta, tensors, params, **kw) -> Policy
    #: the observation width obs_offset / obs_scale cover (default: the goal task's, era_sim.layout)
    obs_width: Optional[Callable[[dict], int]] = None
    #: the task its policies act in: ``goal`` (era_sim/ERA-v0) or ``track`` (ERA-track-v0)
    task: str = "goal"


_FORMATS: Dict[str, ArtifactFormat] = {}


def register_format(fmt: ArtifactFormat) -> ArtifactFormat:
    """Make ``fmt`` loadable (a format module calls this when imported)."""
    _FORMATS[fmt.name] = fmt
    return fmt


def artifact_format(name: str) -> ArtifactFormat:
    """The registered format ``name``, imported through its entry point if needed."""
    if name not in _FORMATS:
        from importlib.metadata import entry_points

        for ep in entry_points(group=ENTRY_POINT_GROUP):
            if ep.name == name:
                register_format(ep.load())
                break
    if name not in _FORMATS:
        raise CheckpointError(f"metadata: unknown format {name!r}; known: {sorted(known_formats())}")
    return _FORMATS[name]


def known_formats() -> List[str]:
    from importlib.metadata import entry_points

    return sorted(set(_FORMATS) | {ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)})


# ---------------------------------------------------------------- small checks
def finite_number(v) -> bool:
    """A plain finite, normal number (no bool, no int beyond a float, no subnormal)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        f = float(v)
    except OverflowError:
        return False
    return math.isfinite(f) and (f == 0.0 or abs(f) >= sys.float_info.min)


def show(v, limit: int = 120) -> str:
    s = repr(v)
    return s if len(s) <= limit else s[:limit] + "..."


def check_int(meta: Mapping, key: str, where: str = "metadata", lo: int = -2**63, hi: int = 2**64 - 1) -> int:
    v = meta.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise CheckpointError(f"{where}: {key!r} must be an integer (64-bit) within [{lo}, {hi}], got {show(v)}")
    return v


def check_str(meta: Mapping, key: str, choices=None, where: str = "metadata") -> str:
    v = meta.get(key)
    if not isinstance(v, str):
        raise CheckpointError(f"{where}: {key!r} must be a string, got {show(v)}")
    if choices is not None and v not in choices:
        raise CheckpointError(f"{where}: {key!r} must be one of {list(choices)}, got {show(v)}")
    return v


def check_floats(meta: Mapping, key: str, length: int, lo: float, hi: float) -> np.ndarray:
    v = meta.get(key)
    if not isinstance(v, list) or len(v) != length or not all(finite_number(s) and lo <= s <= hi for s in v):
        raise CheckpointError(f"metadata: {key!r} must be a list of {length} finite numbers "
                              f"within [{lo:g}, {hi:g}] (not subnormal), got {show(v)}")
    return np.asarray(v, dtype=np.float64)


# ---------------------------------------------------------------- paths and files
def resolve_prefix(path) -> str:
    """The artifact prefix for ``P``, ``P.safetensors``, ``P.json`` or a directory ``D`` (``D/policy``)."""
    p = os.fspath(path)
    low = p.lower()
    if low.endswith(PICKLE_SUFFIXES):
        raise CheckpointError(
            f"{p!r} looks like a pickle/torch file; only safetensors artifacts "
            f"(<prefix>.safetensors + <prefix>.json) are loaded, pickles never are")
    if os.path.isdir(p):
        return os.path.join(p, "policy")
    for suf in (".safetensors", ".json"):
        if low.endswith(suf):
            return p[: -len(suf)]
    return p


def _regular_file(path: str, what: str, max_bytes: int) -> int:
    """The size of ``path`` if it is a regular file (after links) of 1 to
    ``max_bytes`` bytes; a CheckpointError naming the problem otherwise."""
    try:
        st = os.stat(path)            # follows links: what would be read
    except FileNotFoundError:
        raise CheckpointError(f"{what} {path!r} does not exist") from None
    except OSError as exc:
        raise CheckpointError(f"{what} {path!r} cannot be read: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a directory" if stat.S_ISDIR(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
                else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise CheckpointError(f"{what} {path!r} is {kind}, not a regular file: not read")
    if st.st_size == 0:
        raise CheckpointError(f"{what} {path!r} is empty (or a /proc-style file that reports no size): not read")
    if st.st_size > max_bytes:
        raise CheckpointError(f"{what} {path!r} is {st.st_size} bytes (limit {max_bytes}): not read")
    return st.st_size


def atomic_write(path: str, write: Callable[[str], None]) -> None:
    """``write(tmp)`` into a temporary file beside ``path``, then rename it over ``path``."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=d)
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)     # mkstemp creates 0600; give normal file permissions
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_meta(json_path: str, meta: Mapping) -> None:
    """Write an artifact's metadata atomically (no NaN or inf: refused)."""
    text = json.dumps(meta, indent=2, allow_nan=False) + "\n"

    def write(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
    atomic_write(json_path, write)


def sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def versions() -> dict:
    """What made the artifact: python and library versions, the git commit."""
    import platform
    out = {"python": platform.python_version()}
    for mod in ("torch", "numpy", "gymnasium", "safetensors"):
        m = sys.modules.get(mod)
        if m is None and mod != "torch":   # never import torch just to name its version
            try:
                m = __import__(mod)
            except Exception:  # pragma: no cover
                m = None
        out[mod] = getattr(m, "__version__", None)
    out["git_commit"] = _git_commit()
    return out


def _git_commit() -> Optional[str]:
    import subprocess
    try:
        here = os.path.dirname(os.path.abspath(__file__))
        r = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if r.returncode == 0:
            commit = r.stdout.strip()
            d = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5)
            return commit + ("-dirty" if d.returncode == 0 and d.stdout.strip() else "")
    except Exception:
        pass
    return None


# ---------------------------------------------------------------- writing
def actuator_block(params) -> dict:
    """The ``actuator`` metadata of an artifact made for ``params``."""
    return {"fingerprint": actuator_fingerprint(params), "fields": actuator_fields(params),
            "source": str(params.source)}


def write_artifact(prefix, fmt: ArtifactFormat, tensors: Mapping[str, np.ndarray], meta: Mapping,
                   params, obs_offset, obs_scale, training_config: Mapping,
                   evaluation: Optional[Mapping] = None) -> str:
    """Write ``prefix.safetensors`` + ``prefix.json`` (atomically, weights first).

    ``meta``: the format's own keys; the common ones come from the other
    arguments. The tensors must match what ``fmt.shapes`` derives from the
    metadata. Returns the prefix.
    """
    from safetensors.numpy import save_file

    p = os.fspath(prefix)
    prefix = os.path.join(p, "policy") if os.path.isdir(p) else resolve_prefix(p)
    full = {"format": fmt.name, "format_version": fmt.version, "n": int(params.n), **dict(meta),
            "obs_offset": [float(v) for v in obs_offset], "obs_scale": [float(v) for v in obs_scale],
            "actuator": actuator_block(params), "training_config": dict(training_config),
            "versions": versions(), "evaluation": None if evaluation is None else dict(evaluation)}
    fmt.validate(full)
    expected = fmt.shapes(full)
    tens = {k: np.ascontiguousarray(np.asarray(v, dtype=np.float32)) for k, v in tensors.items()}
    if set(tens) != set(expected) or any(tuple(tens[k].shape) != expected[k] for k in expected):
        raise CheckpointError(f"write_artifact: the tensors do not match the shapes {fmt.name} declares")
    st_path = prefix + ".safetensors"
    atomic_write(st_path, lambda tmp: save_file(tens, tmp, metadata={"format": fmt.name}))
    full["tensors_sha256"] = sha256_file(st_path)
    write_meta(prefix + ".json", full)
    return prefix


# ---------------------------------------------------------------- reading
_COMMON = ("format", "format_version", "n", "obs_offset", "obs_scale", "actuator", "training_config",
           "versions", "evaluation", "tensors_sha256")


def read_meta(json_path: str) -> dict:
    """The metadata object of ``json_path`` (size-checked, never blocking on a special file)."""
    size = _regular_file(json_path, "artifact metadata", MAX_JSON_BYTES)
    try:
        with open(json_path, "rb") as fh:
            raw = fh.read(size + 1)
        meta = json.loads(raw.decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise CheckpointError(f"artifact metadata {json_path!r} is not valid JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"artifact metadata {json_path!r}: top level must be an object")
    return meta


def validate_common(meta: dict) -> ArtifactFormat:
    """Check the keys every format has; return the format the file names."""
    missing = [k for k in _COMMON if k not in meta]
    if missing:
        raise CheckpointError(f"metadata: missing key(s) {missing}")
    fmt = artifact_format(check_str(meta, "format"))
    fv = check_int(meta, "format_version")
    if fv != fmt.version:
        hint = " (an older artifact: `era artifact upgrade PATH` re-saves it)" if fv < fmt.version else ""
        raise CheckpointError(f"metadata: format_version {fv} of {fmt.name} is not supported "
                              f"(this code reads {fmt.version}){hint}")
    n = check_int(meta, "n", lo=1, hi=16)
    width = fmt.obs_width(meta) if fmt.obs_width is not None else observation_width(n)
    # observation = (raw - offset) / scale; sanity bounds around any actuator's ranges
    check_floats(meta, "obs_offset", width, -1e6, 1e6)
    check_floats(meta, "obs_scale", width, 1e-6, 1e6)
    act = meta["actuator"]
    if not isinstance(act, dict):
        raise CheckpointError(f"metadata: 'actuator' must be an object, got {show(act)}")
    fp = check_str(act, "fingerprint", where="metadata.actuator")
    if len(fp) != 64 or any(ch not in "0123456789abcdef" for ch in fp):
        raise CheckpointError(f"metadata.actuator: fingerprint must be 64 hex digits, got {show(fp)}")
    if not isinstance(act.get("fields"), dict):
        raise CheckpointError("metadata.actuator: 'fields' must be an object (the actuator's fields)")
    try:
        consistent = fields_fingerprint(act["fields"]) == fp
    except (TypeError, ValueError, OverflowError):
        consistent = False
    if not consistent:
        raise CheckpointError("metadata.actuator: 'fields' do not match its fingerprint (edited by hand?)")
    if act["fields"].get("n") != n:
        raise CheckpointError(f"metadata: actuator.fields.n={show(act['fields'].get('n'))} does not match n={n}")
    for key in ("training_config", "versions"):
        if not isinstance(meta[key], dict):
            raise CheckpointError(f"metadata: {key!r} must be an object")
    ev = meta["evaluation"]
    if ev is not None:
        if not isinstance(ev, dict):
            raise CheckpointError(f"metadata: 'evaluation' must be an object or null, got {show(ev)}")
        for key in ("episodes", "seed"):
            if key in ev:
                check_int(ev, key, "metadata.evaluation")
        mr = ev.get("mean_return")
        if not finite_number(mr) or not -1e9 <= mr <= 1e9:
            raise CheckpointError("metadata.evaluation: 'mean_return' must be a finite number within "
                                  f"[-1e9, 1e9], got {show(mr)}")
    check_str(meta, "tensors_sha256")
    fmt.validate(meta)
    return fmt


def _read_tensors(st_path: str, meta: dict, expected: Dict[str, Tuple[int, ...]]) -> Dict[str, np.ndarray]:
    from safetensors import safe_open

    need = sum(4 * int(np.prod(s, dtype=np.int64)) for s in expected.values())
    if need > MAX_TENSOR_BYTES:
        raise CheckpointError(f"metadata declares {need} bytes of weights (limit {MAX_TENSOR_BYTES}): not read")
    size = _regular_file(st_path, "artifact weights", MAX_TENSOR_BYTES + _MAX_HEADER_BYTES + 8)
    with open(st_path, "rb") as fh:
        head = fh.read(16)
    if len(head) < 9 or head[8:9] != b"{":     # safetensors: u64 header length, then JSON
        if head[:2] == b"PK" or (head[:1] == b"\x80" and head[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05")):
            raise CheckpointError(f"{st_path!r} is a pickle / zip (torch.save) file, not safetensors; "
                                  "it was not loaded")
        raise CheckpointError(f"{st_path!r} is not a valid safetensors file (no JSON header)")
    header_len = int.from_bytes(head[:8], "little")
    if header_len > _MAX_HEADER_BYTES:
        raise CheckpointError(f"{st_path!r}: a {header_len}-byte safetensors header (limit {_MAX_HEADER_BYTES})")
    out: Dict[str, np.ndarray] = {}
    try:
        with safe_open(st_path, framework="numpy") as f:
            # names and shapes from the header alone, before any tensor is read
            names = set(f.keys())
            missing = sorted(set(expected) - names)
            extra = sorted(names - set(expected))
            if missing:
                raise CheckpointError(f"{st_path!r}: missing tensor(s) {missing} (declared by the metadata sizes)")
            if extra:
                raise CheckpointError(f"{st_path!r}: unexpected tensor(s) {extra}")
            for name in sorted(expected):
                shape = tuple(f.get_slice(name).get_shape())
                if shape != expected[name]:
                    raise CheckpointError(f"{st_path!r}: tensor {name} has shape {shape}, "
                                          f"the metadata declares {expected[name]}")
            if size != 8 + header_len + need:
                raise CheckpointError(f"{st_path!r} is {size} bytes; the shapes its metadata declares need "
                                      f"{need} bytes of float32 data (+ a {header_len}-byte header)")
            for name in sorted(expected):
                arr = f.get_tensor(name)
                if arr.dtype != np.float32:
                    raise CheckpointError(f"{st_path!r}: tensor {name} has dtype {arr.dtype}, expected float32")
                if not np.all(np.isfinite(arr)):
                    bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
                    raise CheckpointError(f"{st_path!r}: tensor {name} has {bad} non-finite value(s) (NaN/inf)")
                out[name] = np.array(arr)
    except CheckpointError:
        raise
    except Exception as exc:   # SafetensorError, OSError, ... (truncated or corrupt file)
        raise CheckpointError(f"{st_path!r} is not a valid safetensors file "
                              f"(truncated or corrupt?): {type(exc).__name__}: {exc}") from None
    digest = sha256_file(st_path)
    if digest != meta["tensors_sha256"]:
        raise CheckpointError(f"{st_path!r}: sha256 {digest[:16]}... does not match the metadata "
                              f"tensors_sha256 {str(meta['tensors_sha256'])[:16]}... "
                              "(weights and metadata are from different artifacts?)")
    return out


def read_artifact(path, expect_format: Optional[str] = None) -> Tuple[dict, Dict[str, np.ndarray]]:
    """Validated ``(metadata, {name: float32 array})``; raises :class:`CheckpointError`."""
    prefix = resolve_prefix(path)
    meta = read_meta(prefix + ".json")
    fmt = validate_common(meta)
    if expect_format is not None and fmt.name != expect_format:
        raise CheckpointError(f"{prefix}: a {fmt.name} artifact, not {expect_format}")
    return meta, _read_tensors(prefix + ".safetensors", meta, fmt.shapes(meta))


def load_artifact_policy(path, n: Optional[int] = None, params_file=None, expect_format: Optional[str] = None,
                         params=None, task: Optional[str] = None, **kw):
    """The numpy policy of the artifact at ``path``, for the actuator ``n`` /
    ``params_file`` (default: the artifact's n, the packaged YAML), or for
    ``params`` itself; refused with the names of the fields that differ if it
    was made for another one. ``kw`` goes to the format's ``build`` (``k``,
    ``name``, ...). ``task`` (``goal`` / ``track``): refuse a policy for the other task."""
    from era_sim.params import ParamsError, load_params

    meta, tensors = read_artifact(path, expect_format)
    fmt = artifact_format(meta["format"])
    if task is not None and fmt.task != task:
        raise CheckpointError(f"{resolve_prefix(path)}: a {fmt.name} artifact is a policy for the {fmt.task} task, "
                              f"not the {task} task")
    cn = meta["n"]
    if n is not None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
            raise CheckpointError(f"n must be an integer, got {n!r}")
        if int(n) != cn:
            raise CheckpointError(f"artifact is for n={cn}, this actuator has n={int(n)}")
    if params is not None and params.n != cn:
        raise CheckpointError(f"artifact is for n={cn}, this actuator has n={params.n}")
    try:
        params = load_params(cn, params_file) if params is None else params
    except ParamsError as exc:
        raise CheckpointError(f"cannot load actuator parameters for n={cn}: {exc}") from None
    if actuator_fingerprint(params) != meta["actuator"]["fingerprint"]:
        diff = fingerprint_differences(meta["actuator"]["fields"], params)
        raise CheckpointError(
            f"artifact was made for another actuator ({meta['actuator'].get('source')!r}); "
            f"this one ({params.source}) differs in {', '.join(diff) or 'its fingerprint'}")
    return fmt.build(meta, tensors, params, **kw)


# ---------------------------------------------------------------- shipped artifacts
def pretrained_dir() -> str:
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "pretrained")


def shipped_pretrained() -> List[int]:
    """Spring counts with a shipped artifact (both files present)."""
    d = pretrained_dir()
    out = []
    if os.path.isdir(d):
        for f in os.listdir(d):
            if f.startswith("n") and f.endswith(".json") and f[1:-5].isascii() and f[1:-5].isdigit():
                if os.path.isfile(os.path.join(d, f[:-5] + ".safetensors")):
                    out.append(int(f[1:-5]))
    return sorted(out)


def pretrained_path(n: int) -> str:
    """Prefix of the shipped artifact for ``n`` (``pretrained/n<N>``)."""
    prefix = os.path.join(pretrained_dir(), f"n{int(n)}")
    if not (os.path.isfile(prefix + ".json") and os.path.isfile(prefix + ".safetensors")):
        shipped = shipped_pretrained()
        raise CheckpointError(f"no pretrained checkpoint for n={int(n)}; shipped: "
                              + (", ".join(f"n={s}" for s in shipped) or "none"))
    return prefix


def looks_like_artifact(spec: str) -> bool:
    """Whether ``spec`` names an artifact path (a suffix, a directory, a prefix on disk)."""
    s = os.fspath(spec)
    low = s.lower()
    return low.endswith((".safetensors", ".json") + PICKLE_SUFFIXES) or os.path.isdir(s) or _prefix_on_disk(s)


def _prefix_on_disk(s: str) -> bool:
    """A prefix whose ``.json`` or ``.safetensors`` is there."""
    return os.path.exists(s + ".json") or os.path.exists(s + ".safetensors")


def artifact_on_disk(spec: str) -> bool:
    """Whether the artifact ``spec`` names is there: the file or folder itself, or its
    ``.json`` / ``.safetensors`` (the names :func:`looks_like_artifact` takes)."""
    s = os.fspath(spec)
    return os.path.exists(s) or _prefix_on_disk(s)


def resolve_spec(spec: str, n: int = 5, params_file=None, k: Optional[int] = None, **kw):
    """Policy specs of artifacts (an ``era_controller.policy_specs`` entry point):
    ``pretrained`` (the shipped artifact for ``n``), ``pretrained:<N>``, or an
    artifact path. ``None`` for other specs."""
    s = spec.strip()
    if s.lower() == "pretrained" or s.lower().startswith("pretrained:"):
        m = s.split(":", 1)[1] if ":" in s else str(n)
        if not (m.isascii() and m.isdigit() and len(m) <= 2):
            raise CheckpointError(f"pretrained spec must be 'pretrained' or 'pretrained:<n>', got {spec!r}")
        return load_artifact_policy(pretrained_path(int(m)), n=n, params_file=params_file, k=k, name="pretrained",
                                    task="goal")
    scheme = s.split(":", 1)[0] if ":" in s.split("/", 1)[0] else ""
    if not scheme and looks_like_artifact(s):   # "peer:..." and the like are other resolvers'
        return load_artifact_policy(s, n=n, params_file=params_file, k=k, task="goal")
    return None


resolve_spec.spec_forms = ("pretrained", "pretrained:<n>", "<artifact path>")


# ---------------------------------------------------------------- upgrading
def legacy_fingerprint_v1(params) -> str:
    """The version-1 fingerprint (n and the float64 k, b, r arrays only), read
    by :func:`upgrade_artifact` and nothing else."""
    h = hashlib.sha256()
    h.update(f"era-actuator-v1 n={int(params.n)};".encode())
    for name in ("k", "b", "r"):
        arr = np.ascontiguousarray(np.asarray(getattr(params, name), dtype="<f8"))
        h.update(name.encode() + b":" + arr.tobytes())
    return h.hexdigest()


def upgrade_artifact(path, params_file=None) -> str:
    """Re-save a version-1 artifact's metadata in the current version: the one
    trusted step. Version 1 recorded only n, k, b and r; this checks those
    against the actuator it is told (``params_file``, default packaged) and
    then records every field of that actuator. The weights are not touched
    (their sha256 is checked first). Returns the prefix."""
    from era_sim.params import load_params

    prefix = resolve_prefix(path)
    meta = read_meta(prefix + ".json")
    fmt = artifact_format(check_str(meta, "format"))
    fv = check_int(meta, "format_version")
    if fv == fmt.version:
        return prefix
    if fv != 1:
        raise CheckpointError(f"{prefix}: format_version {fv} cannot be upgraded (only 1 -> {fmt.version})")
    n = check_int(meta, "n", lo=1, hi=16)
    params = load_params(n, params_file)
    act = meta.get("actuator")
    if not isinstance(act, dict) or act.get("fingerprint") != legacy_fingerprint_v1(params):
        raise CheckpointError(f"{prefix}: its k/b/r fingerprint is not this actuator's ({params.source}): "
                              "not upgraded")
    if sha256_file(prefix + ".safetensors") != meta.get("tensors_sha256"):
        raise CheckpointError(f"{prefix}: the weights do not match the metadata's sha256: not upgraded")
    new = {**meta, "format_version": fmt.version, "actuator": actuator_block(params)}
    new["upgraded_from"] = {"format_version": 1, "actuator": act}
    validate_common(new)
    write_meta(prefix + ".json", new)
    return prefix
