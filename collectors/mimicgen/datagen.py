"""Generation runs: source demos in, ``demo.hdf5`` / ``demo_failed.hdf5`` / ``stats.json`` out.

Attempts run in chunks on worker processes (``workers``; 0 runs them in this process), or on
Ray (``backend="ray"``: ``ray.init(num_cpus=workers)`` locally, or an existing cluster with
``ray_address``). Each worker builds its own env and reads the sources once. A chunk's
attempts are seeded by ``(seed, chunk)``, so a run's data does not depend on which worker
ran what, and a chunk lost with a dead worker is simply run again (and counted in
``stats["worker_failures"]``, with the dead workers' exit codes in ``stats["last_worker_failure"]``); one
lost more than ``MAX_CHUNK_RERUNS`` times runs in the generating process, where it finishes or raises. Results are written atomically every ``save_every``
successes and at the end, so an interrupted run leaves valid files.

Order and resume. Finished chunks are folded into the outputs in chunk order, whatever order
the workers finish them in, so the same seed gives the same files with any number of workers.
Each finished chunk is also written to a log (``out/.chunks/``, removed when the run ends);
``resume=True`` reads the log back instead of re-running those chunks, so a run killed at any
moment and resumed writes the files, attempt counts and stats of the run never interrupted.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import warnings
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, Callable, Sequence

import h5py
import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from .generate import Attempt, MimicGenPolicy, generate_attempt, rollout
from .multiarm import MultiArmPolicy, MultiArmSpec
from .source import add_target_poses, load_sources
from .spec import TaskSpec

__all__ = ["collect_sources", "generate", "demo_noise_attempt", "GenerationShortfall"]


def collect_sources(env, expert, n: int, *, tail: int = 10, max_attempts: int | None = None) -> list:
    """``n`` successful expert episodes as MimicGen sources, with ``target_pose``.

    Each episode stops ``tail`` steps after its first success (robomimic's demos end once
    the task is done; a source that goes on holding would make every generated demo hold
    as long, and cost the env steps).
    """
    frames, out, tried = env.controller_frames(), [], 0
    max_attempts = max_attempts or 4 * n
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        while len(out) < n and tried < max_attempts:
            tried += 1
            ep, ok = rollout(env, expert, lambda t, first: first is not None and t > first + tail)
            if ok:
                out.append(add_target_poses(ep, frames))
    if len(out) < n:
        raise RuntimeError(f"collect_sources kept {len(out)}/{n} source demos after {tried} episodes on "
                           f"{env.spec}: the expert's success rate is too low; raise max_attempts or check it")
    return out


def sources_file(sources: str, spec, out: str | os.PathLike, *, horizon: int, seed: int = 0,
                 resume: bool = False) -> Path:
    """A recipe's ``--sources``: a count (record that many scripted-expert demos of ``spec.env`` to
    ``out/sources.hdf5``, after checking the spec against the env) or an existing file's path. With
    ``resume``, the sources a count recorded before are read back, not recorded over (the chunks of
    the run being resumed were generated from them)."""
    from ...envs import make_env
    from ...replay import write_demos
    from ..experts import make_expert

    if not str(sources).isdigit():
        return Path(sources)
    if resume and (Path(out) / "sources.hdf5").exists():
        path = Path(out) / "sources.hdf5"
        with h5py.File(path, "r") as f:  # a count, not the demos: the workers read them
            n = len(f["data"])
        if n != int(sources):
            raise ValueError(f"--resume: {path} holds {n} sources, not --sources {sources}; "
                             f"resume with --sources {path}, or drop --resume for a new run")
        return path
    env = make_env(spec.env, horizon=horizon, **getattr(spec, "env_kwargs", {}))
    env.set_seed(seed)
    if isinstance(spec, MultiArmSpec):
        spec.check(env.object_names, env.subtask_names, len(env.arm_names))  # before any step
    else:
        spec.check_env(env.object_names, env.subtask_names, len(env.arm_names))
    path = write_demos(Path(out) / "sources.hdf5", collect_sources(env, make_expert(env), int(sources)),
                       env.dataset_meta())
    print(f"recorded {sources} source demos of {spec.env} to {path}")
    return path


def progress_logger(run, target: int) -> Callable[[dict], None]:
    """A ``generate(progress=...)`` callback advancing ``run`` (a RunOutputs) by successes, up to ``target``."""
    seen = [0]

    def progress(stats: dict) -> None:
        now = min(stats["successes"], target)
        run.advance(now - seen[0])
        seen[0] = now
        run.log({"train/generation_rate": stats["generation_rate"], "train/attempts": stats["attempts"]}, now)

    return progress


def demo_noise_attempt(env, source, frames, rng: np.random.Generator, sigma: float = 0.05) -> Attempt:
    """The Demo-Noise baseline (DexMimicGen, Jiang et al. 2024): replay a source's actions,
    with N(0, σ²) noise on the pose dims, from a *new* initial state; no re-targeting."""
    t0 = time.perf_counter()
    pose_dims = np.concatenate([np.arange(*f["pose"]) for f in frames])
    actions = iter(source.actions)

    def act(td):
        a = next(actions).copy()
        a[pose_dims] = np.clip(a[pose_dims] + sigma * rng.standard_normal(len(pose_dims)), -1.0, 1.0)
        return td.set("action", torch.as_tensor(a, dtype=torch.float32))

    ep, ok = rollout(env, act, lambda t, first: t >= len(source.actions))
    return Attempt(add_target_poses(ep, frames), ok, [0], time.perf_counter() - t0)


# ----------------------------------------------------------------------------- workers
_WORKER: dict[str, Any] = {}


def _worker_setup(job: dict) -> dict:
    """This process's env and sources (built once per process and job)."""
    key = json.dumps({k: job[k] for k in ("sources", "env", "env_kwargs")}, sort_keys=True, default=str)
    if _WORKER.get("key") != key:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        torch.set_num_threads(1)
        from ...envs import make_env

        env = make_env(job["env"], **job["env_kwargs"])
        frames = env.controller_frames()
        sources = _load(job["sources"], job["spec"], frames)
        _WORKER.update(key=key, env=env, frames=frames, sources=sources)
    return _WORKER


