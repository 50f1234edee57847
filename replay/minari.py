"""Reader for minari datasets already on disk (nothing is downloaded).

minari (0.5) keeps a dataset in ``<root>/<dataset_id>/data/`` as ``main_data.hdf5`` plus
``metadata.json``. Each ``episode_<i>`` group holds ``observations`` (``T + 1`` rows:
every state including the final one; a group per key for Dict/Tuple spaces),
``actions``, ``rewards``, ``terminations``, ``truncations`` (``T`` rows) and ``infos``.
:func:`read_minari` reads the file with h5py directly (``minari.load_dataset`` builds
whole numpy episodes through its own objects and needs the env's packages for some
spaces) and returns episodes in robozoo's in-memory format.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from tensordict import TensorDict

from .hdf5 import DatasetError, _check_consistent, _natural

__all__ = ["read_minari", "minari_root"]

_MAIN = "main_data.hdf5"


def minari_root(root: str | os.PathLike | None = None) -> Path:
    """The folder holding minari datasets: ``root``, else ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``."""
    if root is not None:
        return Path(root).expanduser()
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env).expanduser() if env else Path.home() / ".minari" / "datasets"


def _list_datasets(root: Path) -> list[str]:
    if not root.is_dir():
        return []
    found = {p.parent.parent.relative_to(root).as_posix() for p in root.glob("**/data/metadata.json")}
    found |= {p.parent.parent.relative_to(root).as_posix() for p in root.glob(f"**/data/{_MAIN}")}
    return sorted(found)


def _resolve(dataset: str | os.PathLike, root: str | os.PathLike | None) -> Path:
    direct = Path(dataset).expanduser()
    if direct.is_file():
        return direct
    if direct.is_dir() and ((direct / "data").is_dir() or (direct / _MAIN).is_file() or (direct / "metadata.json").is_file()):
        folder = direct / "data" if (direct / "data").is_dir() else direct
    else:
        base = minari_root(root)
        folder = base / str(dataset) / "data"
        if not folder.is_dir():
            found = _list_datasets(base)
            raise DatasetError(
                f"{base / str(dataset)}: minari dataset {str(dataset)!r} not found under {base}; datasets there: "
                f"{found[:20] or 'none'}{' ...' if len(found) > 20 else ''}. Fix: pass one of those ids, a path to the "
                "dataset folder or its main_data.hdf5, or set `root=` / MINARI_DATASETS_PATH (nothing is downloaded)")
    if not (folder / _MAIN).is_file():
        fmt = _metadata(folder).get("data_format", "unknown")
        raise DatasetError(f"{folder / _MAIN}: file not found (the dataset's data_format is {fmt!r}). Fix: only "
                           "minari's hdf5 format is read; re-create the dataset with data_format='hdf5'")
    return folder / _MAIN


def _metadata(folder: Path) -> dict[str, Any]:
    p = folder / "metadata.json"
    if not p.is_file():
        return {}
    key = "metadata.json"
    try:
        meta = json.loads(p.read_text())
        for key in ("observation_space", "action_space", "env_spec"):
            if isinstance(meta.get(key), str):
                meta[key] = json.loads(meta[key])
        return meta
    except json.JSONDecodeError as e:
        raise DatasetError(f"{p}, key '{key}': not valid JSON ({e}). Fix: restore the dataset's metadata.json") from e


def _is_image(space: dict | None) -> bool:
    """minari's ``is_image_space`` on a serialised space."""
    if not space or space.get("type") != "Box" or space.get("dtype") != "uint8":
        return False
    shape = space.get("shape", [])
    return (len(shape) in (2, 3) and shape[0] >= 32 and shape[1] >= 32
            and bool(np.all(np.asarray(space["low"]) == 0)) and bool(np.all(np.asarray(space["high"]) == 255)))


def _leaves(node: Any, space: dict | None, prefix: str = "") -> list[tuple[str, h5py.Dataset, dict | None]]:
    """``(name, dataset, space)`` per leaf, sorted keys for Dict, index order for Tuple."""
    if isinstance(node, h5py.Dataset):
        return [(prefix or node.name.rsplit("/", 1)[-1], node, space)]
    subs = (space or {}).get("subspaces")
    out = []
    for k in sorted(node.keys(), key=_natural):
        sub = None
        if isinstance(subs, dict):
            sub = subs.get(k)
        elif isinstance(subs, list) and k.startswith("_index_") and k[7:].isdigit() and int(k[7:]) < len(subs):
            sub = subs[int(k[7:])]
        out += _leaves(node[k], sub, f"{prefix}/{k}" if prefix else k)
    return out


