"""Wolpertinger checkpoints: safetensors weights + a JSON metadata file.

Layout
------
A checkpoint is a *path prefix* ``P``: the weights are ``P.safetensors`` and
the metadata ``P.json``.  Anything that names it is accepted: ``P``,
``P.safetensors``, ``P.json``, or a directory ``D`` (meaning ``D/policy``).
Training writes ``<out>/best`` and ``<out>/last``; the shipped checkpoints
are ``era_controller/pretrained/n<N>.{safetensors,json}`` (flat, so that the
``package_data`` globs ``pretrained/*.json`` / ``pretrained/*.safetensors``
install them).

Tensors (float32): ``actor.layers.{i}.weight`` ``(sizes[i+1], sizes[i])`` and
``actor.layers.{i}.bias`` ``(sizes[i+1],)`` for ``actor_sizes``, likewise
``critic.layers.*`` for ``critic_sizes`` (the state path) and
``critic.action_in.weight`` ``(critic_sizes[2], critic_action_dim)`` (the
action enters the second hidden layer).  Nothing else.

Metadata (JSON object)
----------------------
=================  ========================================================
key                value
=================  ========================================================
format             ``"era-wolpertinger"``
format_version     ``1``
n, k               spring count, stored neighbour count
neighbours         ``integer`` | ``hamming`` | ``torque``
critic_action      ``scalar`` | ``scalar+bits`` | ``scalar+onehot``
actor_sizes        ``[width, hidden..., 1]`` (width: the observation's, era_sim.layout)
critic_sizes       ``[width, hidden..., 1]`` (>= 2 hidden layers)
critic_action_dim  d_a: 1 (scalar), 1+n (scalar+bits), 1+2^n (scalar+onehot)
obs_offset/scale   lists of ``width`` floats: ``(obs - offset) / scale``
actuator           ``{"n", "fingerprint", "source"}``; fingerprint = sha256
                   of n and the float64 k, b, r arrays (:func:`actuator_fingerprint`)
training_config    the full :class:`WolpertingerConfig` as a dict
versions           python / torch / numpy / gymnasium / safetensors / git
evaluation         ``{"episodes", "seed", "k", "mean_return", "success_rate",
                   ...}`` on the report's test starts, or ``null``
tensors_sha256     sha256 of the ``.safetensors`` file (checked last)
=================  ========================================================

Loading never unpickles: weights go through ``safetensors.safe_open`` only
and the metadata through ``json.load``; a path ending in ``.pt``/``.pth``/
``.pkl``/``.pickle``/``.bin`` is refused before it is opened.  Every problem is a
:class:`CheckpointError` (a ``ValueError``) whose message names it.
Writes are atomic (temporary file in the same directory, then ``os.replace``).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import tempfile
from typing import Dict, List, Optional, Tuple

import numpy as np

from era_sim.layout import observation_width

__all__ = ["CheckpointError", "FORMAT", "FORMAT_VERSION", "save_checkpoint", "read_checkpoint",
           "load_checkpoint_policy", "pretrained_path", "pretrained_dir", "shipped_pretrained",
           "actuator_fingerprint", "resolve_prefix", "resolve_spec", "versions"]

FORMAT = "era-wolpertinger"
FORMAT_VERSION = 1
_PICKLE_SUFFIXES = (".pt", ".pth", ".pkl", ".pickle", ".bin", ".ckpt", ".npz", ".npy")
_MAX_JSON_BYTES = 4 << 20


class CheckpointError(ValueError):
    """A checkpoint is missing, malformed, or does not fit the requested actuator."""


# ----------------------------------------------------------------------
def actuator_fingerprint(params) -> str:
    """sha256 hex of ``n`` and the float64 little-endian ``k``, ``b``, ``r`` arrays."""
    h = hashlib.sha256()
    h.update(f"era-actuator-v1 n={int(params.n)};".encode())
    for name in ("k", "b", "r"):
        arr = np.ascontiguousarray(np.asarray(getattr(params, name), dtype="<f8"))
        h.update(name.encode() + b":" + arr.tobytes())
    return h.hexdigest()


def versions() -> dict:
    import platform
    out = {"python": platform.python_version()}
    for mod in ("torch", "numpy", "gymnasium", "safetensors"):
        try:
            out[mod] = __import__(mod).__version__
        except Exception:  # pragma: no cover
            out[mod] = None
    out["git_commit"] = _git_commit()
    return out


def _git_commit() -> Optional[str]:
    import subprocess
    try:
        here = os.path.dirname(os.path.abspath(__file__))
        r = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                           text=True, timeout=5)
        if r.returncode == 0:
            commit = r.stdout.strip()
            d = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5)
            return commit + ("-dirty" if d.returncode == 0 and d.stdout.strip() else "")
    except Exception:
        pass
    return None


# ----------------------------------------------------------------------
def resolve_prefix(path) -> str:
    """Checkpoint prefix for ``P``, ``P.safetensors``, ``P.json`` or a directory."""
    p = os.fspath(path)
    low = p.lower()
    if low.endswith(_PICKLE_SUFFIXES):
        raise CheckpointError(
            f"{p!r} looks like a pickle/torch file; only safetensors checkpoints "
            f"(<prefix>.safetensors + <prefix>.json) are loaded, pickles never are")
    if os.path.isdir(p):
        return os.path.join(p, "policy")
    for suf in (".safetensors", ".json"):
        if low.endswith(suf):
            return p[: -len(suf)]
    return p


def _atomic_write(path: str, write) -> None:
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


def _sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_checkpoint(prefix, agent, evaluation: Optional[dict] = None, extra: Optional[dict] = None) -> str:
    """Write ``prefix.safetensors`` + ``prefix.json`` for a :class:`WolpertingerAgent`.

    Returns the prefix.  ``evaluation``: the greedy score dict to record.
    """
    from safetensors.torch import save_file
    prefix = resolve_prefix(prefix) if not os.path.isdir(os.fspath(prefix)) else \
        os.path.join(os.fspath(prefix), "policy")
    cfg = agent.cfg
    tensors = agent.tensors()
    st_path = prefix + ".safetensors"
    _atomic_write(st_path, lambda tmp: save_file(tensors, tmp, metadata={"format": FORMAT}))
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "n": int(cfg.n),
        "k": int(cfg.k),
        "neighbours": cfg.neighbours,
        "critic_action": cfg.critic_action,
        "actor_sizes": [len(agent.obs_offset), *[int(h) for h in cfg.actor_hidden], 1],
        "critic_sizes": [len(agent.obs_offset), *[int(h) for h in cfg.critic_hidden], 1],
        "critic_action_dim": int(agent.act_dim),
        "obs_offset": [float(v) for v in agent.obs_offset],
        "obs_scale": [float(v) for v in agent.obs_scale],
        "actuator": {"n": int(agent.params.n), "fingerprint": actuator_fingerprint(agent.params),
                     "source": str(agent.params.source)},
        "training_config": cfg.to_dict(),
        "versions": versions(),
        "evaluation": evaluation,
        "tensors_sha256": _sha256_file(st_path),
    }
    if extra:
        meta["extra"] = extra
    text = json.dumps(meta, indent=2, sort_keys=False, allow_nan=False)

    def write_json(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
    _atomic_write(prefix + ".json", write_json)
    return prefix


# ----------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------
def _int(meta, key, where="metadata") -> int:
    v = meta.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or not -2**63 <= v < 2**64:
        raise CheckpointError(f"{where}: {key!r} must be an integer (64-bit), got {_show(v)}")
    return v


def _str(meta, key, choices=None, where="metadata") -> str:
    v = meta.get(key)
    if not isinstance(v, str):
        raise CheckpointError(f"{where}: {key!r} must be a string, got {v!r}")
    if choices is not None and v not in choices:
        raise CheckpointError(f"{where}: {key!r} must be one of {list(choices)}, got {v!r}")
    return v


#: the widest layer a checkpoint may declare (today's widest is 1,024; the
#: n = 16 critic's input is 52 wide): a lying width cannot make a load
#: allocate gigabytes
MAX_LAYER_WIDTH = 1 << 16
#: how many layers (sizes entries) at most
MAX_LAYERS = 64


def _sizes(meta, key) -> List[int]:
    v = meta.get(key)
    if not isinstance(v, list) or not 2 <= len(v) <= MAX_LAYERS or any(
            isinstance(s, bool) or not isinstance(s, int) or not 1 <= s <= MAX_LAYER_WIDTH for s in v):
        raise CheckpointError(f"metadata: {key!r} must be a list of 2 to {MAX_LAYERS} integers in "
                              f"[1, {MAX_LAYER_WIDTH}], got {_show(v)}")
    return v


def _finite(v) -> bool:
    """A plain finite, normal number (no bool, no int beyond a float, no subnormal)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        f = float(v)
    except OverflowError:
        return False
    return math.isfinite(f) and (f == 0.0 or abs(f) >= sys.float_info.min)