def _load(path, spec, frames=None) -> list:
    """The sources for ``spec``: a list of demos, or for a :class:`~.multiarm.MultiArmSpec` one list per arm
    (the same demos, cut at that arm's subtask ends)."""
    if isinstance(spec, MultiArmSpec):
        first, meta = load_sources(path, spec.arm_specs[0], frames=frames)
        spec.check(meta.get("object_names") or [], meta.get("subtask_names") or [], len(meta.get("arm_names") or []))
        return [first] + [load_sources(path, s, frames=frames)[0] for s in spec.arm_specs[1:]]
    return load_sources(path, spec, frames=frames)[0]


def _run_chunk(job: dict, chunk: int, n: int) -> list[tuple]:
    """``n`` attempts, seeded by ``(seed, chunk)``; returns (episode, success, src_inds, seconds) tuples."""
    import multiprocessing as mp

    if chunk in job.get("die_on_chunks", ()):  # fault injection for tests: the worker dies mid-run
        os._exit(13)
    if chunk in job.get("crash_chunks", ()) and mp.parent_process() is not None:  # every worker that runs it dies
        os._exit(14)
    w = _worker_setup(job)
    env, frames, sources, spec = w["env"], w["frames"], w["sources"], job["spec"]
    rng = np.random.default_rng([job["seed"], chunk])
    env.set_seed(int(rng.integers(2**31)))
    out = []
    if job["method"] == "demo_noise":
        for _ in range(n):
            demos = sources[0] if isinstance(spec, MultiArmSpec) else sources  # any arm's view has the actions
            j = int(rng.integers(len(demos)))
            a = demo_noise_attempt(env, demos[j], frames, rng, job["noise"])
            a.src_demo_inds = [j]
            out.append((a.episode, a.success, a.src_demo_inds, a.seconds))
        return out
    kind = MultiArmPolicy if isinstance(spec, MultiArmSpec) else MimicGenPolicy
    policy = kind(sources, spec, env.object_names, frames, env.action_spec.shape[-1], rng)
    for _ in range(n):
        a = generate_attempt(env, policy, frames)
        out.append((a.episode, a.success, a.src_demo_inds, a.seconds))
    return out


