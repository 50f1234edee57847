"""The keys every robozoo environment speaks, and their specs, built in one place.

Every env in :mod:`robozoo.envs` is a :class:`torchrl.envs.EnvBase` whose steps carry
the keys of DESIGN.md:

=====================  =====================================  ==========================================
key                    dtype / shape (after the batch dims)   meaning
=====================  =====================================  ==========================================
``observation``        float32 ``[D]``                        flat, what agents see
``pixels``             uint8 ``[C, H, W]`` (optional)         camera image
``eef_pose``           float32 ``[n_arms, 4, 4]``             end-effector pose per arm, world frame
``object_poses``       float32 ``[n_objects, 4, 4]``          pose per object (or target), world frame
``gripper``            float32 ``[n_arms, G]`` (optional)     gripper joint positions per arm
``subtask_signals``    bool ``[n_signals]``                   MimicGen-style subtask signals (e.g. grasp)
``state``              float64 ``[S]``                        simulator state, to reset a demo's step
``success``            bool ``[1]``                           task solved at this state
``action``             float32 ``[A]`` (int64 one-hot for     the command
                       discrete tasks)
``next/reward``        float32 ``[1]``
``next/done``,         bool ``[1]``                           ``done = terminated | truncated``
``next/terminated``,
``next/truncated``
=====================  =====================================  ==========================================

``success`` and the pose keys are observation entries, so they appear both at the root
(the current state) and under ``next`` (the state after the step), as TorchRL does with
every observation. The names behind the vectors (``subtask_names``, ``object_names``),
the task's ``language`` string and the ``env_args`` needed to rebuild the env are plain
attributes, written into demo files by :mod:`robozoo.replay.hdf5`.
"""

from __future__ import annotations

import math
import re
from typing import Any, Sequence

import torch
from tensordict import TensorDict, TensorDictBase, is_tensor_collection
from tensordict.utils import is_non_tensor
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = ["RobozooEnv", "EnvOptionError", "observation_index"]


class EnvOptionError(ValueError):
    """A bad env spec or option: the message names the bad value and the valid choices."""