class _Episode:
    def __init__(self, path: Path, name: str, group: Any):
        self.path, self.name, self.g = path, name, group
        if not isinstance(group, h5py.Group):
            raise self.err("expected an episode group", "rewards", "the file is not a minari dataset")
        actions = self.get("actions", None)
        first = actions if isinstance(actions, h5py.Dataset) else self.get("rewards", None)
        self.T = int(first.shape[0]) if first.shape else 0
        if self.T == 0:
            raise self.err("zero-length episode (0 steps)", "actions", "remove the episode from the dataset")

    def err(self, msg: str, key: str, fix: str) -> DatasetError:
        return DatasetError(f"{self.path}, episode '{self.name}', key '{key}': {msg}. Fix: {fix}")

    def get(self, key: str, rows: int | None) -> Any:
        if key not in self.g:
            raise self.err("missing required dataset", key, "minari episodes need observations, actions, rewards, "
                           "terminations and truncations")
        return self.g[key] if rows is None else self.array(self.g[key], key, rows)

    def array(self, ds: h5py.Dataset, key: str, rows: int) -> np.ndarray:
        try:
            arr = ds[()]
        except OSError as e:
            raise self.err(f"cannot read the data ({e})", key, "the file is truncated or corrupt; re-create it") from e
        if arr.ndim == 0 or arr.shape[0] != rows:
            raise self.err(f"length mismatch: {arr.shape[0] if arr.ndim else 'scalar'} rows, expected {rows} "
                           f"(T = {self.T} steps{', + 1 final observation' if rows == self.T + 1 else ''})", key,
                           "re-create the dataset; its arrays disagree in length")
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise self.err(f"{int((~np.isfinite(arr)).sum())} NaN/inf value(s)", key, "clean or drop this episode")
        return arr


def read_minari(dataset: str | os.PathLike, *, root: str | os.PathLike | None = None) -> tuple[list[TensorDict], dict[str, Any]]:
    """Read a minari dataset that is already on disk into robozoo's in-memory format.

    Args:
        dataset: a dataset id such as ``"D4RL/door/human-v2"`` (looked up under ``root``),
            or a path to the dataset's folder or to its ``main_data.hdf5``.
        root: the datasets folder (default ``$MINARI_DATASETS_PATH``, else
            ``~/.minari/datasets``).

    Returns:
        ``(episodes, meta)``. Each episode has batch size ``[T]``: ``observation [T, D]``
        float32 (Dict/Tuple spaces flattened, sorted keys; the order is
        ``meta['obs_keys']``) and ``next/observation`` = the next row, ``pixels``
        ``[T, C, H, W]`` uint8 for an image leaf, ``action [T, A]`` (float32, or int64
        one-hot for Discrete), ``next/reward [T, 1]`` float32, ``next/terminated``,
        ``next/truncated``, ``next/done`` and ``success`` / ``next/success`` bool ``[T, 1]``
        (from ``infos/success`` or ``infos/is_success`` when present, else False), and an
        empty ``subtask_signals [T, 0]``. ``meta`` holds ``env_args`` (from the env spec),
        ``dataset_id``, ``obs_keys``, ``action_space``, ``episodes`` (ids) and the robozoo
        name lists (empty).

    Raises:
        DatasetError: the dataset is not on disk (listing those that are), or the file is
            unreadable, empty, or inconsistent (lengths, dims, NaN/inf).
    """
    path = _resolve(dataset, root)
    meta_json = _metadata(path.parent)
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"{path}: not a readable HDF5 file ({e}). Fix: the file is truncated or corrupt; "
                           "re-create the dataset") from e
    with f:
        names = sorted((k for k in f.keys() if k.startswith("episode_")), key=_natural)
        if not names:
            raise DatasetError(f"{path}, key 'episode_*': empty dataset (zero episodes). Fix: collect episodes before "
                               "creating the dataset")
        episodes, obs_keys = [], None
        for name in names:
            ep, obs_keys = _read_episode(_Episode(path, name, f[name]), meta_json)
            episodes.append(ep)
    _check_consistent(path, names, episodes)
    spec = meta_json.get("env_spec") or {}
    meta = {
        "env_args": {"env_name": spec.get("id", ""), "type": "gymnasium", "env_kwargs": spec.get("kwargs", {})},
        "language": "", "subtask_names": [], "object_names": [], "arm_names": [],
        "dataset_id": meta_json.get("dataset_id", str(dataset)), "obs_keys": obs_keys,
        "action_space": meta_json.get("action_space"), "episodes": [int(n[8:]) for n in names], "format": "minari",
    }
    return episodes, meta