def _in_this_process(fn, *args):
    """``fn(*args)`` here, as a worker would run it, with this process's thread settings restored after
    (a worker pins one thread); the env it builds stays cached for the next such call."""
    threads, omp = torch.get_num_threads(), os.environ.get("OMP_NUM_THREADS")
    try:
        return fn(*args)
    finally:
        torch.set_num_threads(threads)
        if omp is None:
            os.environ.pop("OMP_NUM_THREADS", None)
        else:
            os.environ["OMP_NUM_THREADS"] = omp


def _exit_with_parent(parent: int) -> None:
    """A worker's initializer: exit once the process that started it is gone. A generator killed by
    SIGTERM/SIGKILL runs no cleanup, and its spawn workers went on generating for nothing (found:
    two orphans still at full CPU 40 minutes after their parents were killed)."""
    import threading

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


#: re-runs of a chunk in new workers before it runs in the generating process (a chunk whose worker keeps dying
#: once looped for good; there it either finishes or raises the error the worker died of)
MAX_CHUNK_RERUNS = 2


class _LocalPool:
    """Chunks on a ProcessPoolExecutor (or inline with 0 workers), restarted if a worker dies."""

    def __init__(self, workers: int):
        self.workers = workers
        self.pool = self._new() if workers > 0 else None

    def _new(self):
        import multiprocessing as mp

        return ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"), initializer=_exit_with_parent,
                                   initargs=(os.getpid(),))

    def submit(self, fn, *args):
        from concurrent.futures import Future

        if self.pool is None:
            f = Future()
            try:
                f.set_result(fn(*args))
            except Exception as e:  # noqa: BLE001 - handed to the caller through the future
                f.set_exception(e)
            return f
        try:
            return self.pool.submit(fn, *args)
        except BrokenProcessPool as e:  # a worker died since the last wait: this chunk is lost with the pool's
            f = Future()                # others, and the caller restarts the pool and re-sends them all
            f.set_exception(e)
            return f

    def restart(self) -> list[int]:
        """A new pool; returns the exit codes of the workers that died (negative: the signal that killed one)."""
        import signal

        dead = [p.exitcode for p in (getattr(self.pool, "_processes", None) or {}).values()
                if p.exitcode not in (None, -signal.SIGTERM)]  # SIGTERM: the broken pool stopping the survivors
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.pool = self._new()
        return dead

    def close(self):
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)


class _RayPool:
    """The same chunks as Ray tasks (one CPU each); a lost worker's task is resubmitted."""

    def __init__(self, workers: int, address: str | None):
        try:
            import ray
        except ImportError as e:
            raise ImportError("backend='ray' needs ray: pip install 'ray==2.53.0' (make venv installs it)") from e
        self.ray = ray
        if not ray.is_initialized():
            from ...common.cluster import ray_init_options

            ray.init(**ray_init_options(workers, address))
        self.remote = ray.remote(num_cpus=1, max_retries=0)(_run_chunk)

    def submit(self, fn, *args):
        return self.remote.remote(*args).future()

    def restart(self) -> list[int]:
        return []  # Ray restarts its own workers

    def close(self):
        pass


# ----------------------------------------------------------------------------- the run
def src_inds_array(inds) -> np.ndarray:
    """An attempt's ``src_demo_inds`` as stored: one source per subtask (``[S]``), or per arm
    (``[n_arms, S_max]``, -1 after an arm's last subtask: arms may have different subtask counts)."""
    if len(inds) and isinstance(inds[0], (list, tuple, np.ndarray)):
        out = np.full((len(inds), max(map(len, inds), default=0)), -1, dtype=np.int64)
        for k, row in enumerate(inds):
            out[k, :len(row)] = row
        return out
    return np.asarray(inds, dtype=np.int64)


def _write(path: Path, episodes: list, meta: dict, inds: list[list[int]]) -> None:
    """Atomically (re)write a generated-demo file: robomimic layout + datagen_info + src_demo_inds."""
    from ...replay import write_demos

    tmp = path.with_name(path.name + ".partial")
    write_demos(tmp, episodes, meta)
    with h5py.File(tmp, "r+") as f:
        for i, ind in enumerate(inds):
            f[f"data/demo_{i}"].create_dataset("src_demo_inds", data=src_inds_array(ind))
    os.replace(tmp, path)