class RobozooEnv(EnvBase):
    """Base class: stores the metadata attributes and builds the DESIGN.md specs.

    Subclasses set ``spec`` (the string given to :func:`robozoo.envs.make_env`), call
    :meth:`_build_specs` once in ``__init__``, and implement ``_reset``, ``_step`` and
    ``_set_seed`` as any TorchRL env does.
    """

    #: The spec string this env was made from, e.g. ``"zoo:reach-2dof"``.
    spec: str = ""
    #: Whether ``success`` means something for this task (it is ``False`` throughout otherwise).
    has_success: bool = True
    #: One sentence describing the task, stored with demos (MT3 retrieves by it).
    language: str = ""
    #: Names of the entries of ``subtask_signals``.
    subtask_names: tuple[str, ...] = ()
    #: Names of the entries of ``object_poses``.
    object_names: tuple[str, ...] = ()
    #: Names of the arms, in the order of ``eef_pose`` and ``gripper``.
    arm_names: tuple[str, ...] = ()
    #: The options given to :func:`make_env`; with ``spec`` they rebuild this env.
    options: dict[str, Any]
    #: Whether stepping a fresh, identically seeded copy through a run's actions puts it where the run was
    #: (how a resumed Trainer run restores its env, trainers/off_policy.py). ``False`` for a real robot:
    #: the arm cannot be rewound, and replaying would move it through every past action.
    replayable: bool = True

    def _build_specs(
        self,
        *,
        obs_dim: int,
        action_low: torch.Tensor | float | None = None,
        action_high: torch.Tensor | float | None = None,
        action_dim: int | None = None,
        num_discrete_actions: int | None = None,
        state_dim: int,
        gripper_dim: int = 0,
        pixels_shape: Sequence[int] | None = None,
    ) -> None:
        """Set observation, action, reward and done specs for the DESIGN.md keys.

        Args:
            obs_dim: length D of the flat float32 ``observation``.
            action_low, action_high, action_dim: a continuous box action in ``[low, high]^A``.
            num_discrete_actions: instead of a box, a discrete action with this many choices
                (TorchRL one-hot encoding, as DQN expects).
            state_dim: length S of the simulator ``state`` vector.
            gripper_dim: G, gripper joints per arm (0 leaves ``gripper`` out).
            pixels_shape: ``(C, H, W)`` of ``pixels``, or ``None`` for no camera.
        """
        B = tuple(self.batch_size)
        n_arms, n_obj, n_sig = len(self.arm_names), len(self.object_names), len(self.subtask_names)
        obs = {
            "observation": Unbounded(shape=(*B, obs_dim), dtype=torch.float32),
            "eef_pose": Unbounded(shape=(*B, n_arms, 4, 4), dtype=torch.float32),
            "object_poses": Unbounded(shape=(*B, n_obj, 4, 4), dtype=torch.float32),
            "subtask_signals": Binary(n=n_sig, shape=(*B, n_sig), dtype=torch.bool),
            "state": Unbounded(shape=(*B, state_dim), dtype=torch.float64),
            "success": Binary(n=1, shape=(*B, 1), dtype=torch.bool),
        }
        if gripper_dim:
            obs["gripper"] = Unbounded(shape=(*B, n_arms, gripper_dim), dtype=torch.float32)
        if pixels_shape is not None:
            obs["pixels"] = Bounded(0, 255, shape=(*B, *pixels_shape), dtype=torch.uint8)
        self.observation_spec = Composite(obs, shape=B)
        if num_discrete_actions is not None:
            from torchrl.data import OneHot

            self.action_spec = OneHot(num_discrete_actions, shape=(*B, num_discrete_actions), dtype=torch.int64)
        else:
            self.action_spec = Bounded(
                low=action_low, high=action_high, shape=(*B, action_dim), dtype=torch.float32
            )
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=torch.float32)
        flag = lambda: Categorical(2, shape=(*B, 1), dtype=torch.bool)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=B)

    def check_action(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The step's ``action``, checked against ``action_spec`` before anything moves.

        Every family's ``_step`` calls it first: a wrong shape (a ``[1, A]`` action on an
        unbatched env included) and a NaN/inf entry raise a ``ValueError`` naming what the env
        expected, instead of a bare numpy error or a silently clipped NaN.
        """
        action = tensordict._get_str("action", None)
        shape = self.__dict__.get("_action_shape")
        if shape is None:  # EnvBase's action_spec lookup costs more than a zoo arm's step: once
            shape = self.__dict__["_action_shape"] = self.action_spec.shape
        if action is None:
            raise ValueError(f"{self.spec}: the tensordict has no 'action'; expected shape {tuple(shape)}")
        if action.shape != shape:
            raise ValueError(f"{self.spec}: the action has shape {tuple(action.shape)}, expected {tuple(shape)} "
                             f"(batch {tuple(self.batch_size)} + {tuple(shape[len(self.batch_size):])}); "
                             "nothing was sent")
        # the sum of the entries (in float64) is finite iff every entry is: cheaper than torch.isfinite
        # at these sizes (a tensor op's dispatch is most of a zoo arm's step)
        if action.is_floating_point() and not math.isfinite(sum(action.reshape(-1).tolist())):
            raise ValueError(f"{self.spec}: the action has non-finite entries ({action.tolist()}): the policy "
                             "produced NaN/inf (check its loss and observations); nothing was sent")
        return action

    #: Set by subclasses whose ``_step`` returns every key in its spec's shape (so EnvBase's
    #: per-step processing has nothing to do): :meth:`step_and_maybe_reset` then takes the lean
    #: path below. Off by default, so other envs go through EnvBase unchanged.
    _lean_step: bool = False

    def step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """``EnvBase.step_and_maybe_reset`` (what TorchRL's Collector calls), leaner for the usual case.

        Written here because EnvBase's generic version walks and validates every key three
        times a step (``step``, ``step_mdp``, the done check): ~200 µs for robozoo's ~10 keys
        on a 2-core machine, more than a batch-of-one zoo arm's physics. Where this env opts
        in (``_lean_step``) and the input is a plain, unlocked ``TensorDict`` on the env's
        device with its batch size and no ``"_step"``/``"next"`` entries (and no compile,
        post-step-mdp hooks, native auto-reset or type checks), it does the same with the key
        lists TorchRL's own ``step_mdp`` precomputes: ``_step``, set ``"next"``, the next root
        (the root minus ``next``/reward/done/``_reset``, plus next's observation and done
        entries, in ``step_mdp``'s order), then ``maybe_reset``. Anything else goes through
        EnvBase. ``tests/test_batched_envs.py`` checks both give the same tensordicts.
        """
        if not (self._lean_step and self._lean_ok(tensordict)):
            return super().step_and_maybe_reset(tensordict)
        next_td = self._step_proc_data(self._step(tensordict))
        tensordict._set_str("next", next_td, validated=True, inplace=False, non_blocking=False)
        excluded, from_next = self._lean_keys
        out, tensor = {}, torch.Tensor
        for key, value in tensordict._tensordict.items():  # step_mdp's _exclude: keep, shallow-copy sub-tds
            if key not in excluded:
                out[key] = value if type(value) is tensor or not is_tensor_collection(value) else value.copy()
        entries = next_td._tensordict
        for key in from_next:  # step_mdp's _grab_and_place
            value = entries.get(key)
            if value is not None:
                if type(value) is not tensor:
                    if is_non_tensor(value):
                        value = value.clone()
                    if is_tensor_collection(value):
                        value = value.copy()
                out[key] = value
        tensordict_ = TensorDict._new_unsafe(out, batch_size=tensordict.batch_size, device=tensordict.device)
        return tensordict, self.maybe_reset(tensordict_)

    def _lean_ok(self, tensordict: TensorDictBase) -> bool:
        """Whether :meth:`step_and_maybe_reset` may take its lean path for this input."""
        if type(tensordict) is not TensorDict or tensordict.is_locked or tensordict._has_names():
            return False
        if tensordict.device != self.device or tensordict.batch_size != self.batch_size or self.run_type_checks:
            return False
        if "_step" in tensordict._tensordict or "next" in tensordict._tensordict:
            return False
        d = self.__dict__
        if d.get("_compiled_step_and_maybe_reset") is not None or d.get("_torchrl_native_autoreset", False):
            return False
        return self._post_step_mdp_hooks is None and self._lean_keys is not None

    @property
    def _lean_keys(self) -> tuple[frozenset, tuple[str, ...]] | None:
        """(root keys step_mdp drops, next keys it brings up), from TorchRL's own step_mdp; ``None`` if nested."""
        cache = self.__dict__.get("_cache")  # EnvBase's spec-derived cache, cleared when specs change
        if cache is not None and "_lean_keys" in cache:
            return cache["_lean_keys"]
        mdp = self._step_mdp
        flat = all(v is None for v in (*mdp.exclude_from_root.values(), *mdp.keys_from_next.values()))
        keys = (frozenset(mdp.exclude_from_root), tuple(mdp.keys_from_next)) if flat else None
        if self.is_spec_locked and self.__dict__.get("cache_specs", True):
            self.__dict__.setdefault("_cache", {})["_lean_keys"] = keys
        return keys

    def any_done(self, tensordict: TensorDictBase) -> bool:
        """``EnvBase.any_done``, reading a CPU ``done`` through numpy (a torch ``any`` costs ~15 µs)."""
        done = tensordict._get_str("done", default=None) if self._lean_step and self._simple_done else None
        if done is None or done.device.type != "cpu" or done.requires_grad:
            return super().any_done(tensordict)
        any_done = bool(done.numpy().any())
        if any_done:
            tensordict._set_str("_reset", done.clone(), validated=True, inplace=False, non_blocking=False)
        return any_done

    def env_args(self) -> dict[str, Any]:
        """What a demo file stores to rebuild this env: ``make_env(**env_args())`` does.

        Follows robomimic's ``env_args`` attribute (``env_name``, ``type``, ``env_kwargs``).
        """
        return {"env_name": self.spec, "type": "robozoo", "env_kwargs": dict(self.options)}

    def dataset_meta(self) -> dict[str, Any]:
        """Metadata the HDF5 writer stores beside the demos (names behind each vector)."""
        return {
            "env_args": self.env_args(),
            "language": self.language,
            "subtask_names": list(self.subtask_names),
            "object_names": list(self.object_names),
            "arm_names": list(self.arm_names),
        }

    def render_frame(self) -> "numpy.ndarray":  # noqa: F821
        """An RGB ``[H, W, 3]`` uint8 frame of the (first) env, for videos."""
        raise NotImplementedError(
            f"{type(self).__name__} cannot render: pass a rendering option when making it "
            "(see its docstring) or evaluate without video"
        )


#: robomimic's low-dim observation keys of a robot (robot0_eef_pos, robot0_right_eef_quat, ...).
ROBOMIMIC_ROBOT_KEYS = re.compile(r"robot\d+_((right|left)_)?(eef_pos|eef_quat|gripper_qpos)")


def observation_index(env, obs_keys: str) -> list[int] | None:
    """The ``observation`` entries ``obs_keys`` names (None: all), read from the env's ``observation_layout``:
    ``"robomimic"`` (robomimic's low-dim keys: each arm's ``eef_pos``, ``eef_quat``, ``gripper_qpos``, and the
    ``object-state``; an env without a named layout reads all), ``"all"``, or comma-separated layout names.

    Why robomimic's by default: its low-dim policies (the ones MimicGen's results are measured with)
    read these keys; robosuite's whole proprio-state adds joint velocities and accelerations, which
    spike to ~100 rad/s at contacts (on Square it made no measured difference, docs/RESULTS.md).
    """
    layout = dict(getattr(env, "observation_layout", None) or [])
    if obs_keys == "all" or (obs_keys == "robomimic" and not layout):
        return None
    if not layout:
        raise ValueError(f"obs_keys {obs_keys!r} needs an env with a named observation layout "
                         "(robosuite); pass 'all' (--obs-keys all)")
    if obs_keys == "robomimic":
        objects = dict(env.observation_groups).get("object-state", slice(0, 0))
        names = [n for n, sl in layout.items() if ROBOMIMIC_ROBOT_KEYS.fullmatch(n)
                 or objects.start <= sl.start < objects.stop]
    else:
        names = [n.strip() for n in obs_keys.split(",") if n.strip()]
        if unknown := [n for n in names if n not in layout]:
            raise ValueError(f"obs_keys names {unknown} not in the env's observation: expected "
                             f"some of {list(layout)}, or robomimic / all")
    if not names:
        raise ValueError(f"obs_keys {obs_keys!r} names no observation entry: expected robomimic, all, or some of "
                         f"{list(layout)}")
    return [i for n in names for i in range(layout[n].start, layout[n].stop)]