def _show(v, limit: int = 120) -> str:
    s = repr(v)
    return s if len(s) <= limit else s[:limit] + "..."


def _floats(meta, key, length, lo: float, hi: float) -> np.ndarray:
    v = meta.get(key)
    if not isinstance(v, list) or len(v) != length or not all(_finite(s) and lo <= s <= hi for s in v):
        raise CheckpointError(f"metadata: {key!r} must be a list of {length} finite numbers "
                              f"within [{lo:g}, {hi:g}] (not subnormal), got {_show(v)}")
    return np.asarray(v, dtype=np.float64)


_REQUIRED = ("format", "format_version", "n", "k", "neighbours", "critic_action", "actor_sizes",
             "critic_sizes", "critic_action_dim", "obs_offset", "obs_scale", "actuator", "training_config", "versions",
             "evaluation", "tensors_sha256")


def _read_meta(json_path: str) -> dict:
    if not os.path.isfile(json_path):
        raise CheckpointError(f"checkpoint metadata {json_path!r} does not exist")
    size = os.path.getsize(json_path)
    if size > _MAX_JSON_BYTES:
        raise CheckpointError(f"checkpoint metadata {json_path!r} is {size} bytes (limit {_MAX_JSON_BYTES})")
    try:
        with open(json_path, "r", encoding="utf-8") as fh:
            meta = json.load(fh)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"checkpoint metadata {json_path!r} is not valid JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"checkpoint metadata {json_path!r}: top level must be an object")
    return meta


