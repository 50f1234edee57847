"""MimicGen end to end on robosuite:Lift (sources -> generate -> files), and the bad inputs it must survive."""

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from robozoo.collectors.mimicgen import SourceError, Subtask, TaskSpec, generate, load_sources, task_spec
from robozoo.replay import read_demos, write_demos

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def lift_sources(tmp_path_factory):
    from robozoo.collectors import make_expert
    from robozoo.collectors.mimicgen import collect_sources
    from robozoo.envs import make_env

    env = make_env("robosuite:Lift", horizon=150)
    env.set_seed(0)
    sources = collect_sources(env, make_expert(env), 2, tail=5)
    path = write_demos(tmp_path_factory.mktemp("src") / "sources.hdf5", sources, env.dataset_meta())
    return path, sources, env


def test_sources_end_soon_after_success_and_carry_the_commanded_pose(lift_sources):
    path, sources, _ = lift_sources
    for ep in sources:
        success = ep["next", "success"].reshape(-1)
        first = int(torch.nonzero(success)[0])
        assert ep.batch_size[0] == first + 1 + 5 and bool(ep["next", "done"][-1])
        # the commanded pose leads the achieved one: not a copy of eef_pose
        assert not torch.allclose(ep["target_pose"], ep["eef_pose"])
    with h5py.File(path) as f:
        assert f["data/demo_0/datagen_info/target_pose"].shape == (sources[0].batch_size[0], 4, 4)


def test_evaluation_can_end_episodes_at_their_first_success(lift_sources):
    """robomimic-style rollouts: a solved Lift episode ends at its first success, not at the horizon (150)."""
    from robozoo.collectors import evaluate, make_expert

    _, _, env = lift_sources
    res = evaluate(env, make_expert(env), 2, stop_on_success=True)
    assert res["success_rate"] == 1.0 and res["length_mean"] < 100 and res["env_steps"] == 2 * res["length_mean"]


def test_generation_survives_a_dead_worker_and_writes_valid_files(lift_sources, tmp_path):
    """One worker process; the first chunk kills it. The chunk runs again, the files are valid."""
    path, _, _ = lift_sources
    stats = generate(path, 2, tmp_path, task_spec("Lift"), env_kwargs={"horizon": 150}, workers=1, chunk_size=2,
                     die_on_chunks=(0,), max_attempts=8)
    assert stats["worker_failures"] == 1 and stats["successes"] == 2 and stats["demos_written"] == 2
    assert json.loads((tmp_path / "stats.json").read_text())["successes"] == 2
    demos, meta = read_demos(tmp_path / "demo.hdf5")
    assert len(demos) == 2 and all(bool(d["next", "success"].any()) for d in demos)
    with h5py.File(tmp_path / "demo.hdf5") as f:
        inds = f["data/demo_0/src_demo_inds"][()]
        assert inds.shape == (2,) and set(inds.tolist()) <= {0, 1}  # one source per subtask (here: the same)
        assert "target_pose" in f["data/demo_0/datagen_info"]
    # a generated demo is itself a source: it loads when its grasp signal rises before its last step, and is
    # refused by name when it does not (a lift the contact check missed; MuJoCo's floats differ across CPUs)
    for name in ("demo_0", "demo_1"):
        with h5py.File(tmp_path / "demo.hdf5") as f:
            grasp = f[f"data/{name}/datagen_info/subtask_term_signals/grasp"][()].astype(bool)
        rises = np.nonzero(grasp & ~np.concatenate([[False], grasp[:-1]]))[0]
        if len(rises) and rises[0] + 1 < len(grasp):
            again, _ = load_sources(tmp_path / "demo.hdf5", task_spec("Lift"), demos=[name])
            assert len(again) == 1 and again[0].ends[0] == rises[0] + 1 < again[0].T
        else:
            with pytest.raises(SourceError, match=f"{name}.*'grasp'"):
                load_sources(tmp_path / "demo.hdf5", task_spec("Lift"), demos=[name])
    assert not (tmp_path / "demo.hdf5.partial").exists()
    _robomimic_reads(tmp_path / "demo.hdf5", num_demos=2)


def _die():
    os._exit(3)


