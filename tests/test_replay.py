"""Tests of robozoo.replay: HDF5 round trips, robomimic files, validation, transitions, buffers, minari."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from robozoo.replay import (
    DatasetError,
    episodes_to_transitions,
    load_demo_buffer,
    make_offline_buffer,
    read_demos,
    read_minari,
    write_demos,
)
from robozoo.replay import hdf5 as hdf5_mod

META = {
    "env_args": {"env_name": "zoo:test", "type": "robozoo", "env_kwargs": {"n": 2}},
    "language": "put the cube in the bin",
    "subtask_names": ["grasp", "lift"],
    "object_names": ["cube", "bin", "lid"],
    "arm_names": ["left", "right"],
}


def make_episode(T: int, seed: int, *, D: int = 6, arms: int = 2, pixels: bool = True, terminal: bool = True) -> TensorDict:
    """A synthetic episode in the in-memory format: root = state s_t, next = s_{t+1}."""
    g = torch.Generator().manual_seed(seed)
    seq = {
        "observation": torch.randn(T + 1, D, generator=g),
        "eef_pose": torch.randn(T + 1, arms, 4, 4, generator=g),
        "object_poses": torch.randn(T + 1, 3, 4, 4, generator=g),
        "gripper": torch.rand(T + 1, arms, 2, generator=g),
        "subtask_signals": torch.rand(T + 1, 2, generator=g) > 0.5,
        "state": torch.randn(T + 1, 9, generator=g, dtype=torch.float64),
        "success": torch.rand(T + 1, 1, generator=g) > 0.5,
    }
    if pixels:
        seq["pixels"] = torch.randint(0, 256, (T + 1, 3, 8, 10), generator=g, dtype=torch.uint8)
    last = torch.zeros(T, 1, dtype=torch.bool)
    last[-1] = True
    td = TensorDict({k: v[:-1] for k, v in seq.items()}, batch_size=[T])
    td["action"] = torch.randn(T, 4 * arms, generator=g)
    for flag in ("done", "terminated", "truncated"):
        td[flag] = torch.zeros(T, 1, dtype=torch.bool)
    nxt = TensorDict({k: v[1:] for k, v in seq.items()}, batch_size=[T])
    nxt["reward"] = torch.randn(T, 1, generator=g)
    nxt["done"] = last.clone()
    nxt["terminated"] = last.clone() if terminal else torch.zeros_like(last)
    nxt["truncated"] = torch.zeros_like(last) if terminal else last.clone()
    nxt["step_count"] = torch.arange(1, T + 1).unsqueeze(-1)
    td["next"] = nxt
    return td


def assert_same(a: TensorDict, b: TensorDict) -> None:
    ka, kb = set(a.keys(True, True)), set(b.keys(True, True))
    assert ka == kb, f"keys differ: only written {ka - kb}, only read {kb - ka}"
    assert a.batch_size == b.batch_size, f"batch sizes {a.batch_size} vs {b.batch_size}"
    for k in ka:
        x, y = a.get(k), b.get(k)
        assert x.dtype == y.dtype, f"{k}: dtype {x.dtype} vs {y.dtype}"
        assert torch.equal(x, y), f"{k}: values differ"


# ----------------------------------------------------------------------------- round trip


@pytest.mark.parametrize("compress", [False, True])
def test_round_trip_is_bit_exact(tmp_path, compress):
    episodes = [make_episode(7, 0), make_episode(4, 1, terminal=False), make_episode(1, 2)]
    out = write_demos(tmp_path / "demos.hdf5", episodes, META, compress=compress)
    assert out == tmp_path / "demos.hdf5"
    back, meta = read_demos(out)
    assert len(back) == len(episodes)
    for a, b in zip(episodes, back):
        assert_same(a, b)
    for k, v in META.items():
        assert meta[k] == v, f"meta[{k!r}]: {meta[k]!r} != {v!r}"
    assert meta["obs_keys"] == ["observation"] and meta["demos"] == ["demo_0", "demo_1", "demo_2"]
    assert meta["format"] == "robozoo"
    again, meta = read_demos(out, obs_keys=["observation"], demos=["demo_2", "demo_0"])
    assert meta["demos"] == ["demo_2", "demo_0"]
    assert_same(again[0], episodes[2])


def test_on_disk_layout_is_robomimic_and_mimicgen(tmp_path):
    episodes = [make_episode(5, 0), make_episode(3, 1)]
    path = write_demos(tmp_path / "d.hdf5", episodes, META)
    with h5py.File(path, "r") as f:
        data = f["data"]
        assert json.loads(data.attrs["env_args"]) == META["env_args"]
        assert int(data.attrs["total"]) == 8
        d = data["demo_0"]
        assert int(d.attrs["num_samples"]) == 5 and d.attrs["language"] == META["language"]
        assert d["obs/observation"].shape == (5, 6) and d["next_obs/observation"].shape == (5, 6)
        assert d["obs/pixels"].shape == (5, 8, 10, 3) and d["obs/pixels"].dtype == np.uint8
        np.testing.assert_array_equal(d["obs/pixels"][()], episodes[0]["pixels"].permute(0, 2, 3, 1).numpy())
        assert d["actions"].shape == (5, 8) and d["rewards"].shape == (5,) and d["states"].dtype == np.float64
        assert d["dones"].dtype == np.uint8 and d["dones"][()].tolist() == [0, 0, 0, 0, 1]
        dg = d["datagen_info"]
        arms = META["arm_names"]  # two arms: one dataset per arm (Isaac Lab Mimic's layout, issue 15)
        assert sorted(dg["eef_pose"].keys()) == sorted(arms) and dg[f"eef_pose/{arms[1]}"].shape == (5, 4, 4)
        np.testing.assert_array_equal(dg[f"eef_pose/{arms[1]}"][()], episodes[0]["eef_pose"][:, 1].numpy())
        # no commanded pose in the episode: none is made up (the achieved pose is not MimicGen's target)
        assert "target_pose" not in dg
        assert sorted(dg["object_poses"].keys()) == ["bin", "cube", "lid"]
        np.testing.assert_array_equal(dg["object_poses/bin"][()], episodes[0]["object_poses"][:, 1].numpy())
        assert dg["subtask_term_signals/grasp"].dtype.kind == "i"
        # robosuite convention with grippers: the last action dim of each arm's block
        for j, arm in enumerate(arms):
            np.testing.assert_array_equal(dg[f"gripper_action/{arm}"][()], episodes[0]["action"][:, [3 + 4 * j]].numpy())


def test_gripper_action_dims_and_one_arm(tmp_path):
    ep = make_episode(4, 0, arms=1)
    meta = {**META, "arm_names": ["arm"], "gripper_action_dims": [0, 2]}
    with h5py.File(write_demos(tmp_path / "a.hdf5", [ep], meta), "r") as f:
        assert f["data/demo_0/datagen_info/eef_pose"].shape == (4, 4, 4)
        np.testing.assert_array_equal(f["data/demo_0/datagen_info/gripper_action"][()], ep["action"][:, [0, 2]].numpy())
    assert_same(ep, read_demos(tmp_path / "a.hdf5")[0][0])
    no_gripper = ep.exclude("gripper", ("next", "gripper"))
    with h5py.File(write_demos(tmp_path / "b.hdf5", [no_gripper], {**META, "arm_names": ["arm"]}), "r") as f:
        assert f["data/demo_0/datagen_info/gripper_action"].shape == (4, 0)


# ----------------------------------------------------------------------------- plain robomimic files


def write_robomimic(path: Path, *, lengths=(5, 3), next_obs=True, dones_last=True, image=True, datagen=True) -> dict:
    """A robomimic/MimicGen-layout file written with plain h5py (no robozoo attributes)."""
    rng = np.random.default_rng(0)
    raw = {}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1, "env_kwargs": {"robots": ["Panda"]}})
        data.attrs["total"] = sum(lengths)
        for i, T in enumerate(lengths):
            d = data.create_group(f"demo_{i}")
            d.attrs["num_samples"] = T
            obs = {"robot0_eef_pos": rng.normal(size=(T + 1, 3)), "object": rng.normal(size=(T + 1, 4)),
                   "robot0_gripper_qpos": rng.normal(size=(T + 1, 2))}
            if image:
                obs["agentview_image"] = rng.integers(0, 256, size=(T + 1, 6, 5, 3), dtype=np.uint8)
            for k, v in obs.items():
                d.create_dataset(f"obs/{k}", data=v[:-1])
                if next_obs:
                    d.create_dataset(f"next_obs/{k}", data=v[1:])
            d.create_dataset("actions", data=rng.normal(size=(T, 7)))
            d.create_dataset("rewards", data=rng.normal(size=T))
            dones = np.zeros(T, np.int64)
            dones[-1] = int(dones_last)
            d.create_dataset("dones", data=dones)
            d.create_dataset("states", data=rng.normal(size=(T, 11)))
            if datagen:
                d.create_dataset("datagen_info/eef_pose", data=rng.normal(size=(T, 4, 4)))
                d.create_dataset("datagen_info/object_poses/cube", data=rng.normal(size=(T, 4, 4)))
                d.create_dataset("datagen_info/subtask_term_signals/grasp", data=(np.arange(T) > 1).astype(np.int64))
            raw[f"demo_{i}"] = obs
        f.create_dataset("mask/train", data=np.array([b"demo_1"]))
    return raw


def test_plain_robomimic_file_with_next_obs(tmp_path):
    path = tmp_path / "lift.hdf5"
    raw = write_robomimic(path)
    eps, meta = read_demos(path)
    assert meta["format"] == "robomimic" and meta["env_args"]["env_name"] == "Lift"
    assert meta["obs_keys"] == ["object", "robot0_eef_pos", "robot0_gripper_qpos"]  # sorted, image excluded
    assert meta["image_key"] == "agentview_image" and meta["object_names"] == ["cube"]
    assert meta["subtask_names"] == ["grasp"] and meta["arm_names"] == ["robot0"]
    ep, obs = eps[0], raw["demo_0"]
    want = np.concatenate([obs["object"], obs["robot0_eef_pos"], obs["robot0_gripper_qpos"]], 1).astype(np.float32)
    assert ep["observation"].dtype == torch.float32 and ep["observation"].shape == (5, 9)
    np.testing.assert_array_equal(ep["observation"].numpy(), want[:-1])
    np.testing.assert_array_equal(ep["next", "observation"].numpy(), want[1:])
    np.testing.assert_array_equal(ep["pixels"].numpy(), obs["agentview_image"][:-1].transpose(0, 3, 1, 2))
    assert ep["next", "terminated"].squeeze(-1).tolist() == [False] * 4 + [True]
    assert not ep["next", "truncated"].any() and not ep["next", "success"].any()
    assert torch.equal(ep["next", "done"], ep["next", "terminated"])
    assert ep["eef_pose"].shape == (5, 1, 4, 4) and ep["object_poses"].shape == (5, 1, 4, 4)
    assert ep["subtask_signals"].shape == (5, 1) and ep["subtask_signals"].dtype == torch.bool
    assert ep["state"].dtype == torch.float64 and ep["action"].dtype == torch.float32
    # chosen obs_keys order, a filter key, no datagen_info
    eps, meta = read_demos(path, obs_keys=["robot0_eef_pos", "object"], filter_key="train")
    assert meta["demos"] == ["demo_1"] and meta["obs_keys"] == ["robot0_eef_pos", "object"]
    assert eps[0]["observation"].shape == (3, 7) and "pixels" not in eps[0].keys()
    write_robomimic(tmp_path / "plain.hdf5", datagen=False, image=False)
    ep = read_demos(tmp_path / "plain.hdf5")[0][0]
    assert "eef_pose" not in ep.keys() and ep["subtask_signals"].shape == (5, 0)


def test_plain_robomimic_file_without_next_obs(tmp_path):
    raw = write_robomimic(tmp_path / "term.hdf5", next_obs=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # terminal demos: nothing dropped, so no warning
        eps, _ = read_demos(tmp_path / "term.hdf5", obs_keys=["object", "agentview_image"])
    assert [ep.batch_size[0] for ep in eps] == [5, 3]
    o = raw["demo_0"]["object"].astype(np.float32)
    np.testing.assert_array_equal(eps[0]["next", "observation"][:-1].numpy(), o[1:-1])
    np.testing.assert_array_equal(eps[0]["next", "observation"][-1].numpy(), o[-2])  # repeat, masked by terminated
    assert eps[0]["next", "pixels"].shape == (5, 3, 6, 5)

    raw = write_robomimic(tmp_path / "open.hdf5", next_obs=False, dones_last=False)
    with pytest.warns(UserWarning, match=r"dropped 2 transition\(s\).*no next_obs"):
        eps, _ = read_demos(tmp_path / "open.hdf5", obs_keys=["object"])
    assert [ep.batch_size[0] for ep in eps] == [4, 2]
    o = raw["demo_1"]["object"].astype(np.float32)
    np.testing.assert_array_equal(eps[1]["next", "observation"].numpy(), o[1:3])
    assert eps[1]["state"].shape == (2, 11) and eps[1]["eef_pose"].shape == (2, 1, 4, 4)


# ----------------------------------------------------------------------------- validation


def _good(tmp_path: Path) -> Path:
    write_robomimic(tmp_path / "f.hdf5", image=False)
    return tmp_path / "f.hdf5"


def _edit(fn):
    def make(tmp_path: Path) -> Path:
        path = _good(tmp_path)
        with h5py.File(path, "a") as f:
            fn(f)
        return path
    return make


def _replace(name, value):
    def fn(f):
        del f[name]
        f.create_dataset(name, data=value)
    return fn


def _truncated(tmp_path):
    path = _good(tmp_path)
    b = path.read_bytes()
    path.write_bytes(b[: len(b) // 2])
    return path


def _no_data(tmp_path):
    with h5py.File(tmp_path / "f.hdf5", "w") as f:
        f.create_group("stuff")
    return tmp_path / "f.hdf5"


def _empty(tmp_path):
    with h5py.File(tmp_path / "f.hdf5", "w") as f:
        f.create_group("data")
    return tmp_path / "f.hdf5"


def _not_hdf5(tmp_path):
    (tmp_path / "f.hdf5").write_text("this is not an HDF5 file")
    return tmp_path / "f.hdf5"


def _nan(f):
    a = f["data/demo_1/actions"][()]
    a[2, 3] = np.nan
    _replace("data/demo_1/actions", a)(f)


def _zero_length(f):
    d = f["data/demo_1"]
    for k in list(d.keys()):
        del d[k]
    d.attrs["num_samples"] = 0
    d.create_dataset("actions", data=np.zeros((0, 7)))


VALIDATION = {
    # case: (make broken file, demo named, key named, words in the message, read kwargs)
    "missing file": (lambda p: p / "nope.hdf5", None, None, "file not found", {}),
    "not hdf5": (_not_hdf5, None, None, "not a readable HDF5 file", {}),
    "truncated": (_truncated, None, None, "truncated", {}),
    "no data group": (_no_data, None, "data", "no 'data' group", {}),
    "zero demos": (_empty, None, "data", "zero demos", {}),
    "zero-length demo": (_edit(_zero_length), "demo_1", "actions", "zero-length demo", {}),
    "missing actions": (_edit(lambda f: f.__delitem__("data/demo_1/actions")), "demo_1", "actions", "missing required", {}),
    "missing obs": (_edit(lambda f: f.__delitem__("data/demo_0/obs")), "demo_0", "obs", "missing required", {}),
    "length mismatch": (_edit(_replace("data/demo_1/rewards", np.zeros(2))), "demo_1", "rewards", "length mismatch", {}),
    "obs length mismatch": (_edit(_replace("data/demo_0/next_obs/object", np.zeros((4, 4)))), "demo_0",
                            "next_obs/object", "length mismatch", {}),
    "obs dim mismatch": (_edit(_replace("data/demo_1/obs/object", np.zeros((3, 5)))), "demo_1", "observation",
                         "dim mismatch between demos", {}),
    "nan": (_edit(_nan), "demo_1", "actions", "NaN/inf", {}),
    "inf in datagen_info": (_edit(_replace("data/demo_0/datagen_info/eef_pose", np.full((5, 4, 4), np.inf))), "demo_0",
                            "datagen_info/eef_pose", "NaN/inf", {}),
    "bad env_args json": (_edit(lambda f: f["data"].attrs.__setitem__("env_args", "{not json")), None, "env_args",
                          "not valid JSON", {}),
    "unknown demo": (_good, "demo_9", "data", "not in the file", {"demos": ["demo_9"]}),
    "unknown filter key": (_good, None, "mask/valid", "filter key not found", {"filter_key": "valid"}),
    "unknown obs key": (_good, "demo_0", "obs/joint_pos", "obs key not found", {"obs_keys": ["joint_pos"]}),
}


@pytest.mark.parametrize("case", list(VALIDATION))
def test_validation_raises_dataset_error_naming_file_demo_key(tmp_path, case):
    make, demo, key, words, kwargs = VALIDATION[case]
    path = make(tmp_path)
    with pytest.raises(DatasetError) as info:
        read_demos(path, **kwargs)
    msg = str(info.value)
    assert isinstance(info.value, ValueError)
    assert str(path) in msg, f"file not named: {msg}"
    assert words in msg, f"{words!r} not in: {msg}"
    assert "Fix:" in msg, f"no fix in: {msg}"
    if demo:
        assert f"demo '{demo}'" in msg, f"demo not named: {msg}"
    if key:
        assert key in msg, f"key {key!r} not named: {msg}"


def test_writer_rejects_bad_episodes_before_writing(tmp_path):
    bad = make_episode(3, 0)
    bad["observation"][1, 0] = float("nan")
    with pytest.raises(DatasetError, match=r"episode 0 has NaN/inf at 'observation'"):
        write_demos(tmp_path / "x.hdf5", [bad], META)
    with pytest.raises(DatasetError, match="dim mismatch between demos"):
        write_demos(tmp_path / "x.hdf5", [make_episode(3, 0), make_episode(3, 1, D=4)], META)
    with pytest.raises(DatasetError, match="lacks required key 'next/reward'"):
        write_demos(tmp_path / "x.hdf5", [make_episode(3, 0).exclude(("next", "reward"))], META)
    with pytest.raises(DatasetError, match="names"):
        write_demos(tmp_path / "x.hdf5", [make_episode(3, 0)], {**META, "object_names": ["cube"]})
    assert list(tmp_path.iterdir()) == [], "a failed write left files behind"


def test_write_is_atomic(tmp_path, monkeypatch):
    path = write_demos(tmp_path / "demos.hdf5", [make_episode(4, 0)], META)
    before = path.read_bytes()
    real = hdf5_mod._write_demo
    calls = []

    def crash_on_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("simulated crash mid-write")
        return real(*args, **kwargs)

    monkeypatch.setattr(hdf5_mod, "_write_demo", crash_on_second)
    with pytest.raises(RuntimeError, match="simulated crash"):
        write_demos(path, [make_episode(5, 1), make_episode(5, 2)], META)
    assert path.read_bytes() == before, "the existing file was changed by a failed write"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos.hdf5"], "temporary file left behind"
    assert_same(read_demos(path)[0][0], make_episode(4, 0))


# ----------------------------------------------------------------------------- transitions and buffers


def test_transitions_take_next_obs_from_each_episode():
    eps = [make_episode(4, 0, pixels=False), make_episode(3, 1, pixels=False)]
    tr = episodes_to_transitions(eps)
    assert tr.batch_size == (7,)
    assert tr["is_demo"].shape == (7, 1) and tr["is_demo"].all()
    assert tr["episode"].tolist() == [0, 0, 0, 0, 1, 1, 1] and tr["episode"].dtype == torch.int64
    # the boundary: transition 3 is episode 0's last step
    assert torch.equal(tr["next", "observation"][3], eps[0]["next", "observation"][-1])
    assert not torch.equal(tr["next", "observation"][3], eps[1]["observation"][0])
    assert torch.equal(tr["observation"][4], eps[1]["observation"][0])
    assert tr["next", "terminated"][3].item() and tr["next", "done"][6].item()
    keys = {k if isinstance(k, str) else "/".join(k) for k in tr.keys(True, True)}
    assert keys == {"observation", "action", "next/observation", "next/reward", "next/done", "next/terminated",
                    "next/truncated", "next/success", "is_demo", "episode"}
    assert "pixels" in episodes_to_transitions([make_episode(2, 0)]).keys()
    with pytest.raises(ValueError, match="episode 1 lacks key"):
        episodes_to_transitions([eps[0], eps[1].exclude(("next", "success"))])


def test_offline_buffer_from_path_episodes_and_transitions(tmp_path):
    eps = [make_episode(6, 0), make_episode(5, 1)]
    path = write_demos(tmp_path / "d.hdf5", eps, META)
    for source in (path, str(path), eps, episodes_to_transitions(eps)):
        rb = make_offline_buffer(source, batch_size=16)
        assert len(rb) == 11
        b = rb.sample()
        assert b.batch_size == (16,)
        assert b["observation"].shape == (16, 6) and b["action"].shape == (16, 8)
        assert b["next", "observation"].shape == (16, 6) and b["next", "reward"].shape == (16, 1)
        assert b["next", "terminated"].dtype == torch.bool and b["is_demo"].all()
        assert b["pixels"].shape == (16, 3, 8, 10)
    with pytest.raises(RuntimeError):
        rb.extend(episodes_to_transitions(eps))  # the offline buffer is fixed
    rb = load_demo_buffer(path, batch_size=4, keys=["observation", ("next", "reward"), "is_demo"])
    assert set(rb.sample().keys(True, True)) == {"observation", ("next", "reward"), "is_demo"}
    rb = make_offline_buffer(episodes_to_transitions(eps), batch_size=3, keys=["action"])
    assert list(rb.sample().keys()) == ["action"]


# ----------------------------------------------------------------------------- minari


def test_minari_round_trip(tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    gym = pytest.importorskip("gymnasium")
    from minari.data_collector import EpisodeBuffer

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    env = gym.make("CartPole-v1", max_episode_steps=12)
    buffers = []
    for seed in range(3):
        o, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        obs, acts, rews, terms, truncs = [o], [], [], [], []
        while True:
            a = env.action_space.sample()
            o, r, te, tr, _ = env.step(a)
            obs.append(o), acts.append(a), rews.append(r), terms.append(te), truncs.append(tr)
            if te or tr:
                break
        succ = np.zeros(len(obs), bool)
        succ[-1] = truncs[-1]
        buffers.append(EpisodeBuffer(id=seed, observations=np.stack(obs), actions=np.array(acts), rewards=rews,
                                     terminations=terms, truncations=truncs, infos={"success": succ}))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # minari.DataCollector needs jax (minari[create]); create_dataset_from_buffers is its jax-free path
        minari.create_dataset_from_buffers("robozoo/test-v0", buffers, env=env, algorithm_name="random")
    eps, meta = read_minari("robozoo/test-v0")
    ref = list(minari.load_dataset("robozoo/test-v0").iterate_episodes())
    assert len(eps) == len(ref) == 3 and meta["env_args"]["env_name"] == "CartPole-v1"
    for ep, r in zip(eps, ref):
        T = len(r.rewards)
        assert ep.batch_size == (T,)
        np.testing.assert_array_equal(ep["observation"].numpy(), r.observations[:-1])
        np.testing.assert_array_equal(ep["next", "observation"].numpy(), r.observations[1:])
        assert ep["action"].dtype == torch.int64 and ep["action"].sum(-1).eq(1).all()
        np.testing.assert_array_equal(ep["action"].argmax(-1).numpy(), r.actions)
        np.testing.assert_array_equal(ep["next", "reward"].squeeze(-1).numpy(), r.rewards.astype(np.float32))
        np.testing.assert_array_equal(ep["next", "terminated"].squeeze(-1).numpy(), r.terminations)
        np.testing.assert_array_equal(ep["next", "truncated"].squeeze(-1).numpy(), r.truncations)
        np.testing.assert_array_equal(ep["next", "success"].squeeze(-1).numpy(), r.infos["success"][1:])
    # same data through a direct path, and into transitions
    assert_same(read_minari(tmp_path / "robozoo" / "test-v0")[0][1], eps[1])
    assert_same(read_minari(tmp_path / "robozoo" / "test-v0" / "data" / "main_data.hdf5")[0][2], eps[2])
    assert episodes_to_transitions(eps).batch_size == (sum(len(r.rewards) for r in ref),)
    with pytest.raises(DatasetError, match=r"not found.*robozoo/test-v0"):
        read_minari("robozoo/missing-v0")


def test_minari_dict_observations(tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    gym = pytest.importorskip("gymnasium")
    from minari.data_collector import EpisodeBuffer

    space = gym.spaces.Dict({"goal": gym.spaces.Box(-1, 1, (2,)), "arm": gym.spaces.Box(-1, 1, (3,)),
                             "camera": gym.spaces.Box(0, 255, (32, 32, 3), np.uint8)})  # minari stores it as JPEG
    act = gym.spaces.Box(-1, 1, (2,))
    rng = np.random.default_rng(0)
    T = 5
    camera = np.zeros((T + 1, 32, 32, 3), np.uint8)
    camera[:, :16] = 200  # flat colours survive JPEG exactly
    obs = {"goal": rng.uniform(-1, 1, (T + 1, 2)).astype(np.float32), "arm": rng.uniform(-1, 1, (T + 1, 3)).astype(np.float32),
           "camera": camera}
    buf = EpisodeBuffer(id=0, observations=obs, actions=rng.uniform(-1, 1, (T, 2)).astype(np.float32),
                        rewards=list(rng.normal(size=T)), terminations=[False] * (T - 1) + [True], truncations=[False] * T)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "elsewhere"))  # `root=` wins over the env var
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers("robozoo/dict-v0", [buf], observation_space=space, action_space=act,
                                           algorithm_name="random")
    (tmp_path / "elsewhere").rename(tmp_path / "root")
    eps, meta = read_minari("robozoo/dict-v0", root=tmp_path / "root")
    assert meta["obs_keys"] == ["arm", "goal"]
    want = np.concatenate([obs["arm"], obs["goal"]], 1)
    np.testing.assert_array_equal(eps[0]["observation"].numpy(), want[:-1])
    np.testing.assert_array_equal(eps[0]["next", "observation"].numpy(), want[1:])
    assert eps[0]["action"].dtype == torch.float32 and eps[0]["next", "terminated"][-1].item()
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "root"))
    ref = next(minari.load_dataset("robozoo/dict-v0").iterate_episodes())
    np.testing.assert_array_equal(eps[0]["pixels"].numpy(), ref.observations["camera"][:-1].transpose(0, 3, 1, 2))
    np.testing.assert_array_equal(eps[0]["next", "pixels"].numpy(), ref.observations["camera"][1:].transpose(0, 3, 1, 2))
    # a broken copy: rewards one row short
    with h5py.File(tmp_path / "root" / "robozoo" / "dict-v0" / "data" / "main_data.hdf5", "a") as f:
        r = f["episode_0/rewards"][()]
        del f["episode_0/rewards"]
        f.create_dataset("episode_0/rewards", data=r[:-1])
    with pytest.raises(DatasetError, match=r"main_data.hdf5, episode 'episode_0', key 'rewards': length mismatch"):
        read_minari("robozoo/dict-v0")


# ----------------------------------------------------------------------------- a real env


def test_real_rollout_round_trips(tmp_path):
    pytest.importorskip("robozoo.envs.zoo_arm")
    from robozoo.envs import make_env

    env = make_env("zoo:reach-2dof")
    env.set_seed(0)
    episodes = [env.rollout(15, break_when_any_done=True) for _ in range(2)]
    path = write_demos(tmp_path / "zoo.hdf5", episodes, env.dataset_meta())
    back, meta = read_demos(path)
    for a, b in zip(episodes, back):
        assert_same(a, b)
    assert meta["env_args"] == json.loads(json.dumps(env.env_args()))
    assert make_offline_buffer(back, batch_size=8).sample()["observation"].shape[0] == 8
