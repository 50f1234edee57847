"""Robomimic-style HDF5 demo files with MimicGen's ``datagen_info``: write, read, validate.

The layout (docs/ARCHITECTURE.md, "On-disk format") is robomimic's, so robomimic and
MimicGen read robozoo's files, and robozoo reads theirs::

    data/                      attrs: total, env_args (JSON), robozoo_meta (JSON)
      demo_<i>/                attrs: num_samples, language, robozoo_keys (JSON)
        obs/observation        (T, D)        obs/pixels (T, H, W, C) uint8
        next_obs/observation   (T, D)        next_obs/pixels
        actions (T, A)   rewards (T,)   dones (T,) uint8   states (T, S)
        terminated, truncated, success (T,) uint8          (the ``next/`` flags)
        datagen_info/{eef_pose, object_poses/<name>, subtask_term_signals/<name>,
                      gripper_action, target_pose}   (several arms: eef_pose/<arm>,
                      target_pose/<arm>, gripper_action/<arm>, as Isaac Lab Mimic writes them)
        extras/<key path>      every other key of the episode (root ``success``,
                               ``gripper``, ``next/eef_pose``, ...), stored as is
    mask/<filter key>          optional robomimic filter keys (lists of demo names)

``robozoo_keys`` records, for every leaf of the in-memory episode, where it lives and
its dtype and shape, so that :func:`write_demos` then :func:`read_demos` gives back the
same TensorDicts bit for bit. Files without it (robomimic's, MimicGen's) are read by
robomimic's conventions; see :func:`read_demos`.

h5py is used directly: TorchRL has no robomimic reader or writer.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Sequence

import h5py
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase, is_non_tensor

__all__ = ["DatasetError", "atomic_hdf5", "write_demos", "read_demos"]


class DatasetError(ValueError):
    """A malformed, unreadable or inconsistent dataset.

    The message names the file, the demo and the key where they apply, says what was
    expected and what was found, and how to fix it.
    """


def _err(path: Any, msg: str, *, demo: str | None = None, key: str | None = None, fix: str = "") -> DatasetError:
    where = str(path) + (f", demo '{demo}'" if demo else "") + (f", key '{key}'" if key else "")
    return DatasetError(f"{where}: {msg}" + (f". Fix: {fix}" if fix else ""))


# in-memory key -> (path inside the demo group, codec). Every other key goes to extras/.
_LAYOUT: dict[tuple[str, ...], tuple[str, str]] = {
    ("observation",): ("obs/observation", "plain"),
    ("pixels",): ("obs/pixels", "hwc"),
    ("next", "observation"): ("next_obs/observation", "plain"),
    ("next", "pixels"): ("next_obs/pixels", "hwc"),
    ("action",): ("actions", "plain"),
    ("state",): ("states", "plain"),
    ("next", "reward"): ("rewards", "flat"),
    ("next", "done"): ("dones", "flag"),
    ("next", "terminated"): ("terminated", "flag"),
    ("next", "truncated"): ("truncated", "flag"),
    ("next", "success"): ("success", "flag"),
    ("eef_pose",): ("datagen_info/eef_pose", "eef"),
    # the pose each step's action commands (MimicGen's target_pose), set by
    # robozoo.collectors.mimicgen.add_target_poses from the action and the controller frame
    ("target_pose",): ("datagen_info/target_pose", "eef"),
    ("object_poses",): ("datagen_info/object_poses", "split"),
    ("subtask_signals",): ("datagen_info/subtask_term_signals", "split"),
}
_REQUIRED_IN_MEMORY = [("observation",), ("action",), ("next", "observation"), ("next", "reward"), ("next", "done")]
_FIX_CORRUPT = "the file is truncated or corrupt (an interrupted copy or write?); re-create or re-copy it"


# ----------------------------------------------------------------------------- writing


def write_demos(path: str | os.PathLike, episodes: Sequence[TensorDictBase], meta: dict[str, Any], *, compress: bool = False) -> Path:
    """Write demos to a robomimic/MimicGen HDF5 file, atomically.

    The file is written to a temporary file in the same folder and moved over ``path``
    with :func:`os.replace` only once complete, so a crash or an error never leaves a
    half-written file, and an existing file at ``path`` stays intact until then.

    Args:
        path: the ``.hdf5`` file to (over)write; its folder is created if missing.
        episodes: episodes in the in-memory format (docs/ARCHITECTURE.md): TensorDicts
            with batch size ``[T]`` holding at least ``observation [T, D]``,
            ``action [T, A]``, ``next/observation``, ``next/reward [T, 1]`` and
            ``next/done [T, 1]``; every episode must have the same keys, dtypes and
            per-step shapes.
        meta: ``env.dataset_meta()``: ``env_args`` (robomimic's dict) and optionally
            ``language``, ``subtask_names``, ``object_names``, ``arm_names`` and
            ``gripper_action_dims`` (action indices of the gripper command(s)); must be
            JSON-serialisable.
        compress: gzip every dataset (smaller, slower).

    Returns:
        the path written, as a :class:`~pathlib.Path`.

    Raises:
        DatasetError: bad episodes (missing keys, mismatched shapes, NaN/inf) or meta;
            nothing is written then.

    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> ep = TensorDict({"observation": torch.zeros(3, 2), "action": torch.ones(3, 1),
    ...                  "next": {"observation": torch.ones(3, 2), "reward": torch.zeros(3, 1),
    ...                           "done": torch.tensor([[False], [False], [True]])}}, [3])
    >>> path = write_demos(tempfile.mkdtemp() + "/demos.hdf5", [ep], {"env_args": {}})
    >>> episodes, meta = read_demos(path)
    >>> bool((episodes[0] == ep).all()), meta["demos"]
    (True, ['demo_0'])
    """
    path = Path(path)
    episodes = list(episodes)
    _check_episodes_for_writing(path, episodes)
    try:
        meta_json = json.dumps(meta)
        env_args_json = json.dumps(meta.get("env_args", {}))
    except (TypeError, ValueError) as e:
        raise _err(path, f"meta is not JSON-serialisable ({e})", key="meta",
                   fix="pass plain dicts/lists/str/numbers, as env.dataset_meta() returns") from e
    with atomic_hdf5(path) as f:
        data = f.create_group("data")
        data.attrs["env_args"] = env_args_json
        data.attrs["robozoo_meta"] = meta_json
        data.attrs["total"] = int(sum(ep.batch_size[0] for ep in episodes))
        for i, ep in enumerate(episodes):
            _write_demo(data.create_group(f"demo_{i}"), ep, meta, compress, path)
    return path


@contextmanager
def atomic_hdf5(path: str | os.PathLike):
    """An ``h5py.File`` open for writing on a temporary file beside ``path``, moved over ``path``
    (fsync, then :func:`os.replace`) only when the block ends without an error; on an error the
    temporary file is removed and an existing ``path`` is untouched. Every robozoo HDF5 writer uses it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            yield f
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _check_episodes_for_writing(path: Path, episodes: list) -> None:
    if not episodes:
        raise _err(path, "no episodes to write (got an empty list)", fix="collect at least one episode")
    for i, ep in enumerate(episodes):
        if not isinstance(ep, TensorDictBase) or ep.batch_dims != 1 or ep.batch_size[0] == 0:
            got = f"batch size {list(ep.batch_size)}" if isinstance(ep, TensorDictBase) else type(ep).__name__
            raise _err(path, f"episode {i}: expected a TensorDict with batch size [T], T >= 1, got {got}",
                       fix="pass one unbatched env.rollout(...) per episode (split batched rollouts first)")
        for key in _REQUIRED_IN_MEMORY:
            if key not in ep.keys(True):
                raise _err(path, f"episode {i} lacks required key {'/'.join(key)!r}", key="/".join(key),
                           fix="episodes must follow the in-memory format of docs/ARCHITECTURE.md")
        for key in ep.keys(True):
            if is_non_tensor(ep.get(key)):
                raise _err(path, f"episode {i} holds non-tensor data at {_name(key)!r}", key=_name(key),
                           fix="keep strings in meta, or exclude the key before writing")
            value = ep.get(key)
            if isinstance(value, torch.Tensor) and value.is_floating_point() and not torch.isfinite(value).all():
                raise _err(path, f"episode {i} has NaN/inf at {_name(key)!r}", key=_name(key),
                           fix="fix the data before saving; readers reject non-finite values")
    _check_consistent(path, [f"demo_{i}" for i in range(len(episodes))], episodes)


def _name(key: str | tuple[str, ...]) -> str:
    return key if isinstance(key, str) else "/".join(key)


def _write_demo(g: h5py.Group, ep: TensorDictBase, meta: dict, compress: bool, path: Path) -> None:
    T = ep.batch_size[0]
    g.attrs["num_samples"] = T
    g.attrs["language"] = str(meta.get("language", ""))
    arms = list(meta.get("arm_names") or [])
    names = {("object_poses",): list(meta.get("object_names") or []),
             ("subtask_signals",): list(meta.get("subtask_names") or []),
             ("eef_pose",): arms, ("target_pose",): arms}
    schema = []

    def put(where: str, arr: np.ndarray) -> None:
        opts = {"compression": "gzip"} if compress and arr.size and arr.ndim else {}
        g.create_dataset(where, data=arr, **opts)

    for key in sorted(ep.keys(True, True), key=lambda k: (k,) if isinstance(k, str) else k):
        key = (key,) if isinstance(key, str) else tuple(key)
        if any("/" in part for part in key):
            raise _err(path, f"key {key} contains '/', which HDF5 reads as a group separator", key=_name(key),
                       fix="rename the key")
        t = ep.get(key).detach().cpu()
        try:
            arr = t.numpy()
        except TypeError as e:
            raise _err(path, f"dtype {t.dtype} has no numpy/HDF5 equivalent", key=_name(key),
                       fix="cast it (e.g. to float32) before writing") from e
        where, codec = _LAYOUT.get(key, ("extras/" + "/".join(key), "plain"))
        entry = {"key": list(key), "path": where, "codec": codec,
                 "dtype": str(t.dtype).removeprefix("torch."), "shape": list(t.shape[1:])}
        if codec == "hwc":
            if arr.ndim != 4:
                raise _err(path, f"expected pixels [T, C, H, W], got {list(t.shape)}", key=_name(key),
                           fix="store one camera image per step as uint8 [C, H, W]")
            put(where, np.ascontiguousarray(arr.transpose(0, 2, 3, 1)))
        elif codec in ("flat", "flag"):
            if arr[0].size != 1:
                raise _err(path, f"expected one value per step, got shape {list(t.shape)}", key=_name(key),
                           fix="rewards and done flags are [T, 1]")
            put(where, arr.reshape(T).astype(np.uint8) if codec == "flag" else arr.reshape(T))
        elif codec == "eef" and arr.ndim == 4 and arr.shape[1] == 1:
            put(where, arr[:, 0])  # one arm: MimicGen's (T, 4, 4)
        elif codec in ("split", "eef"):  # several arms: one dataset per arm, <key>/<arm>, as Isaac Lab Mimic
            n = arr.shape[1] if arr.ndim >= 2 else 0
            labels = names[key] or [f"{key[0]}_{j}" for j in range(n)]
            if len(labels) != n or len(set(labels)) != n:
                raise _err(path, f"{n} entries but names {labels}", key=_name(key),
                           fix="meta['object_names'] / meta['subtask_names'] must name each entry once")
            g.require_group(where)
            for j, label in enumerate(labels):
                put(f"{where}/{label}", arr[:, j].astype(np.int64) if t.dtype == torch.bool else arr[:, j])
            entry["names"] = labels
        else:
            put(where, arr)
        schema.append(entry)
    g.require_group("datagen_info")
    grip = _gripper_action(ep, meta, path)
    if len(arms) > 1 and grip.shape[1] % len(arms) == 0 and grip.shape[1]:  # per arm, as the poses
        for arm, part in zip(arms, np.split(grip, len(arms), axis=1)):
            put(f"datagen_info/gripper_action/{arm}", part)
    else:
        put("datagen_info/gripper_action", grip)
    g.attrs["robozoo_keys"] = json.dumps(schema)


def _gripper_action(ep: TensorDictBase, meta: dict, path: Path) -> np.ndarray:
    """The gripper command(s) ``(T, k)`` taken from the action, for MimicGen's ``gripper_action``.

    ``meta['gripper_action_dims']`` names the action indices; without it, arms with a
    ``gripper`` key get robosuite's convention (the last action dim of each arm's block),
    and arms without one an empty ``(T, 0)``.
    """
    action = ep.get("action").detach().cpu().numpy().reshape(ep.batch_size[0], -1)
    dims = meta.get("gripper_action_dims")
    if dims is None:
        n_arms = ep.get("eef_pose").shape[1] if "eef_pose" in ep.keys() else len(meta.get("arm_names") or [])
        A = action.shape[1]
        has = "gripper" in ep.keys() and n_arms > 0 and A % n_arms == 0
        dims = [(i + 1) * (A // n_arms) - 1 for i in range(n_arms)] if has else []
    bad = [d for d in dims if not isinstance(d, int) or not -action.shape[1] <= d < action.shape[1]]
    if bad:
        raise _err(path, f"gripper_action_dims {list(dims)} has indices {bad} outside action dim {action.shape[1]}",
                   key="gripper_action_dims", fix="list integer action indices of the gripper command(s)")
    return np.ascontiguousarray(action[:, list(dims)])


def _check_consistent(path: Any, names: list[str], episodes: list[TensorDictBase]) -> None:
    """Every episode has the first one's keys, dtypes and per-step shapes."""
    ref = {k: (v.dtype, tuple(v.shape[1:])) for k, v in episodes[0].items(True, True)}
    for name, ep in zip(names[1:], episodes[1:]):
        got = {k: (v.dtype, tuple(v.shape[1:])) for k, v in ep.items(True, True)}
        for k in sorted(set(ref) | set(got), key=_name):
            if k not in got or k not in ref:
                has, lacks = (names[0], name) if k in ref else (name, names[0])
                raise _err(path, f"key present in {has} but not in {lacks}", demo=name, key=_name(k),
                           fix="every demo of one file must have the same keys")
            if got[k] != ref[k]:
                what = "dim mismatch" if got[k][0] == ref[k][0] else "dtype mismatch"
                raise _err(path, f"{what} between demos: {names[0]} has dtype {ref[k][0]} shape {list(ref[k][1])} per step, "
                           f"{name} has dtype {got[k][0]} shape {list(got[k][1])}", demo=name, key=_name(k),
                           fix="keep one env configuration per file (or select demos with `demos=`)")


# ----------------------------------------------------------------------------- reading


class _Demo:
    """One demo group with validated access: every array read is checked for length and NaN/inf."""

    def __init__(self, path: Path, name: str, group: Any):
        self.path, self.name = path, name
        if not isinstance(group, h5py.Group):
            raise _err(path, f"expected a group, found {type(group).__name__}", demo=name,
                       fix="data/ must hold one group per demo")
        self.g = group
        if "actions" not in group:
            raise _err(path, "missing required dataset", demo=name, key="actions",
                       fix="every robomimic demo needs 'actions' (T, A)")
        self.T = int(group["actions"].shape[0]) if group["actions"].shape else 0
        if self.T == 0:
            raise _err(path, "zero-length demo (0 steps)", demo=name, key="actions",
                       fix="remove the demo from the file, or exclude it with `demos=`")
        n = group.attrs.get("num_samples")
        if n is not None and int(n) != self.T:
            raise _err(path, f"length mismatch: attribute num_samples={int(n)} but 'actions' has {self.T} steps",
                       demo=name, key="num_samples", fix="re-write the demo, or correct num_samples")

    def has(self, key: str) -> bool:
        return key in self.g

    def keys(self, key: str) -> list[str]:
        if key not in self.g or not isinstance(self.g[key], h5py.Group):
            raise _err(self.path, "missing required group", demo=self.name, key=key,
                       fix=f"robomimic demos store observations in the group '{key}/'")
        return sorted(self.g[key].keys())

    def shape(self, key: str) -> tuple[int, ...]:
        return tuple(self.g[key].shape)

    def array(self, key: str) -> np.ndarray:
        """The dataset at ``key`` (relative to the demo), ``(T, ...)``, checked."""
        if key not in self.g:
            raise _err(self.path, "missing required dataset", demo=self.name, key=key,
                       fix="add it, or read the file with matching `obs_keys=`")
        ds = self.g[key]
        if not isinstance(ds, h5py.Dataset):
            raise _err(self.path, "expected a dataset, found a group", demo=self.name, key=key)
        try:
            arr = ds[()]
        except OSError as e:
            raise _err(self.path, f"cannot read the data ({e})", demo=self.name, key=key, fix=_FIX_CORRUPT) from e
        if arr.ndim == 0 or arr.shape[0] != self.T:
            raise _err(self.path, f"length mismatch: {arr.shape[0] if arr.ndim else 'scalar'} steps but 'actions' "
                       f"has {self.T}", demo=self.name, key=key, fix="every per-step dataset of a demo has T rows")
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            bad = np.argwhere(~np.isfinite(arr.reshape(self.T, -1)))
            raise _err(self.path, f"{len(bad)} NaN/inf value(s), first at step {bad[0][0]}", demo=self.name, key=key,
                       fix="clean or drop this demo (exclude it with `demos=`)")
        return arr


def _natural(name: str) -> tuple:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name))


def _attr_str(v: Any) -> str:
    return v.decode() if isinstance(v, (bytes, np.bytes_)) else str(v)


def _json_attr(path: Path, attrs: Any, key: str) -> Any:
    if key not in attrs:
        return None
    try:
        return json.loads(_attr_str(attrs[key]))
    except (json.JSONDecodeError, TypeError) as e:
        raise _err(path, f"attribute is not valid JSON ({e})", key=f"data.attrs['{key}']",
                   fix="rewrite it with json.dumps(...); robomimic expects a JSON string") from e


def read_demos(path: str | os.PathLike, *, demos: Sequence[str] | None = None, filter_key: str | None = None,
               obs_keys: Sequence[str] | None = None) -> tuple[list[TensorDict], dict[str, Any]]:
    """Read demos from a robomimic/MimicGen/robozoo HDF5 file, validating everything.

    Files written by :func:`write_demos` come back exactly as written. Other robomimic
    files are read by robomimic's conventions: ``observation [T, D]`` float32 is the
    concatenation of the low-dimensional ``obs/<key>`` datasets (``obs_keys`` order,
    default sorted; images excluded), a single uint8 image key becomes ``pixels
    [T, C, H, W]``, ``next_obs`` likewise (built from ``obs[t+1]`` where the file has no
    ``next_obs``), ``next/terminated = next/done = dones``, ``truncated`` False, ``success``
    from a ``success`` dataset if any (else False), ``state`` from ``states``, and poses and
    subtask signals from ``datagen_info`` when present (``subtask_signals`` is ``[T, 0]``
    otherwise).

    Args:
        path: the HDF5 file.
        demos: demo names to read, in that order (default: all, in natural order).
        filter_key: instead of ``demos``, a robomimic filter key (``mask/<filter_key>``).
        obs_keys: ``obs/`` keys whose concatenation is ``observation``; an image key among
            them becomes ``pixels``.

    Returns:
        ``(episodes, meta)``: TensorDicts with batch size ``[T]`` in the in-memory format,
        and the file's metadata (``env_args``, ``language``, ``subtask_names``,
        ``object_names``, ``arm_names``, ...) plus ``obs_keys`` (the order used),
        ``demos`` (the names read) and ``format`` (``"robozoo"`` or ``"robomimic"``).

    Raises:
        DatasetError: missing/unreadable file, no ``data`` group, no demos, a zero-length
            demo, a missing ``actions``/``obs``, length or dimension mismatches, NaN/inf,
            bad JSON attributes, unknown demo names or filter keys.
    """
    path = Path(path)
    if not path.is_file():
        raise _err(path, "file not found", fix="check the path (demo files are written by replay.write_demos)")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise _err(path, f"not a readable HDF5 file ({e})", fix=_FIX_CORRUPT + "; demo files are HDF5 (.hdf5)") from e
    with f:
        try:
            return _read_file(path, f, demos, filter_key, obs_keys)
        except (OSError, KeyError, RuntimeError) as e:  # h5py's errors on a corrupt file
            raise _err(path, f"cannot read the file ({type(e).__name__}: {e})", fix=_FIX_CORRUPT) from e


def _read_file(path: Path, f: h5py.File, demos: Sequence[str] | None, filter_key: str | None,
               obs_keys: Sequence[str] | None) -> tuple[list[TensorDict], dict[str, Any]]:
    if "data" not in f or not isinstance(f["data"], h5py.Group):
        raise _err(path, f"no 'data' group (top level holds {sorted(f.keys())})", key="data",
                   fix="robomimic files keep demos under data/demo_<i>; write them with replay.write_demos")
    data = f["data"]
    available = sorted(data.keys(), key=_natural)
    if not available:
        raise _err(path, "empty file: 'data' holds zero demos", key="data", fix="write at least one demo")
    names = _select(path, f, available, demos, filter_key)
    env_args = _json_attr(path, data.attrs, "env_args")
    meta = _json_attr(path, data.attrs, "robozoo_meta")
    meta = dict(meta) if isinstance(meta, dict) else {}
    meta["env_args"] = env_args if env_args is not None else meta.get("env_args", {})
    meta.setdefault("language", _attr_str(data[names[0]].attrs.get("language", "")))
    robomimic = _RobomimicLayout(path, obs_keys)
    episodes, used = [], []
    for name in names:
        demo = _Demo(path, name, data[name])
        if "robozoo_keys" in demo.g.attrs:
            ep = _read_robozoo(demo, obs_keys)
        else:
            ep = robomimic.read(demo)
        if ep is not None:
            episodes.append(ep)
            used.append(name)
    robomimic.finish(meta)
    if not episodes:
        raise _err(path, "no usable transitions in the selected demos (see the warning above)", key="next_obs",
                   fix="add next_obs, or select longer demos")
    n_arms = episodes[0].get("eef_pose").shape[1] if "eef_pose" in episodes[0].keys() else 0
    meta.setdefault("arm_names", [f"robot{i}" for i in range(n_arms)])
    meta.setdefault("object_names", [])
    meta.setdefault("subtask_names", [])
    _check_consistent(path, used, episodes)
    robozoo = "robozoo_keys" in data[names[0]].attrs
    meta["obs_keys"] = list(obs_keys) if obs_keys is not None else (["observation"] if robozoo else robomimic.low)
    meta["demos"] = used
    meta["format"] = "robozoo" if robozoo else "robomimic"
    return episodes, meta


def _select(path: Path, f: h5py.File, available: list[str], demos: Sequence[str] | None, filter_key: str | None) -> list[str]:
    if demos is not None and filter_key is not None:
        raise _err(path, "both `demos` and `filter_key` given", key="filter_key", fix="pass one of them")
    if filter_key is not None:
        masks = sorted(f["mask"].keys()) if "mask" in f else []
        if filter_key not in masks:
            raise _err(path, f"filter key not found; the file has {masks or 'no mask/ group'}",
                       key=f"mask/{filter_key}", fix="pass one of the listed filter keys, or `demos=`")
        demos = [_attr_str(n) for n in f["mask"][filter_key][()]]
    if demos is None:
        return available
    missing = [d for d in demos if d not in available]
    if missing:
        raise _err(path, f"demo(s) {missing} not in the file; it has {available[:10]}"
                   + (f" ... ({len(available)} in all)" if len(available) > 10 else ""),
                   demo=missing[0], key="data", fix="pass names of existing demos")
    if not demos:
        raise _err(path, "the demo selection is empty", key=f"mask/{filter_key}" if filter_key else "demos",
                   fix="select at least one demo")
    return list(demos)


def _read_robozoo(demo: _Demo, obs_keys: Sequence[str] | None) -> TensorDict:
    try:
        schema = json.loads(_attr_str(demo.g.attrs["robozoo_keys"]))
    except json.JSONDecodeError as e:
        raise _err(demo.path, f"attribute is not valid JSON ({e})", demo=demo.name, key="robozoo_keys",
                   fix="re-write the file with replay.write_demos") from e
    T, td = demo.T, TensorDict({}, batch_size=[demo.T])
    for e in schema:
        codec, where = e["codec"], e["path"]
        if codec == "split" or (codec == "eef" and "names" in e):
            parts = [demo.array(f"{where}/{n}") for n in e["names"]]
            arr = np.stack(parts, axis=1) if parts else np.zeros((T, 0, *e["shape"][1:]))
        else:
            arr = demo.array(where)
            if codec == "hwc":
                if arr.ndim != 4:
                    raise _err(demo.path, f"expected images (T, H, W, C), got {arr.shape}", demo=demo.name, key=where)
                arr = arr.transpose(0, 3, 1, 2)
        try:
            arr = np.ascontiguousarray(arr.reshape(T, *e["shape"]).astype(np.dtype(e["dtype"]), copy=False))
        except (ValueError, TypeError) as err:
            raise _err(demo.path, f"cannot restore shape {[T, *e['shape']]} dtype {e['dtype']} from {arr.shape} "
                       f"{arr.dtype} ({err})", demo=demo.name, key=where,
                       fix="the dataset was edited after writing; re-write it") from err
        td.set(tuple(e["key"]), torch.from_numpy(arr))
    if obs_keys is not None:
        for prefix, nxt in (("obs", ()), ("next_obs", ("next",))):
            if demo.has(prefix):
                parts = [demo.array(f"{prefix}/{k}").reshape(T, -1).astype(np.float32) for k in obs_keys]
                td.set((*nxt, "observation"), torch.from_numpy(np.concatenate(parts, axis=1)))
    return td


class _RobomimicLayout:
    """Reads demos without robozoo's schema by robomimic's conventions (see :func:`read_demos`)."""

    def __init__(self, path: Path, obs_keys: Sequence[str] | None):
        self.path, self.obs_keys = path, obs_keys
        self.low: list[str] = []
        self.image: str | None = None
        self.decided = False
        self.dropped, self.dropped_demos, self.filled = 0, [], {}
        self.names: dict[str, list[str]] = {}

    def _decide(self, demo: _Demo) -> None:
        keys = demo.keys("obs")
        is_img = {k: len(demo.shape(f"obs/{k}")) >= 4 for k in keys}
        chosen = list(self.obs_keys) if self.obs_keys is not None else keys
        for k in chosen:
            if k not in keys:
                raise _err(self.path, f"obs key not found; obs/ has {keys}", demo=demo.name, key=f"obs/{k}",
                           fix="pass `obs_keys` from the listed ones")
        self.low = [k for k in chosen if not is_img[k]]
        imgs = [k for k in chosen if is_img[k] and demo.g[f"obs/{k}"].dtype == np.uint8]
        if self.obs_keys is not None and len(imgs) > 1:
            raise _err(self.path, f"{len(imgs)} image keys {imgs} in `obs_keys`; pixels holds one",
                       demo=demo.name, key=f"obs/{imgs[1]}", fix="pass one image key")
        if len(imgs) > 1:
            warnings.warn(f"{self.path}: image keys {imgs} found; none becomes 'pixels' "
                          "(pass one of them in `obs_keys` to load it)", stacklevel=5)
        self.image = imgs[0] if len(imgs) == 1 else None
        self.decided = True

    def _fill(self, demo: _Demo, key: str, value: np.ndarray) -> np.ndarray:
        if demo.has(key):
            return demo.array(key)
        self.filled[key] = self.filled.get(key, 0) + 1
        return value

    def read(self, demo: _Demo) -> TensorDict | None:
        if not self.decided:
            self._decide(demo)
        T = demo.T
        demo.keys("obs")
        obs = self._obs(demo, "obs")
        dones = self._fill(demo, "dones", np.zeros(T)).reshape(T, 1).astype(bool)
        ep = {"observation": obs[0], "action": demo.array("actions").reshape(T, -1).astype(np.float32),
              "next": {"reward": self._fill(demo, "rewards", np.zeros(T)).reshape(T, 1).astype(np.float32),
                       "terminated": dones, "truncated": np.zeros((T, 1), bool), "done": dones}}
        if self.image:
            ep["pixels"] = obs[1]
        succ = demo.array("success").reshape(T, 1).astype(bool) if demo.has("success") else np.zeros((T, 1), bool)
        ep["next"]["success"] = succ
        ep["success"] = np.concatenate([np.zeros((1, 1), bool), succ[:-1]])
        if demo.has("states"):
            ep["state"] = demo.array("states").reshape(T, -1).astype(np.float64)
        self._datagen(demo, ep)
        if demo.has("next_obs"):
            nxt = self._obs(demo, "next_obs")
        else:
            nxt = [np.concatenate([o[1:], o[-1:]]) if o is not None else None for o in obs]
            if not dones[-1, 0]:  # the last step's next observation is unknown: drop that transition
                self.dropped += 1
                self.dropped_demos.append(demo.name)
                if T == 1:
                    return None
                ep = _slice(ep, T - 1)
                nxt = [o[: T - 1] if o is not None else None for o in nxt]
                T -= 1
        ep["next"]["observation"] = nxt[0]
        if self.image:
            ep["next"]["pixels"] = nxt[1]
        return TensorDict(_to_torch(ep), batch_size=[T])

    def _obs(self, demo: _Demo, group: str) -> list[np.ndarray | None]:
        T = demo.T
        parts = [demo.array(f"{group}/{k}").reshape(T, -1).astype(np.float32) for k in self.low]
        low = np.concatenate(parts, axis=1) if parts else np.zeros((T, 0), np.float32)
        img = demo.array(f"{group}/{self.image}").transpose(0, 3, 1, 2) if self.image else None
        return [low, None if img is None else np.ascontiguousarray(img)]

    def _datagen(self, demo: _Demo, ep: dict) -> None:
        T, dg = demo.T, "datagen_info"
        for key in ("eef_pose", "target_pose"):
            if demo.has(f"{dg}/{key}"):
                if isinstance(demo.g[f"{dg}/{key}"], h5py.Group):  # per-arm groups (Isaac Lab Mimic's layout)
                    arms = demo.keys(f"{dg}/{key}")
                    self.names.setdefault("arm_names", arms)
                    pose = np.stack([demo.array(f"{dg}/{key}/{a}") for a in arms], axis=1).astype(np.float32)
                else:
                    pose = demo.array(f"{dg}/{key}").astype(np.float32)
                ep[key] = pose[:, None] if pose.ndim == 3 else pose
        signals = []
        for field, key in (("object_poses", "object_names"), ("subtask_term_signals", "subtask_names")):
            names = demo.keys(f"{dg}/{field}") if demo.has(f"{dg}/{field}") else []
            self.names.setdefault(key, names)
            arrs = [demo.array(f"{dg}/{field}/{n}") for n in names]
            if field == "object_poses" and names:
                ep["object_poses"] = np.stack(arrs, axis=1).astype(np.float32)
            elif field == "subtask_term_signals":
                signals = arrs
        ep["subtask_signals"] = np.stack(signals, axis=1).reshape(T, -1).astype(bool) if signals else np.zeros((T, 0), bool)

    def finish(self, meta: dict) -> None:
        """Fill in meta and warn (never silently) about what was dropped or filled in."""
        for key, names in self.names.items():
            meta.setdefault(key, names)
        if self.decided:
            meta.setdefault("image_key", self.image)
        if self.dropped:
            warnings.warn(f"{self.path}: dropped {self.dropped} transition(s), the last step of demo(s) "
                          f"{self.dropped_demos[:10]}: the file has no next_obs and these demos do not end in a "
                          "terminal step (dones[-1] == 0), so their last next observation is unknown", stacklevel=4)
        for key, n in self.filled.items():
            warnings.warn(f"{self.path}: {n} demo(s) have no '{key}' dataset; filled with zeros", stacklevel=4)


def _slice(tree: dict, n: int) -> dict:
    return {k: _slice(v, n) if isinstance(v, dict) else v[:n] for k, v in tree.items()}


def _to_torch(tree: dict) -> dict:
    return {k: _to_torch(v) if isinstance(v, dict) else torch.from_numpy(np.ascontiguousarray(v)) for k, v in tree.items()}