def test_a_chunk_sent_to_a_pool_broken_since_the_last_wait_is_returned_as_lost_not_raised():
    """A worker dies and the loop sends the next chunk before it waits again: the submit must not raise (that
    killed a 1,000-demo run); the chunk comes back as a BrokenProcessPool future, which the loop re-runs."""
    from concurrent.futures.process import BrokenProcessPool

    from robozoo.collectors.mimicgen.datagen import _LocalPool

    pool = _LocalPool(1)
    try:
        with pytest.raises(BrokenProcessPool):
            pool.submit(_die).result(timeout=60)
        late = pool.submit(abs, -1)  # the pool is broken now
        assert isinstance(late.exception(timeout=5), BrokenProcessPool)
        pool.restart()
        assert pool.submit(abs, -2).result(timeout=60) == 2
    finally:
        pool.close()


def _datasets(path):
    out = {}
    with h5py.File(path) as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


def test_an_interrupted_generation_resumes_to_the_files_of_an_uninterrupted_one(lift_sources, tmp_path):
    """Interrupted after its second chunk (the outputs half written), resumed from the chunk log: the same
    demos, attempt counts and failed demos as the run never interrupted; the log is gone at the end."""
    path, _, _ = lift_sources
    kw = dict(env_kwargs={"horizon": 150}, workers=0, chunk_size=1, guarantee=False, seed=3, save_every=1)
    whole = generate(path, 4, tmp_path / "a", task_spec("Lift"), **kw)

    def interrupt(stats):
        if stats["attempts"] == 2:
            raise KeyboardInterrupt  # stands in for the kill: the finished chunks are on disk, nothing else ran

    with pytest.raises(KeyboardInterrupt):
        generate(path, 4, tmp_path / "b", task_spec("Lift"), progress=interrupt, **kw)
    assert sorted(p.name for p in (tmp_path / "b" / ".chunks").glob("chunk_*.pt")) == ["chunk_000000.pt",
                                                                                       "chunk_000001.pt"]
    resumed = generate(path, 4, tmp_path / "b", task_spec("Lift"), resume=True, **kw)
    keys = ("attempts", "successes", "env_steps", "episode_length_mean", "demos_written")
    assert {k: resumed[k] for k in keys} == {k: whole[k] for k in keys} and whole["attempts"] == 4
    for name in ("demo.hdf5", "demo_failed.hdf5"):
        if (tmp_path / "a" / name).exists():
            a, b = _datasets(tmp_path / "a" / name), _datasets(tmp_path / "b" / name)
            assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a), name
    assert not (tmp_path / "b" / ".chunks").exists()
    with pytest.raises(ValueError, match="another generation job"):  # a log made with other options is not mixed in
        with pytest.raises(KeyboardInterrupt):
            generate(path, 4, tmp_path / "c", task_spec("Lift"), progress=interrupt, **kw)
        generate(path, 4, tmp_path / "c", task_spec("Lift"), resume=True, **{**kw, "seed": 4})


def test_ray_backend_reruns_the_chunk_of_a_worker_that_died(lift_sources, tmp_path):
    """The same generation as Ray tasks on a local Ray instance: the crashed task's chunk runs again."""
    ray = pytest.importorskip("ray")
    path, _, _ = lift_sources
    try:
        stats = generate(path, 1, tmp_path, task_spec("Lift"), env_kwargs={"horizon": 150}, workers=1, backend="ray",
                         chunk_size=1, die_on_chunks=(0,), max_attempts=4)
    finally:
        ray.shutdown()
    assert stats["backend"] == "ray" and stats["worker_failures"] >= 1 and stats["successes"] == 1
    demos, _ = read_demos(tmp_path / "demo.hdf5")
    assert len(demos) == 1 and bool(demos[0]["next", "success"].any())


def _robomimic_reads(path, num_demos):
    """robomimic's own reader (``SequenceDataset``, sequences of 10 as BC-RNN trains on) loads the file."""
    obs_utils = pytest.importorskip("robomimic.utils.obs_utils")
    from robomimic.utils.dataset import SequenceDataset

    with h5py.File(path) as f:
        obs_keys = list(f["data/demo_0/obs"].keys())
        total = sum(f[f"data/{k}"].attrs["num_samples"] for k in f["data"].keys())
        assert len(f["data"].keys()) == num_demos
    obs_utils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": obs_keys}})
    ds = SequenceDataset(hdf5_path=str(path), obs_keys=obs_keys, dataset_keys=("actions", "rewards", "dones"),
                         seq_length=10, pad_seq_length=True, load_next_obs=True, hdf5_cache_mode="low_dim",
                         hdf5_use_swmr=True, filter_by_attribute=None)
    assert len(ds) == total  # one sequence per step (padded at the end)
    item = ds[0]
    assert item["actions"].shape == (10, 7) and item["obs"][obs_keys[0]].shape[0] == 10