def _validate_meta(meta: dict) -> dict:
    from .neighbours import SCHEMES
    missing = [k for k in _REQUIRED if k not in meta]
    if missing:
        raise CheckpointError(f"metadata: missing key(s) {missing}")
    if meta["format"] != FORMAT:
        raise CheckpointError(f"metadata: format is {meta['format']!r}, expected {FORMAT!r}")
    fv = _int(meta, "format_version")
    if fv != FORMAT_VERSION:
        raise CheckpointError(f"metadata: format_version {fv} is not supported (this code reads {FORMAT_VERSION})")
    n = _int(meta, "n")
    if not 1 <= n <= 16:
        raise CheckpointError(f"metadata: n must be in [1, 16], got {n}")
    k = _int(meta, "k")
    if not 1 <= k <= (1 << n):
        raise CheckpointError(f"metadata: k must be in [1, 2^n = {1 << n}], got {k}")
    _str(meta, "neighbours", tuple(SCHEMES))
    enc = _str(meta, "critic_action", ("scalar", "scalar+bits", "scalar+onehot"))
    obs_dim = observation_width(n)
    d_a = {"scalar": 1, "scalar+bits": 1 + n, "scalar+onehot": 1 + (1 << n)}[enc]
    a_sizes = _sizes(meta, "actor_sizes")
    c_sizes = _sizes(meta, "critic_sizes")
    if a_sizes[0] != obs_dim or a_sizes[-1] != 1:
        raise CheckpointError(f"metadata: actor_sizes {a_sizes} must start with the observation width "
                              f"{obs_dim} (n={n}) and end with 1")
    if c_sizes[0] != obs_dim or c_sizes[-1] != 1 or len(c_sizes) < 4:
        raise CheckpointError(f"metadata: critic_sizes {c_sizes} must start with the observation width "
                              f"{obs_dim} (n={n}), have >= 2 hidden layers and end with 1")
    cad = _int(meta, "critic_action_dim")
    if cad != d_a:
        raise CheckpointError(f"metadata: critic_action_dim {cad} does not match critic_action "
                              f"{enc!r} for n={n} (expected {d_a})")
    # observation = (raw - offset) / scale; sanity bounds around any actuator's ranges
    _floats(meta, "obs_offset", obs_dim, -1e6, 1e6)
    _floats(meta, "obs_scale", obs_dim, 1e-6, 1e6)
    act = meta["actuator"]
    if not isinstance(act, dict):
        raise CheckpointError(f"metadata: 'actuator' must be an object, got {act!r}")
    if _int(act, "n", "metadata.actuator") != n:
        raise CheckpointError(f"metadata: actuator.n={act['n']} does not match n={n}")
    fp = _str(act, "fingerprint", where="metadata.actuator")
    if len(fp) != 64 or any(ch not in "0123456789abcdef" for ch in fp):
        raise CheckpointError(f"metadata.actuator: fingerprint must be 64 hex digits, got {fp!r}")
    for key in ("training_config", "versions"):
        if not isinstance(meta[key], dict):
            raise CheckpointError(f"metadata: {key!r} must be an object")
    ev = meta["evaluation"]
    if ev is not None:
        if not isinstance(ev, dict):
            raise CheckpointError(f"metadata: 'evaluation' must be an object or null, got {ev!r}")
        for key in ("episodes", "seed", "k"):
            _int(ev, key, "metadata.evaluation")
        mr = ev.get("mean_return")
        if not _finite(mr) or not -1e9 <= mr <= 1e9:
            raise CheckpointError("metadata.evaluation: 'mean_return' must be a finite number within "
                                  f"[-1e9, 1e9], got {_show(mr)}")
    _str(meta, "tensors_sha256")
    return meta


