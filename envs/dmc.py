"""``dmc:<domain>-<task>``: a lean TorchRL wrapper over the dm_control suite, natively batched.

Written directly on :func:`dm_control.suite.load` rather than on torchrl's
``DMControlEnv``, so that each step costs little over the suite's own ``env.step``: the
observation ``OrderedDict`` is flattened into one float32 buffer through precomputed
slices, poses are read from the raw ``MjData`` by precomputed geom ids, each step's
TensorDict is built with tensordict's unchecked constructor from numpy arrays made for
that step (``torch.from_numpy``, no copies), and EnvBase's per-step reshaping of the
reward and done keys is skipped (see :meth:`DMCEnv._step_proc_data`).
``benchmarks/env_step.py`` measures the ratio.

``num_envs=K`` gives one env of ``batch_size=[K]`` holding K suite envs (not a
``SerialEnv``): the physics of one env step of all K envs (every ``n_sub_steps × frame_skip``
MuJoCo step) is advanced by ONE ``mujoco.rollout`` call over their ``MjModel``s, while the
task's Python hooks still run per env (``before_step`` sets the control; then per control
step ``after_step``, ``get_reward``, the time limit and ``get_termination``; at the end
``get_observation``), and one TensorDict is built per batched step. Each env keeps its own
``Physics``: after the rollout its ``MjData`` gets the new state, the rollout's sensor values
(so acceleration-stage sensors such as touch read what ``physics.step`` leaves) and
``mj_step1`` (what dm_control's ``physics.step`` ends with). Seeding follows ``SerialEnv``
(env ``i`` gets the ``i``-th seed of TorchRL's seed chain), so a batched env and K unbatched
ones seeded alike start alike.

How close the batched physics is to ``physics.step``: the rollout computes every substep as
``physics.step`` does, except the constraint solver's warm start of each env step's first
substep, which ``physics.step`` takes from the acceleration of the previous substep and a
rollout cannot return. With one MuJoCo step per env step (``n_sub_steps × frame_skip == 1``,
e.g. reacher and cheetah at ``frame_skip=1``) that acceleration is recomputed exactly
(``mj_forwardSkip`` from the velocity stage), and the batched env is bit-equal to the unbatched
one. Otherwise it is estimated from the last two substeps' velocities, which moves the
solver's result only within its tolerance (1e-8) and only at steps with an active constraint
(contact, joint limit): measured over 200 random steps, ≤ 1e-14 on reacher (frame_skip 3),
~1e-12 on finger-spin and cheetah (frame_skip 2), ~1e-9 on hopper and quadruped; on walker and
humanoid the same 1e-9 start is amplified by their chaotic contacts (1e-1 and 1e-2 after 200
steps). The unbatched env (``num_envs=None``) steps with the suite's own ``env.step``.

Keys are those of :mod:`robozoo.envs.base`. ``reacher`` tasks also fill the robot-state
keys: ``eef_pose`` is the finger's pose ``[1, 4, 4]``, ``object_poses`` the target's
``[1, 4, 4]``, ``subtask_signals`` is ``("reached",)`` and ``success`` is "the finger
touches the target" (the suite's reward is > 0). Other domains have no arms, objects,
signals or success (``has_success`` is ``False``): their pose keys are ``[0, 4, 4]``.

>>> from robozoo.envs import make_env
>>> env = make_env("dmc:reacher-easy", max_steps=5)
>>> td = env.rollout(10)
>>> td["observation"].shape, td["next", "truncated"][-1].item()
(torch.Size([5, 6]), True)
>>> batched = make_env("dmc:reacher-easy", max_steps=5, num_envs=3)
>>> batched.rollout(5)["next", "observation"].shape
torch.Size([3, 5, 6])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import torch
from dm_control import suite
from dm_control.rl.control import PhysicsError
from mujoco import rollout as mj_rollout
from tensordict import TensorDict, TensorDictBase
from torchrl._utils import seed_generator

from .base import EnvOptionError, RobozooEnv

__all__ = ["DMCEnv", "DOMAINS"]

_LAST = 2  # dm_env.StepType.LAST
_FULL = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)  # what rollout takes and returns as a state
_USER = int(mujoco.mjtState.mjSTATE_USER)  # every input a task may set (ctrl, applied forces, mocap, ...)
_INTEGRATION = int(mujoco.mjtState.mjSTATE_INTEGRATION)  # FULLPHYSICS + warm start + USER, one read
_VEL = int(mujoco.mjtStage.mjSTAGE_VEL)


@dataclass(frozen=True)
class _DomainInfo:
    """What robozoo knows about a domain beyond the suite: poses, success, language."""

    language: str
    arm_geoms: tuple[str, ...] = ()  # geom giving each arm's end-effector pose
    object_geoms: tuple[str, ...] = ()  # geom giving each object's pose
    has_success: bool = False  # success == (suite reward > 0), reward being binary
    model_geoms: tuple[str, ...] = ()  # geoms the task re-places in the *model* at reset (part of the state)


#: Domains with robot-state keys; the others get the generic entry of :func:`_info`.
DOMAINS: dict[str, _DomainInfo] = {
    "reacher": _DomainInfo(
        language="move the finger tip into the red target",
        arm_geoms=("finger",),
        object_geoms=("target",),
        has_success=True,
        model_geoms=("target",),  # reacher moves model.geom_pos["target"] at each reset
    ),
}


def _info(domain: str, task: str) -> _DomainInfo:
    return DOMAINS.get(domain, _DomainInfo(language=f"dm_control {domain.replace('_', ' ')}: {task.replace('_', ' ')}"))


class DMCEnv(RobozooEnv):
    """One dm_control suite task (``batch_size=[]``), or ``num_envs`` of them stepped together.

    Args:
        name: ``"<domain>-<task>"`` from ``dm_control.suite.ALL_TASKS``, e.g. ``"reacher-easy"``,
            ``"cheetah-run"``, ``"ball_in_cup-catch"`` (unknown ones raise :class:`EnvOptionError`
            listing the valid ones).
        num_envs: ``None`` for one unbatched env; K for ``batch_size=[K]``, K suite envs whose
            physics one ``mujoco.rollout`` call advances (see the module docstring).
        from_pixels: also return ``pixels`` uint8 ``[3, pixels_size, pixels_size]``.
        pixels_size: height and width of ``pixels``.
        camera_id: the camera of ``pixels`` and :meth:`render_frame`.
        max_steps: episode length in env steps; it replaces the suite's time limit
            (``None`` keeps the suite's: 1000 control steps for most tasks, divided by
            ``frame_skip``).
        sparse: reward ``float(success)``; only for tasks with a success (reacher).
        frame_skip: control steps per env step with the same action; rewards are summed.
        device: where the output tensors live.
    """

    # frame_skip is done inside _step; tells TorchRL not to wrap the env in a
    # FrameSkipTransform, which it does for any env with a ``frame_skip`` attribute.
    _has_frame_skip = True
    # _step returns every key in its spec's shape: RobozooEnv's lean step_and_maybe_reset applies
    _lean_step = True

    def __init__(
        self,
        name: str,
        *,
        num_envs: int | None = None,
        from_pixels: bool = False,
        pixels_size: int = 84,
        camera_id: int = 0,
        max_steps: int | None = None,
        sparse: bool = False,
        frame_skip: int = 1,
        device: Any = "cpu",
    ):
        tasks = suite.TASKS_BY_DOMAIN
        domain, _, task = name.partition("-")
        if domain not in tasks:
            raise EnvOptionError(
                f"unknown dm_control domain {domain!r} in 'dmc:{name}': expected 'dmc:<domain>-<task>' "
                f"with domain one of {sorted(tasks)}"
            )
        if task not in tasks[domain]:
            raise EnvOptionError(
                f"unknown task {task!r} for dm_control domain {domain!r} in 'dmc:{name}': valid tasks are "
                f"{[f'dmc:{domain}-{t}' for t in tasks[domain]]}"
            )
        for opt, val in (("pixels_size", pixels_size), ("frame_skip", frame_skip), ("max_steps", max_steps)):
            if val is not None and (not isinstance(val, int) or isinstance(val, bool) or val < 1):
                raise EnvOptionError(f"{opt} must be a positive int, got {val!r}")
        if num_envs is not None and (not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1):
            raise EnvOptionError(f"num_envs must be a positive int or None (unbatched), got {num_envs!r}")
        if sparse and not _info(domain, task).has_success:
            with_success = [f"dmc:{d}-{t}" for d in DOMAINS if DOMAINS[d].has_success for t in tasks[d]]
            raise EnvOptionError(
                f"sparse=True needs a task with a success signal; 'dmc:{name}' has none. "
                f"Tasks with one: {with_success}; or drop sparse=True (the recipes' --no-sparse)"
            )
        super().__init__(device=device, batch_size=[] if num_envs is None else [num_envs])
        info = _info(domain, task)
        self.spec = f"dmc:{domain}-{task}"
        self.options = dict(
            from_pixels=from_pixels, pixels_size=pixels_size, camera_id=camera_id,
            max_steps=max_steps, sparse=sparse, frame_skip=frame_skip,
        )
        if num_envs is not None:  # as the SerialEnv it replaces had; env_args() leaves it out
            self.options["num_envs"] = num_envs
        self.num_envs = num_envs
        self.language, self.has_success = info.language, info.has_success
        self.arm_names = ("arm",) if info.arm_geoms else ()
        self.object_names = info.object_geoms
        self.subtask_names = ("reached",) if info.has_success else ()
        self.from_pixels, self.pixels_size, self.camera_id = from_pixels, pixels_size, camera_id
        self.max_steps, self.sparse, self.frame_skip = max_steps, sparse, frame_skip

        task_kwargs = {} if max_steps is None else {"time_limit": float("inf")}
        self._nb = nb = 1 if num_envs is None else num_envs
        self._envs = [suite.load(domain, task, task_kwargs=task_kwargs) for _ in range(nb)]
        self._env = self._envs[0]
        self._physics = self._env.physics
        self._tasks = [e.task for e in self._envs]
        self._physicses = [e.physics for e in self._envs]
        self._models = [p.model.ptr for p in self._physicses]  # the raw mujoco.MjModel / MjData
        self._datas = [p.data.ptr for p in self._physicses]
        model = self._models[0]
        # per env: (suite env, task, physics, MjModel, MjData, then numpy views into the MjData /
        # MjModel buffers, which are fixed), so a step reads them without attribute lookups
        self._per_env = [
            (e, e.task, e.physics, m, d, d.qacc, d.qacc_warmstart, d.sensordata, d.geom_xmat, d.geom_xpos, m.geom_pos)
            for e, m, d in zip(self._envs, self._models, self._datas)
        ]
        self._geom_ids = np.array(
            [self._physics.model.name2id(g, "geom") for g in info.arm_geoms + info.object_geoms], dtype=np.int64
        )
        self._n_arms, self._n_obj = len(info.arm_geoms), len(info.object_geoms)
        self._slices, start = [], 0
        obs_spec = self._env.observation_spec()
        for key, spec in obs_spec.items():
            size = int(np.prod(spec.shape))
            self._slices.append((key, slice(start, start + size)))
            start += size
        self._obs_dim = start
        # every entry a vector: one np.concatenate flattens the observation (else a loop of ravels)
        self._obs_keys = list(obs_spec) if all(len(spec.shape) == 1 for spec in obs_spec.values()) else None
        # env steps since each env's reset; mutated in place (EnvBase is an nn.Module, whose
        # __setattr__ costs ~10 µs a call)
        self._t = np.zeros(nb, dtype=np.int64)
        # state = physics state (qpos, qvel, act) + the model positions the task randomises
        self._model_geom_ids = np.array([self._physics.model.name2id(g, "geom") for g in info.model_geoms], dtype=np.int64)
        self._physics_dim, self._nv = int(self._physics.get_state().shape[0]), model.nv
        # physics.get_state()'s layout (qpos, qvel, act, plugin state) as one mj_getState signature
        self._physics_sig = 14 | (int(mujoco.mjtState.mjSTATE_PLUGIN) if model.nplugin else 0)
        assert mujoco.mj_stateSize(model, self._physics_sig) == self._physics_dim
        act, self._state_dim = self._env.action_spec(), self._physics_dim + 3 * len(self._model_geom_ids)
        B = tuple(self.batch_size)
        low = torch.from_numpy(np.broadcast_to(act.minimum, act.shape).astype(np.float32))
        high = torch.from_numpy(np.broadcast_to(act.maximum, act.shape).astype(np.float32))
        self._build_specs(
            obs_dim=self._obs_dim,
            action_low=low.expand(*B, *low.shape).clone(),
            action_high=high.expand(*B, *high.shape).clone(),
            action_dim=int(act.shape[0]),
            state_dim=self._state_dim,
            pixels_shape=(3, pixels_size, pixels_size) if from_pixels else None,
        )
        self._on_cpu = self.device is None or torch.device(self.device).type == "cpu"
        self._mjdata = self._datas[0]
        # zero-element tensors hold no data, so one instance can serve every step
        self._no_poses = torch.zeros(*B, 0, 4, 4)
        self._no_signals = torch.zeros(*B, 0, dtype=torch.bool)
        self._n_flags = 5 if self.subtask_names else 4  # success, done, terminated, truncated (+ reached)
        if num_envs is not None:
            self._init_rollout()

    def _init_rollout(self) -> None:
        """Buffers of the batched step: one rollout call over all envs, reused every step."""
        nb, model = self._nb, self._models[0]
        self._n_sub = self._env._n_sub_steps
        self._nstep = self._n_sub * self.frame_skip  # MuJoCo steps per env step
        self._timestep = float(model.opt.timestep)
        size = lambda sig: mujoco.mj_stateSize(model, int(sig))  # noqa: E731
        nfull, nuser, nv = size(_FULL), size(_USER), model.nv
        self._qvel_at = size(mujoco.mjtState.mjSTATE_TIME | mujoco.mjtState.mjSTATE_QPOS)
        # One mj_getState per env reads state, warm start and user inputs (mjSTATE_INTEGRATION,
        # in signature-bit order: time..history, warmstart, user inputs, plugin state).
        npre, nhead = size(mujoco.mjtState.mjSTATE_INTEGRATION), nfull - size(mujoco.mjtState.mjSTATE_PLUGIN)
        self._pre = np.zeros((nb, npre))
        self._full_cols = np.r_[0:nhead, nhead + nv + nuser : npre]
        self._warm_cols, self._user_cols = slice(nhead, nhead + nv), slice(nhead + nv, nhead + nv + nuser)
        self._state0 = np.zeros((nb, nfull))
        self._warm0 = np.zeros((nb, nv))
        self._ctrl = np.zeros((nb, self._nstep, nuser))
        self._states = np.zeros((nb, self._nstep, nfull))
        self._sensors = np.zeros((nb, self._nstep, model.nsensordata))
        self._scratch = mujoco.MjData(model)  # rollout's working data; each env's own MjData is set after
        self._roller = mj_rollout.Rollout(nthread=0)
        self._first = [0] * nb

    # -- TorchRL API -----------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        # The same as suite.load(..., task_kwargs={"random": seed}): all of a suite task's
        # randomness (initial state, target) comes from task.random.
        self._env.task._random = np.random.RandomState(seed)

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        """Seed the env; batched, env ``i`` gets the ``i``-th seed of TorchRL's chain, as in a ``SerialEnv``.

        Returns:
            the next seed of the chain (the input seed if ``static_seed``).
        """
        if self.num_envs is None:
            return super().set_seed(seed, static_seed)
        for task in self._tasks:
            task._random = np.random.RandomState(seed)
            if seed is not None and not static_seed:
                seed = seed_generator(seed)
        return seed

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if self.num_envs is not None:
            return self._reset_batched(tensordict)
        timestep = self._env.reset()
        self._t[0] = 0
        rows = self._rows(with_reward=False)
        self._fill(0, rows, timestep.observation)
        rows["flags"][0, 0, 0] = self._success_now(0)
        return self._emit(rows, with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.check_action(tensordict)
        if self.num_envs is not None:
            return self._step_batched(tensordict)
        action = tensordict.get("action")
        action = (action if self._on_cpu else action.cpu()).numpy()
        reward, env = 0.0, self._env
        for _ in range(self.frame_skip):
            timestep = env.step(action)
            reward += timestep.reward or 0.0  # None if stepped past the end (suite auto-reset)
            if timestep.step_type == _LAST:
                break
        self._t[0] += 1
        terminated = timestep.step_type == _LAST and timestep.discount == 0.0
        truncated = not terminated and (
            timestep.step_type == _LAST or (self.max_steps is not None and self._t[0] >= self.max_steps)
        )
        success = self.has_success and (timestep.reward or 0.0) > 0.0
        rows = self._rows(with_reward=True)
        self._fill(0, rows, timestep.observation)
        flags = rows["flags"]
        flags[0, 0, 0], flags[1, 0, 0], flags[2, 0, 0], flags[3, 0, 0] = success, terminated or truncated, terminated, truncated
        rows["reward"][0, 0] = float(success) if self.sparse else reward
        return self._emit(rows, with_reward=True)

    def _step_proc_data(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        # EnvBase reshapes the reward and fills missing done keys here (~20 µs a step);
        # _step already returns every key in its spec's shape, so skip it unless type checks are on.
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict)
        return next_tensordict

    # -- batched step and reset ----------------------------------------------------------
    def _step_batched(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get("action")
        actions = (actions if self._on_cpu else actions.cpu()).numpy()
        n_sub, F, nstep = self._n_sub, self.frame_skip, self._nstep
        exact = nstep == 1  # one MuJoCo step: the next warm start can be recomputed exactly
        per_env, pre, first = self._per_env, self._pre, self._first
        for i, ((env, task, physics, m, d, qacc, warm, *_), action, pre_i) in enumerate(zip(per_env, actions, pre)):
            # what the suite's env.step(action) does before its physics.step
            reset = env._reset_next_step  # stepped past an episode end: the suite resets instead
            if reset:
                env.reset()
            first[i] = int(reset)
            task.before_step(action, physics)
            mujoco.mj_getState(m, d, pre_i, _INTEGRATION)  # state, warm start, inputs
            if exact and not reset:
                # physics.step leaves qacc_warmstart = this step's qacc; the position and
                # velocity stages are current (mj_step1 ended the last step), so computing the
                # rest of the forward pass gives the very qacc the rollout computes (the old
                # warm start is in pre_i already).
                mujoco.mj_forwardSkip(m, d, _VEL, 1)
                warm[:] = qacc
        state0, warm0, states, sensors = self._state0, self._warm0, self._states, self._sensors
        pre.take(self._full_cols, 1, state0, "clip")
        warm0[:] = pre[:, self._warm_cols]
        self._ctrl[:] = pre[:, None, self._user_cols]  # the same inputs every substep, as physics.step(n)
        # One C call steps every env nstep times (no Python loop over envs or substeps).
        self._roller.rollout(
            self._models, [self._scratch], state0, self._ctrl, skip_checks=True, nstep=nstep, control_spec=_USER,
            state=states, initial_warmstart=warm0, sensordata=sensors, chunk_size=None,
        )
        lag = state0[:, 0] + nstep * self._timestep - states[:, -1, 0]
        if not (np.abs(lag) < 0.5 * self._timestep).all():
            self._diverged(lag)
        rows = self._rows(with_reward=True)
        obs_rows, state_rows, xmat_rows, xpos_rows = rows["observation"], rows["state"], rows.get("xmat"), rows.get("xpos")
        qv, nv, h, has_sensors = self._qvel_at, self._nv, self._timestep, sensors.shape[-1] > 0
        obs_keys, sig, pdim, mgeoms, geoms = self._obs_keys, self._physics_sig, self._physics_dim, self._model_geom_ids, self._geom_ids
        results = []  # per env: (reward, last control step's reward, ended, discount == 0)
        for i, (env, task, physics, m, d, qacc, warm, sens, xmat, xpos, geom_pos) in enumerate(per_env):
            k0, states_i = first[i], states[i]
            reward, last_reward, discount, idx = 0.0, 0.0, None, -1
            for k in range(k0, F):  # the control steps of the suite's env.step, frame_skip times
                idx = (k - k0 + 1) * n_sub - 1
                mujoco.mj_setState(m, d, states_i[idx], _FULL)
                if has_sensors:
                    sens[:] = sensors[i, idx]  # acceleration-stage sensors of the last substep
                mujoco.mj_step1(m, d)  # position/velocity stages (and their sensors) of the new state
                task.after_step(physics)
                last_reward = task.get_reward(physics)
                reward += last_reward
                env._step_count += 1
                discount = 1.0 if env._step_count >= env._step_limit else task.get_termination(physics)
                if discount is not None:  # the suite's StepType.LAST
                    env._reset_next_step = True
                    break
            if idx > 0 or (idx == 0 and not exact):  # estimate the last substep's qacc from its velocity change
                prev = states_i[idx - 1, qv : qv + nv] if idx else state0[i, qv : qv + nv]
                np.subtract(states_i[idx, qv : qv + nv], prev, out=warm)
                warm /= h
            results.append((reward, last_reward, discount is not None, discount == 0.0))
            # the observation entries of row i (as _fill, inlined)
            observation = task.get_observation(physics)
            if obs_keys is not None:
                np.concatenate([observation[key] for key in obs_keys], out=obs_rows[i])
            else:
                self._flatten(observation, obs_rows[i])
            state = state_rows[i]
            mujoco.mj_getState(m, d, state[:pdim], sig)
            if len(mgeoms):
                geom_pos.take(mgeoms, 0, state[pdim:].reshape(-1, 3), "clip")
            if len(geoms):
                xmat.take(geoms, 0, xmat_rows[i], "clip")
                xpos.take(geoms, 0, xpos_rows[i], "clip")
            if self.from_pixels:
                rows["pixels"][i] = physics.render(self.pixels_size, self.pixels_size, camera_id=self.camera_id).transpose(2, 0, 1)
        t = self._t
        t += 1
        reward, last_reward, last, discount0 = np.array(results).T
        last = last.astype(bool)
        terminated = last & discount0.astype(bool)
        truncated = ~terminated & last
        if self.max_steps is not None:
            truncated |= ~terminated & (t >= self.max_steps)
        success = (last_reward > 0.0) & self.has_success
        flags = rows["flags"][..., 0]
        flags[0], flags[1], flags[2], flags[3] = success, terminated | truncated, terminated, truncated
        rows["reward"][:, 0] = success if self.sparse else reward
        return self._emit(rows, with_reward=True)

    def _diverged(self, lag: np.ndarray) -> None:
        """Raise dm_control's PhysicsError where ``physics.step`` would (a diverged simulation).

        rollout stops an env at a MuJoCo warning (it resets the data and repeats the last
        state), so that env's time falls short of ``nstep`` timesteps.
        """
        for i in np.flatnonzero(~(np.abs(lag) < 0.5 * self._timestep)):
            if self._physicses[i]._warnings_cause_exception and not self._first[i]:
                raise PhysicsError(
                    f"{self.spec} env {i} of {self._nb}: the simulation diverged (MuJoCo raised a warning "
                    "during the rollout); reset the env or lower the actions"
                )

    def _reset_batched(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        idx = range(self._nb) if mask is None else np.flatnonzero(mask.reshape(self._nb).cpu().numpy())
        rows = self._rows(with_reward=False, zeros=mask is not None)  # rows not reset are not read
        for i in idx:
            timestep = self._envs[i].reset()
            self._t[i] = 0
            self._fill(i, rows, timestep.observation)
            rows["flags"][0, i, 0] = self._success_now(i)
        return self._emit(rows, with_reward=False)

    # -- helpers ---------------------------------------------------------------------
    def _success_now(self, i: int) -> bool:
        """Success at env ``i``'s current state (reset has no reward to read it from)."""
        return self.has_success and self._tasks[i].get_reward(self._physicses[i]) > 0.0

    def _rows(self, *, with_reward: bool, zeros: bool = False) -> dict[str, np.ndarray]:
        """Fresh arrays, one row per env, for one output TensorDict (a rollout keeps every step's)."""
        nb, new = self._nb, np.zeros if zeros else np.empty
        rows = {
            "observation": new((nb, self._obs_dim), dtype=np.float32),
            "state": new((nb, self._state_dim)),
            "flags": np.zeros((self._n_flags, nb, 1), dtype=bool),
        }
        if len(self._geom_ids):  # the geoms' world rotations and positions, made poses in _emit
            rows["xmat"], rows["xpos"] = new((nb, len(self._geom_ids), 9)), new((nb, len(self._geom_ids), 3))
        if self.from_pixels:
            rows["pixels"] = new((nb, 3, self.pixels_size, self.pixels_size), dtype=np.uint8)
        if with_reward:
            rows["reward"] = np.empty((nb, 1), dtype=np.float32)
        return rows

    def _fill(self, i: int, rows: dict[str, np.ndarray], observation: dict[str, np.ndarray]) -> None:
        """Write env ``i``'s observation entries into row ``i`` (flags are the caller's)."""
        if self._obs_keys is not None:
            np.concatenate([observation[key] for key in self._obs_keys], out=rows["observation"][i])
        else:
            self._flatten(observation, rows["observation"][i])
        # = physics.get_state() (read from the raw MjData: dm_control's accessors are
        # slower) + the model positions the task randomised (reacher's target)
        _, _, _, m, d, _, _, _, xmat, xpos, geom_pos = self._per_env[i]
        state, pdim = rows["state"][i], self._physics_dim
        mujoco.mj_getState(m, d, state[:pdim], self._physics_sig)
        if len(self._model_geom_ids):
            geom_pos.take(self._model_geom_ids, 0, state[pdim:].reshape(-1, 3), "clip")
        if len(self._geom_ids):
            xmat.take(self._geom_ids, 0, rows["xmat"][i], "clip")
            xpos.take(self._geom_ids, 0, rows["xpos"][i], "clip")
        if self.from_pixels:
            frame = self._physicses[i].render(self.pixels_size, self.pixels_size, camera_id=self.camera_id)
            rows["pixels"][i] = frame.transpose(2, 0, 1)

    def _flatten(self, observation: dict[str, np.ndarray], out: np.ndarray) -> None:
        """The observation dict as one flat vector (entries that are not all vectors)."""
        for key, sl in self._slices:
            out[sl] = np.ravel(observation[key])

    def _emit(self, rows: dict[str, np.ndarray], *, with_reward: bool | None) -> TensorDictBase:
        """The output TensorDict, its tensors sharing the arrays of ``rows`` (no copies).

        ``with_reward``: a step's keys (reward and done flags); ``False``: a reset's (done
        flags); ``None``: the observation entries only.
        """
        batched = self.num_envs is not None
        t = torch.from_numpy if batched else (lambda a: torch.from_numpy(a[0]))
        flags = rows["flags"]
        out = {"observation": t(rows["observation"]), "success": t(flags[0]), "state": t(rows["state"])}
        if len(self._geom_ids):
            nb, xmat, xpos, n_arms = self._nb, rows["xmat"], rows["xpos"], self._n_arms
            for key, sel in (("eef_pose", slice(0, n_arms)), ("object_poses", slice(n_arms, None))):
                poses = np.zeros((nb, len(self._geom_ids[sel]), 4, 4), dtype=np.float32)
                poses[:, :, :3, :3] = xmat[:, sel].reshape(nb, -1, 3, 3)
                poses[:, :, :3, 3] = xpos[:, sel]
                poses[:, :, 3, 3] = 1.0
                out[key] = t(poses)
        else:
            out["eef_pose"], out["object_poses"] = self._no_poses, self._no_poses
        if self.subtask_names:
            flags[4] = flags[0]  # reached == success
            out["subtask_signals"] = t(flags[4])
        else:
            out["subtask_signals"] = self._no_signals
        if self.from_pixels:
            out["pixels"] = t(rows["pixels"])
        if with_reward:
            out["reward"] = t(rows["reward"])
            out["terminated"], out["truncated"], out["done"] = t(flags[2]), t(flags[3]), t(flags[1])
        elif with_reward is not None:
            out["done"], out["terminated"], out["truncated"] = t(flags[1]), t(flags[2]), t(flags[3])
        # The device must be set: torchrl moves (copies) every tensordict whose device differs.
        if self._on_cpu:
            return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def env_args(self) -> dict[str, Any]:
        """What a demo file stores to rebuild this env, without ``num_envs`` (a demo replays on one env)."""
        args = super().env_args()
        args["env_kwargs"].pop("num_envs", None)
        return args

    def reset_to(self, state: torch.Tensor | np.ndarray) -> TensorDictBase:
        """Set the physics to a stored ``state`` (e.g. a demo's) and observe it.

        ``state`` is ``[S]``, or ``[num_envs, S]`` (one per env) for a batched env, where a
        ``[S]`` state is given to every env. The physics state (qpos, qvel, act) and the
        model positions the task randomises (reacher's target) are restored.

        Returns:
            the observation entries (no done flags) of the restored state.
        """
        state = np.asarray(state, dtype=np.float64)
        if state.shape[-1:] != (self._state_dim,) or state.ndim > 2 or (state.ndim == 2 and state.shape[0] not in (1, self._nb)):
            raise ValueError(
                f"{self.spec} has a state of {self._state_dim} floats "
                f"(qpos, qvel, act, randomised model positions), got {state.shape[-1] if state.ndim else 0}"
                f"{'' if self.num_envs is None else f' (shape {tuple(state.shape)}, batch {self._nb})'}: "
                "pass a 'state' entry recorded on this task"
            )
        state = np.broadcast_to(state.reshape(-1, self._state_dim), (self._nb, self._state_dim))
        rows = self._rows(with_reward=False)
        for i, env in enumerate(self._envs):
            physics = env.physics
            with physics.reset_context():
                if len(self._model_geom_ids):
                    physics.model.ptr.geom_pos[self._model_geom_ids] = state[i, self._physics_dim :].reshape(-1, 3)
                physics.set_state(state[i, : self._physics_dim])
            # A new episode for the suite's counters too; else, after a time limit, its next
            # step would reset the physics itself.
            env._reset_next_step, env._step_count = False, 0
            self._t[i] = 0
            self._fill(i, rows, env.task.get_observation(physics))
            rows["flags"][0, i, 0] = self._success_now(i)
        return self._emit(rows, with_reward=None)

    def render_frame(self, height: int = 240, width: int = 320, *, index: int = 0) -> np.ndarray:
        """An RGB ``[height, width, 3]`` uint8 frame of env ``index`` from camera ``camera_id``, for videos."""
        return self._physicses[index].render(height, width, camera_id=self.camera_id)