def generate(
    sources: str | os.PathLike,
    num_demos: int,
    out: str | os.PathLike,
    spec: TaskSpec,
    *,
    env_kwargs: dict | None = None,
    workers: int = 1,
    backend: str = "process",
    ray_address: str | None = None,
    seed: int = 0,
    guarantee: bool = True,
    max_attempts: int | None = None,
    chunk_size: int = 4,
    keep_failed: bool = True,
    max_failed: int = 50,
    save_every: int = 100,
    method: str = "mimicgen",
    noise: float = 0.05,
    progress: Callable[[dict], None] | None = None,
    resume: bool = False,
    die_on_chunks: Sequence[int] = (),
    crash_chunks: Sequence[int] = (),
) -> dict:
    """Generate ``num_demos`` demos from the sources in ``sources`` into folder ``out``.

    Args:
        sources: an HDF5 file of source demos with datagen info.
        num_demos: successes wanted (``guarantee``) or attempts made (not ``guarantee``).
        out: folder for ``demo.hdf5``, ``demo_failed.hdf5`` and ``stats.json``.
        spec: the task spec (:func:`~.spec.task_spec`), or a :class:`~.multiarm.MultiArmSpec`.
        env_kwargs: options of ``make_env(spec.env, ...)`` (default: the sources' ``env_kwargs``).
        workers: worker processes (0: run in this process).
        backend: ``"process"`` or ``"ray"``.
        seed: the run's seed (chunk ``c`` uses ``(seed, c)``).
        guarantee: go on until ``num_demos`` successes (bounded by ``max_attempts``,
            default ``20 * num_demos``).
        chunk_size: attempts per task sent to a worker.
        keep_failed: write up to ``max_failed`` failed attempts to ``demo_failed.hdf5``.
        save_every: rewrite the outputs after every this many new successes.
        method: ``"mimicgen"``, or ``"demo_noise"`` (the baseline: replay a source's actions
            with ``noise`` from a new initial state).
        progress: called with the running stats after each chunk.
        resume: continue the run in ``out`` from its chunk log (see the module docstring);
            without it a stale log there is discarded.
        die_on_chunks, crash_chunks: fault injection (tests): chunks whose first worker dies, and chunks that
            kill every worker that runs them.

    Returns:
        the stats (also written to ``stats.json``): attempts, successes, generation rate,
        episode lengths, wall time, time per generated demo, env steps per second.
    """
    from ...replay import read_demos

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if backend not in ("process", "ray"):
        raise ValueError(f"backend must be 'process' or 'ray', got {backend!r}")
    if method not in ("mimicgen", "demo_noise"):
        raise ValueError(f"method must be 'mimicgen' or 'demo_noise', got {method!r}")
    _, meta = read_demos(sources)  # read once here: a bad file fails before any worker starts
    _load(sources, spec)  # the same checks the workers make (datagen info, signals, names)
    env_kwargs = dict(env_kwargs if env_kwargs is not None else (meta.get("env_args") or {}).get("env_kwargs") or {})
    job = dict(sources=str(sources), env=spec.env, env_kwargs=env_kwargs, spec=spec, seed=seed, method=method,
               noise=noise, die_on_chunks=tuple(die_on_chunks), crash_chunks=tuple(crash_chunks))
    max_attempts = max_attempts or (20 * num_demos if guarantee else num_demos)
    key = dict(job, die_on_chunks=(), spec=repr(spec), chunk=chunk_size)  # the run's identity: what decides its data
    del key["crash_chunks"]  # (fault injection is not; the key stays the one earlier runs' logs hold)
    log = _ChunkLog(out / ".chunks", resume=resume, key=key)
    pool = _RayPool(workers, ray_address) if backend == "ray" else _LocalPool(workers)
    good, good_inds, bad, bad_inds = [], [], [], []
    stats: dict[str, Any] = dict(method=method, task=spec.env, num_sources=None, attempts=0, successes=0,
                                 worker_failures=0, workers=workers, backend=backend, seed=seed)
    lengths, env_steps, t0, next_save = [], 0, time.perf_counter() - log.wall_s, save_every
    meta_out = {k: v for k, v in meta.items() if k != "demos"}
    chunks_sent, running, reruns = 0, {}, {}
    finished: dict[int, list] = {}  # chunks back from the workers, waiting for their turn
    next_chunk = 0  # the next chunk to fold into the outputs

    def target_reached():
        return (len(good) >= num_demos) if guarantee else (stats["attempts"] >= num_demos)

    lost_errors = (BrokenProcessPool, *_ray_lost_errors())
    retry_job = {**job, "die_on_chunks": ()}  # injected faults hit a chunk's first run only

    def send(chunk=None):
        nonlocal chunks_sent
        retry = chunk is not None
        if chunk is None:
            chunk, chunks_sent = chunks_sent, chunks_sent + 1
        if chunk in log:  # finished before the interruption: read back, not re-run
            finished[chunk] = log.read(chunk)
            return
        running[pool.submit(_run_chunk, retry_job if retry else job, chunk, chunk_size)] = chunk

    def fold(results):
        nonlocal env_steps
        for ep, ok, inds, seconds in results:
            if target_reached() or stats["attempts"] >= max_attempts:
                break
            stats["attempts"] += 1
            env_steps += ep.batch_size[0]
            if ok:
                good.append(ep), good_inds.append(inds), lengths.append(ep.batch_size[0])
            elif keep_failed and len(bad) < max_failed:
                bad.append(ep), bad_inds.append(inds)

    try:
        in_flight = max(workers, 1) + 1  # every worker busy while one result travels back
        for _ in range(in_flight):
            send()
        while running or finished:
            lost = []
            if next_chunk not in finished:
                done, _ = wait(list(running), return_when=FIRST_COMPLETED)
                for fut in done:
                    chunk = running.pop(fut)
                    try:
                        finished[chunk] = fut.result()
                    except lost_errors as e:  # a worker died: run its chunk again
                        stats["last_worker_failure"] = f"chunk {chunk}: {type(e).__name__}"
                        lost.append(chunk)
                        continue
                    log.write(chunk, finished[chunk], time.perf_counter() - t0)
            while next_chunk in finished:  # in chunk order: the outputs do not depend on the workers' timing
                fold(finished.pop(next_chunk))
                next_chunk += 1
            if lost:
                stats["worker_failures"] += 1
                codes = pool.restart()
                for f in list(running):  # the pool went down with them: resubmit everything in flight
                    lost.append(running.pop(f))
                stats["chunks_rerun"] = stats.get("chunks_rerun", 0) + len(lost)
                stats["last_worker_failure"] += f" (exit codes {codes}; negative: the killing signal)"
                warnings.warn(f"generate: a worker died ({stats['last_worker_failure']}); re-running chunks "
                              f"{sorted(lost)}", stacklevel=2)
                for chunk in lost:
                    reruns[chunk] = reruns.get(chunk, 0) + 1
                # in chunk order, whichever future reported the failure first; a chunk lost again and again
                # (with its neighbours in flight: a worker's death takes them all) runs here, where an error
                # raises instead of looping, after the others are back on the new pool
                for chunk in sorted(c for c in lost if reruns[c] <= MAX_CHUNK_RERUNS):
                    send(chunk)
                for chunk in sorted(c for c in lost if reruns[c] > MAX_CHUNK_RERUNS):
                    finished[chunk] = _in_this_process(_run_chunk, retry_job, chunk, chunk_size)
                    log.write(chunk, finished[chunk], time.perf_counter() - t0)
            _fill_stats(stats, good, lengths, env_steps, time.perf_counter() - t0)
            if progress is not None:
                progress(dict(stats))
            if len(good) >= next_save and good:
                _write(out / "demo.hdf5", good[:num_demos], meta_out, good_inds[:num_demos])
                next_save = len(good) + save_every
            busy = len(running) + len(finished)
            while busy < in_flight and not (target_reached() or stats["attempts"] + busy * chunk_size >= max_attempts):
                send()
                busy += 1
            if target_reached():
                finished.clear()  # chunks past the target are not folded
    finally:
        pool.close()
    if good:
        _write(out / "demo.hdf5", good[:num_demos], meta_out, good_inds[:num_demos])
    if keep_failed and bad:
        _write(out / "demo_failed.hdf5", bad, meta_out, bad_inds)
    _fill_stats(stats, good, lengths, env_steps, time.perf_counter() - t0)
    stats["num_sources"] = len(meta.get("demos") or [])
    stats["demos_written"] = min(len(good), num_demos)
    (out / "stats.json").write_text(json.dumps(stats, indent=2) + "\n")
    log.remove()  # the run is complete: its files replace the log
    if guarantee and len(good) < num_demos:
        raise GenerationShortfall(f"generated {len(good)}/{num_demos} demos in {stats['attempts']} attempts "
                                  f"(generation rate {stats['generation_rate']:.1%}); "
                                  + (f"kept what succeeded in {out / 'demo.hdf5'}" if good else "none succeeded")
                                  + ": raise max_attempts or check the sources", stats)
    return stats