def _expected_shapes(meta) -> Dict[str, Tuple[int, ...]]:
    out = {}
    for net in ("actor", "critic"):
        s = meta[f"{net}_sizes"]
        for i in range(len(s) - 1):
            out[f"{net}.layers.{i}.weight"] = (s[i + 1], s[i])
            out[f"{net}.layers.{i}.bias"] = (s[i + 1],)
    out["critic.action_in.weight"] = (meta["critic_sizes"][2], meta["critic_action_dim"])
    return out


def _read_tensors(st_path: str, meta: dict) -> Dict[str, np.ndarray]:
    from safetensors import safe_open
    if not os.path.isfile(st_path):
        raise CheckpointError(f"checkpoint weights {st_path!r} do not exist")
    with open(st_path, "rb") as fh:
        head = fh.read(16)
    if len(head) < 9 or head[8:9] != b"{":     # safetensors: u64 header length, then JSON
        if head[:2] == b"PK" or (head[:1] == b"\x80" and head[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05")):
            raise CheckpointError(f"{st_path!r} is a pickle / zip (torch.save) file, not safetensors; "
                                  "it was not loaded")
        raise CheckpointError(f"{st_path!r} is not a valid safetensors file (no JSON header)")
    expected = _expected_shapes(meta)
    out: Dict[str, np.ndarray] = {}
    try:
        with safe_open(st_path, framework="numpy") as f:
            names = set(f.keys())
            missing = sorted(set(expected) - names)
            extra = sorted(names - set(expected))
            if missing:
                raise CheckpointError(f"{st_path!r}: missing tensor(s) {missing} (declared by the metadata sizes)")
            if extra:
                raise CheckpointError(f"{st_path!r}: unexpected tensor(s) {extra}")
            for name in sorted(expected):
                arr = f.get_tensor(name)
                if tuple(arr.shape) != expected[name]:
                    raise CheckpointError(f"{st_path!r}: tensor {name} has shape {tuple(arr.shape)}, "
                                          f"the metadata declares {expected[name]}")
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
    digest = _sha256_file(st_path)
    if digest != meta["tensors_sha256"]:
        raise CheckpointError(f"{st_path!r}: sha256 {digest[:16]}... does not match the metadata "
                              f"tensors_sha256 {str(meta['tensors_sha256'])[:16]}... "
                              "(weights and metadata are from different checkpoints?)")
    return out


def read_checkpoint(path) -> Tuple[dict, Dict[str, np.ndarray]]:
    """Validated ``(metadata, {name: float32 array})``; raises :class:`CheckpointError`."""
    prefix = resolve_prefix(path)
    meta = _validate_meta(_read_meta(prefix + ".json"))
    tensors = _read_tensors(prefix + ".safetensors", meta)
    return meta, tensors


def _layers(tensors, net, sizes):
    return [(tensors[f"{net}.layers.{i}.weight"], tensors[f"{net}.layers.{i}.bias"])
            for i in range(len(sizes) - 1)]


def load_checkpoint_policy(path, n: Optional[int] = None, k: Optional[int] = None,
                           params_file=None, name: Optional[str] = None):
    """A greedy :class:`~era_controller.learning.policy.WolpertingerPolicy` from a checkpoint.

    ``n``: the actuator the caller runs (default: the checkpoint's); refused if
    it differs.  ``params_file``: that actuator's YAML (default packaged); its
    k/b/r fingerprint must equal the checkpoint's.  ``k``: neighbours to score
    (default: the stored k).
    """
    from era_sim.params import ParamsError, load_params
    from .policy import WolpertingerPolicy
    meta, tensors = read_checkpoint(path)
    cn = meta["n"]
    if n is not None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
            raise CheckpointError(f"n must be an integer, got {n!r}")
        if int(n) != cn:
            raise CheckpointError(f"checkpoint is for n={cn}, this actuator has n={int(n)}")
    try:
        params = load_params(cn, params_file)
    except ParamsError as exc:
        raise CheckpointError(f"cannot load actuator parameters for n={cn}: {exc}") from None
    if params.n != cn:
        raise CheckpointError(f"checkpoint is for n={cn}, this actuator has n={params.n}")
    fp = actuator_fingerprint(params)
    if fp != meta["actuator"]["fingerprint"]:
        raise CheckpointError(
            f"checkpoint was trained on a different actuator (k/b/r fingerprint "
            f"{meta['actuator']['fingerprint'][:12]}..., source {meta['actuator'].get('source')!r}); "
            f"this actuator ({params.source}) has {fp[:12]}...")
    kk = meta["k"] if k is None else k
    if isinstance(kk, bool) or not isinstance(kk, (int, np.integer)) or not 1 <= int(kk) <= (1 << cn):
        raise CheckpointError(f"k must be an integer in [1, 2^n = {1 << cn}], got {kk!r}")
    return WolpertingerPolicy(params, _layers(tensors, "actor", meta["actor_sizes"]),
                              _layers(tensors, "critic", meta["critic_sizes"]),
                              tensors["critic.action_in.weight"],
                              meta["obs_offset"], meta["obs_scale"], meta["neighbours"], int(kk),
                              meta["critic_action"], name=name or "wolpertinger")


# ----------------------------------------------------------------------
# shipped checkpoints
# ----------------------------------------------------------------------
def pretrained_dir() -> str:
    return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "pretrained")


def shipped_pretrained() -> List[int]:
    """Spring counts with a shipped checkpoint (both files present)."""
    d = pretrained_dir()
    out = []
    if os.path.isdir(d):
        for f in os.listdir(d):
            if f.startswith("n") and f.endswith(".json") and f[1:-5].isdigit():
                if os.path.isfile(os.path.join(d, f[:-5] + ".safetensors")):
                    out.append(int(f[1:-5]))
    return sorted(out)


def pretrained_path(n: int) -> str:
    """Prefix of the shipped checkpoint for ``n`` (``pretrained/n<N>``)."""
    prefix = os.path.join(pretrained_dir(), f"n{int(n)}")
    if not (os.path.isfile(prefix + ".json") and os.path.isfile(prefix + ".safetensors")):
        shipped = shipped_pretrained()
        raise CheckpointError(f"no pretrained checkpoint for n={int(n)}; shipped: "
                              + (", ".join(f"n={s}" for s in shipped) or "none"))
    return prefix


def resolve_spec(spec: str, n: int = 5, params_file=None, k: Optional[int] = None, **kw):
    """Resolver for :func:`era_controller.policies.register_spec_resolver`.

    ``pretrained`` (the shipped checkpoint for ``n``), ``pretrained:<N>``, or a
    checkpoint path (prefix / ``.safetensors`` / ``.json`` / directory).
    Returns ``None`` for other specs.
    """
    s = spec.strip()
    if s.lower() == "pretrained":
        return load_checkpoint_policy(pretrained_path(n), n=n, k=k, params_file=params_file,
                                      name="pretrained")
    if s.lower().startswith("pretrained:"):
        m = s.split(":", 1)[1]
        if not m.isdigit():
            raise CheckpointError(f"pretrained spec must be 'pretrained' or 'pretrained:<n>', got {spec!r}")
        return load_checkpoint_policy(pretrained_path(int(m)), n=n, k=k, params_file=params_file,
                                      name="pretrained")
    low = s.lower()
    if low.endswith(_PICKLE_SUFFIXES):
        resolve_prefix(s)   # raises the pickle refusal
    if (low.endswith((".safetensors", ".json")) or os.path.isdir(s)
            or os.path.isfile(s + ".json") or os.path.isfile(s + ".safetensors")):
        return load_checkpoint_policy(s, n=n, k=k, params_file=params_file)
    return None