def _read_episode(ep: _Episode, meta: dict) -> tuple[TensorDict, list[str]]:
    T = ep.T
    ep.get("rewards", T)  # checked first: a bad length is then named by its own key
    low, images, keys = [], [], []
    for name, ds, space in _leaves(ep.get("observations", None), meta.get("observation_space")):
        key = f"observations/{name}" if name != "observations" else "observations"
        if _is_image(space) and meta.get("jpeg_encoding", True):
            images.append((key, _decode_jpeg(ep, ds, key, T + 1)))
        elif ds.dtype == np.uint8 and ds.ndim >= 4:
            images.append((key, ep.array(ds, key, T + 1)))
        else:
            low.append(ep.array(ds, key, T + 1).reshape(T + 1, -1).astype(np.float32))
            keys.append(name)
    if len(images) > 1:
        raise ep.err(f"{len(images)} image observations {[k for k, _ in images]}; robozoo's pixels holds one",
                     images[1][0], "read this dataset with minari.load_dataset")
    obs = np.concatenate(low, axis=1) if low else np.zeros((T + 1, 0), np.float32)
    td = {"observation": obs[:-1], "next": {"observation": obs[1:]}}
    if images:
        img = images[0][1]
        img = img[:, None] if img.ndim == 3 else img.transpose(0, 3, 1, 2)
        td["pixels"], td["next"]["pixels"] = img[:-1], img[1:]
    td["action"] = _action(ep, meta.get("action_space"))
    term = ep.get("terminations", T).reshape(T, 1).astype(bool)
    trunc = ep.get("truncations", T).reshape(T, 1).astype(bool)
    td["next"].update(reward=ep.get("rewards", T).reshape(T, 1).astype(np.float32), terminated=term,
                      truncated=trunc, done=term | trunc)
    succ = np.zeros((T + 1, 1), bool)
    infos = ep.g.get("infos")
    for k in ("success", "is_success"):
        if isinstance(infos, h5py.Group) and isinstance(infos.get(k), h5py.Dataset):
            rows = infos[k].shape[0] if infos[k].ndim else 0
            arr = ep.array(infos[k], f"infos/{k}", T + 1 if rows == T + 1 else T).reshape(rows, -1)[:, :1].astype(bool)
            succ = arr if rows == T + 1 else np.concatenate([np.zeros((1, 1), bool), arr])
            break
    td["success"], td["next"]["success"] = succ[:-1], succ[1:]
    td["subtask_signals"] = np.zeros((T, 0), bool)
    return TensorDict(_to_torch(td), batch_size=[T]), keys


def _action(ep: _Episode, space: dict | None) -> np.ndarray:
    T = ep.T
    node = ep.get("actions", None)
    if not isinstance(node, h5py.Dataset):
        raise ep.err("Dict/Tuple action spaces are not supported", "actions", "flatten the actions into a Box")
    a = ep.array(node, "actions", T)
    if space and space.get("type") == "Discrete":
        n, start = int(space["n"]), int(space.get("start", 0))
        idx = a.reshape(T).astype(np.int64) - start
        if idx.min() < 0 or idx.max() >= n:
            raise ep.err(f"discrete actions outside [{start}, {start + n})", "actions", "check the action space")
        return np.eye(n, dtype=np.int64)[idx]
    return a.reshape(T, -1).astype(np.float32)


def _decode_jpeg(ep: _Episode, ds: h5py.Dataset, key: str, rows: int) -> np.ndarray:
    from PIL import Image

    raw = ep.array(ds, key, rows)
    try:
        return np.stack([np.asarray(Image.open(io.BytesIO(np.asarray(b, np.uint8).tobytes())), np.uint8) for b in raw])
    except OSError as e:
        raise ep.err(f"cannot decode the JPEG frames ({e})", key, "re-create the dataset") from e


def _to_torch(tree: dict) -> dict:
    return {k: _to_torch(v) if isinstance(v, dict) else torch.from_numpy(np.ascontiguousarray(v)) for k, v in tree.items()}