def test_demo_noise_replays_a_source_with_noise_from_a_new_state(lift_sources):
    from robozoo.collectors.mimicgen import demo_noise_attempt

    path, sources, env = lift_sources
    srcs, _ = load_sources(path, task_spec("Lift"))
    a = demo_noise_attempt(env, srcs[0], env.controller_frames(), np.random.default_rng(0), sigma=0.05)
    T = a.episode.batch_size[0]
    assert T == srcs[0].T
    noise = a.episode["action"][:, :6].double().numpy() - srcs[0].actions[:, :6]
    assert 0.01 < np.abs(noise).mean() < 0.1  # σ = 0.05 on the pose dims (less where clipped)
    np.testing.assert_array_equal(a.episode["action"][:, 6].numpy(), srcs[0].actions[:, 6])  # gripper unchanged


def test_mimicgen_recipe_smoke(tmp_path):
    out = tmp_path / "mg"
    proc = subprocess.run([sys.executable, str(ROOT / "recipes" / "mimicgen.py"), "--smoke", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["attempts"] >= 1 and s["num_sources"] == 2 and 0.0 <= s["generation_rate"] <= 1.0
    assert (out / "sources.hdf5").exists() and (out / "stats.json").exists()


def test_a_recipe_that_runs_out_of_attempts_finishes_its_outputs_then_says_so(lift_sources, tmp_path):
    """--max-attempts below what --generate needs: the run's summary and files are written (what succeeded is
    kept), then it exits non-zero naming the shortfall and the fix."""
    from robozoo.common import parse_config
    from robozoo.recipes import mimicgen

    path, _, _ = lift_sources
    out = tmp_path / "short"
    cfg = parse_config(mimicgen.Config, ["--sources", str(path), "--generate", "3", "--max-attempts", "1", "--workers",
                                         "0", "--horizon", "150", "--out", str(out)])
    with pytest.raises(SystemExit, match=r"generated [01]/3 demos in 1 attempts.*raise max_attempts"):
        mimicgen.main(cfg)
    s = json.loads((out / "summary.json").read_text())
    assert s["attempts"] == 1 and s["demos_written"] == s["successes"] <= 1 and (out / "stats.json").exists()


# ----------------------------------------------------------------------------- bad input (no simulator)
def _episode(T=6, signal=None, target=True):
    eye = torch.eye(4).expand(T, 1, 4, 4).clone()
    sig = torch.zeros(T, 1, dtype=torch.bool) if signal is None else torch.tensor(signal, dtype=torch.bool).reshape(T, 1)
    ep = {"observation": torch.zeros(T, 3), "action": torch.zeros(T, 7), "state": torch.zeros(T, 5, dtype=torch.float64),
          "eef_pose": eye, "object_poses": eye.clone(), "subtask_signals": sig, "gripper": torch.zeros(T, 1, 2),
          "next": {"observation": torch.zeros(T, 3), "reward": torch.zeros(T, 1), "done": torch.zeros(T, 1, dtype=torch.bool)}}
    if target:
        ep["target_pose"] = eye.clone()
    return TensorDict(ep, [T])


META = {"env_args": {"env_name": "Lift"}, "subtask_names": ["grasp"], "object_names": ["cube"], "arm_names": ["robot0_right"]}


def test_a_source_without_datagen_info_names_prepare(tmp_path):
    path = write_demos(tmp_path / "plain.hdf5", [_episode(target=False)], META)
    with pytest.raises(SourceError, match=r"no datagen_info/target_pose.*prepare"):
        load_sources(path, task_spec("Lift"))
    with pytest.raises(SourceError, match="prepare"):  # generate checks before starting any worker
        generate(path, 1, tmp_path / "out", task_spec("Lift"), workers=0)


def test_a_signal_that_never_fires_and_a_missing_object_are_named(tmp_path):
    path = write_demos(tmp_path / "s.hdf5", [_episode(signal=[0, 0, 1, 1, 1, 1]), _episode()], META)
    with pytest.raises(SourceError, match=r"demo_1.*'grasp' of subtask 0 never turns on"):
        load_sources(path, task_spec("Lift"))
    with pytest.raises(ValueError, match=r"object 'mug'.*\['cube'\]"):
        load_sources(path, TaskSpec("robosuite:Lift", (Subtask("mug", "grasp"), Subtask("cube"))))


def test_prepare_adds_the_datagen_info_a_foreign_file_lacks(lift_sources, tmp_path):
    """A file without target_pose (and without poses or signals): prepare replays its states and adds them."""
    from robozoo.collectors.mimicgen import prepare

    _, sources, env = lift_sources
    bare = [ep.exclude("target_pose", "eef_pose", "object_poses", "subtask_signals") for ep in sources[:1]]
    path = write_demos(tmp_path / "foreign.hdf5", bare, env.dataset_meta())
    with pytest.raises(SourceError, match="prepare"):
        load_sources(path, task_spec("Lift"))
    prepare(path, env=env)
    (src,), _ = load_sources(path, task_spec("Lift"))
    np.testing.assert_allclose(src.target_pose, sources[0]["target_pose"].double().numpy(), atol=1e-5)
    np.testing.assert_allclose(src.object_poses, sources[0]["object_poses"].double().numpy(), atol=1e-5)


def test_a_killed_generator_leaves_no_worker_running(tmp_path):
    """SIGKILL the process that owns the local pool mid-chunk: its worker exits within seconds
    instead of generating on for nothing (it used to: orphans at full CPU 40 minutes later)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    script.write_text("import os, time\n"
                      "from robozoo.collectors.mimicgen.datagen import _LocalPool\n"
                      "if __name__ == '__main__':\n"
                      "    pool = _LocalPool(1)\n"
                      "    print(pool.submit(os.getpid).result(), flush=True)\n"
                      "    pool.submit(time.sleep, 600)\n"
                      "    time.sleep(600)\n")
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    worker = int(parent.stdout.readline())
    time.sleep(0.5)  # the sleep task is in the worker
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        os.kill(worker, signal.SIGKILL)
        raise AssertionError(f"worker {worker} still running 15 s after its parent was killed")


def test_a_chunk_that_kills_every_worker_runs_in_the_generating_process_instead_of_looping(lift_sources, tmp_path,
                                                                                            monkeypatch):
    """Chunk 0 kills each worker that runs it: after MAX_CHUNK_RERUNS new workers (0 here, for time) it runs in
    the generating process, and the run ends with the counts of a run without the fault (it once looped)."""
    from robozoo.collectors.mimicgen import datagen

    monkeypatch.setattr(datagen, "MAX_CHUNK_RERUNS", 0)
    path, _, _ = lift_sources
    kw = dict(env_kwargs={"horizon": 150}, chunk_size=1, guarantee=False, seed=5)
    with pytest.warns(UserWarning, match=r"a worker died .*exit codes"):
        stats = generate(path, 2, tmp_path / "crash", task_spec("Lift"), workers=1, crash_chunks=(0,), **kw)
    assert stats["worker_failures"] == 1 and stats["attempts"] == 2
    clean = generate(path, 2, tmp_path / "clean", task_spec("Lift"), workers=0, **kw)
    assert (stats["successes"], stats["env_steps"]) == (clean["successes"], clean["env_steps"])


def test_resuming_a_run_that_recorded_its_sources_reads_them_back_instead_of_recording_over(lift_sources, tmp_path):
    import shutil

    from robozoo.collectors.mimicgen import sources_file

    path, _, _ = lift_sources
    shutil.copy(path, tmp_path / "sources.hdf5")
    before = (tmp_path / "sources.hdf5").read_bytes()
    assert sources_file("2", task_spec("Lift"), tmp_path, horizon=150, resume=True) == tmp_path / "sources.hdf5"
    assert (tmp_path / "sources.hdf5").read_bytes() == before
    with pytest.raises(ValueError, match=r"holds 2 sources, not --sources 5; resume with --sources"):
        sources_file("5", task_spec("Lift"), tmp_path, horizon=150, resume=True)