class GenerationShortfall(RuntimeError):
    """``generate(guarantee=True)`` ran out of ``max_attempts`` short of ``num_demos``; what succeeded is
    written, and ``stats`` is the run's (a recipe finishes its outputs with it, then reports the shortfall)."""

    def __init__(self, message: str, stats: dict) -> None:
        super().__init__(message)
        self.stats = stats


def _ray_lost_errors() -> tuple:
    try:
        from ray.exceptions import RayError

        return (RayError,)
    except ImportError:
        return ()


def _fill_stats(stats: dict, good: list, lengths: list, env_steps: int, wall: float) -> None:
    n = len(good)
    stats.update(
        successes=n,
        generation_rate=n / max(stats["attempts"], 1),
        episode_length_mean=float(np.mean(lengths)) if lengths else 0.0,
        episode_length_std=float(np.std(lengths)) if lengths else 0.0,
        episode_length_max=int(max(lengths)) if lengths else 0,
        wall_s=round(wall, 2),
        seconds_per_demo=round(wall / n, 3) if n else None,
        env_steps=env_steps,
        env_steps_per_s=round(env_steps / wall, 1) if wall > 0 else 0.0,
    )


class _ChunkLog:
    """Finished chunks on disk, one ``chunk_NNNNNN.pt`` each (written atomically; plain tensors and
    numbers, read with ``weights_only=True``), so a resumed run re-runs none of them.

    ``key`` (the job: sources, env, spec, seed, chunk size) is stored beside them: a log made by
    another job is refused on resume rather than mixed in.
    """

    def __init__(self, root: Path, *, resume: bool, key: dict) -> None:
        self.root, self.wall_s = root, 0.0
        key = json.dumps(key, sort_keys=True, default=str)
        if root.exists() and not resume:
            shutil.rmtree(root)  # a stale log from an interrupted run: this run starts afresh
        if root.exists():
            saved = (root / "job.json").read_text() if (root / "job.json").exists() else None
            if saved != key:
                raise ValueError(f"resume: {root} holds the chunks of another generation job (different sources, "
                                 f"spec, seed or chunk size); resume with the first run's options, or drop --resume")
        root.mkdir(parents=True, exist_ok=True)
        (root / "job.json").write_text(key)
        self.chunks = {int(p.stem.split("_")[1]): p for p in root.glob("chunk_*.pt")}
        wall = root / "wall_s"  # the elapsed time at the latest chunk, so a resume need not open every chunk here
        self.wall_s = float(wall.read_text()) if self.chunks and wall.exists() else 0.0

    def __contains__(self, chunk: int) -> bool:
        return chunk in self.chunks

    def write(self, chunk: int, results: list, wall_s: float) -> None:
        from ...common import atomic_write

        rows = [(ep.to_dict(), bool(ok), src_inds_array(inds).tolist(), float(sec)) for ep, ok, inds, sec in results]
        path = self.root / f"chunk_{chunk:06d}.pt"
        atomic_write(path, lambda f: torch.save({"results": rows}, f))
        atomic_write(self.root / "wall_s", lambda f: f.write(f"{wall_s:.3f}".encode()))
        self.chunks[chunk] = path

    def read(self, chunk: int) -> list:
        from tensordict import TensorDict

        rows = torch.load(self.chunks[chunk], weights_only=True)["results"]
        return [(TensorDict.from_dict(ep, batch_dims=1), ok, inds, sec) for ep, ok, inds, sec in rows]

    def remove(self) -> None:
        shutil.rmtree(self.root, ignore_errors=True)
