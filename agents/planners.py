"""Action search on a learned model: CMA-ES behind TorchRL's planner interface (the MBRL thesis).

- :class:`DynamicsModelEnv`: a :class:`torchrl.envs.model_based.ModelBasedEnvBase` over a
  fitted :class:`~robozoo.agents.dynamics.DynamicsModel` and a reward function of the
  predicted observation (for the zoo arms, :class:`ArmReward`: minus the distance of the
  predicted end effector to the target). torchrl's ``CEMPlanner`` and ``MPPIPlanner`` run on
  it unchanged, as does :class:`CMAESPlanner`.
- :func:`cmaes_minimize` / :class:`BatchedCMAES`: (μ/μ_w, λ)-CMA-ES (Hansen 2016, "The
  CMA Evolution Strategy: A Tutorial", Fig. 6 / App. A), written in torch and batched over
  independent problems, so one planner call plans for every env of a batched env (and
  labels a whole set of states for :mod:`robozoo.trainers.distill`) with one model call per
  generation. The ``cma`` package (``backend="cma"``) runs the same search through pycma's
  ask/tell, one ``CMAEvolutionStrategy`` per problem stepped in lockstep; it is kept to
  check the torch version against and measured in ``benchmarks/mbrl_planning.py``.
- :class:`CMAESPlanner`: a :class:`torchrl.modules.planners.MPCPlannerBase`: searches the
  ``H·|A|`` action sequence maximising the predicted return over ``H`` steps (``H = 1``: the
  thesis' one-step search) and returns its first action.
- :class:`HeldActionPolicy`, :class:`ArmSearch`, :func:`make_arm_planner`: a zoo arm's search
  as the MBRL recipe runs it (one held action per plan, acted on for several steps).

>>> from robozoo.agents.dynamics import ArmKinematicsDynamics
>>> from robozoo.envs import make_env
>>> env = make_env("zoo:reach-2dof")
>>> model_env = DynamicsModelEnv.from_env(env, ArmKinematicsDynamics(env.arm, env.max_delta))
>>> planner = CMAESPlanner(model_env, planning_horizon=1, seed=0)
>>> planner(env.reset())["action"].shape
torch.Size([2])
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.model_based import ModelBasedEnvBase
from torchrl.modules.planners import MPCPlannerBase
from torchrl.modules.planners.common import _mask_post_done_reward, _planning_done_keys

from .dynamics import DynamicsModel

__all__ = [
    "HeldActionPolicy",
    "ArmReward",
    "arm_observation_slices",
    "DynamicsModelEnv",
    "BatchedCMAES",
    "cmaes_minimize",
    "CMAESPlanner",
    "ArmSearch",
    "make_arm_planner",
    "zero_value_estimator",
]


def arm_observation_slices(dof: int) -> dict[str, slice]:
    """Where ``q``, ``eef`` and ``target`` sit in a zoo arm's observation ``[q (N), eef (3), target (3)]``.

    >>> arm_observation_slices(2)
    {'q': slice(0, 2, None), 'eef': slice(2, 5, None), 'target': slice(5, 8, None)}
    """
    return {"q": slice(0, dof), "eef": slice(dof, dof + 3), "target": slice(dof + 3, dof + 6)}


class ArmReward(nn.Module):
    """The zoo arms' dense reward on a (predicted) observation: ``r = −‖eef − target‖`` ``[..., 1]``.

    Args:
        dof: the arm's number of joints ``N`` (the observation is ``[q, eef, target]``).

    >>> ArmReward(2)(torch.tensor([0.0, 0.0, 0.0, 0.3, 0.4, 0.0, 0.0, 0.0]))
    tensor([-0.5000])
    """

    def __init__(self, dof: int) -> None:
        super().__init__()
        s = arm_observation_slices(dof)
        self.dof, self.eef, self.target = dof, s["eef"], s["target"]

    def forward(self, observation: Tensor) -> Tensor:
        return -(observation[..., self.eef] - observation[..., self.target]).norm(dim=-1, keepdim=True)


class _ModelStep(nn.Module):
    """``(s, a) -> (ŝ', r(ŝ'))``: the world model of :class:`DynamicsModelEnv`."""

    def __init__(self, dynamics: DynamicsModel, reward_fn: Callable[[Tensor], Tensor]) -> None:
        super().__init__()
        self.dynamics, self.reward_fn = dynamics, reward_fn

    def forward(self, observation: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        next_obs = self.dynamics.predict(observation, action, with_std=False)[0]
        return next_obs, self.reward_fn(next_obs)


class DynamicsModelEnv(ModelBasedEnvBase):
    """A TorchRL model-based env: a fitted dynamics model plus a reward of the predicted observation.

    The env is stateless in TorchRL's sense (any batch size, not batch-locked), as
    ``MPCPlannerBase`` requires: ``step`` maps ``observation``, ``action`` to
    ``next/observation`` (the model's mean prediction) and ``next/reward``; ``done`` stays
    false (planners score the full horizon). :meth:`imagine` is the same computation on
    plain tensors, without TorchRL's per-step TensorDict work, which :class:`CMAESPlanner` uses.

    Args:
        dynamics: a fitted :class:`~robozoo.agents.dynamics.DynamicsModel`.
        reward_fn: maps a predicted observation ``[..., D]`` to a reward ``[..., 1]``.
        action_low, action_high: the action box (a scalar or ``[A]``); default ``[-1, 1]``.
        reset_observations: ``[K, D]`` observations :meth:`reset` draws from when not given one.
        device: the env's device.

    Keyword Args:
        observation_dim, action_dim: default: the fitted model's ``D`` and ``A``.
    """

    def __init__(self, dynamics: DynamicsModel, reward_fn: Callable[[Tensor], Tensor], *,
                 observation_dim: int | None = None, action_dim: int | None = None,
                 action_low: float | Tensor = -1.0, action_high: float | Tensor = 1.0,
                 reset_observations: Tensor | None = None, device: str = "cpu") -> None:
        if not isinstance(dynamics, DynamicsModel):
            raise TypeError(f"DynamicsModelEnv: dynamics must be a robozoo DynamicsModel, got {type(dynamics).__name__}")
        if not dynamics.fitted:
            raise RuntimeError(f"DynamicsModelEnv: the {type(dynamics).__name__} is not fitted; call dynamics.fit(transitions) first")
        D = dynamics.obs_dim if observation_dim is None else observation_dim
        A = dynamics.action_dim if action_dim is None else action_dim
        if (D, A) != (dynamics.obs_dim, dynamics.action_dim):
            raise ValueError(f"DynamicsModelEnv: the model was fitted on observation dim {dynamics.obs_dim} and action dim "
                             f"{dynamics.action_dim}, but observation_dim={D}, action_dim={A} were asked for; refit the model "
                             "on transitions of this env")
        step = _ModelStep(dynamics, reward_fn)
        super().__init__(TensorDictModule(step, in_keys=["observation", "action"], out_keys=["observation", "reward"]),
                         device=device)
        self.dynamics, self.reward_fn = dynamics, reward_fn
        self.observation_spec = Composite(observation=Unbounded((D,), device=device), device=device)
        self.action_spec = Bounded(action_low, action_high, (A,), device=device)
        self.reward_spec = Unbounded((1,), device=device)
        self.reset_observations = reset_observations

    @classmethod
    def from_env(cls, env: EnvBase, dynamics: DynamicsModel, reward_fn: Callable[[Tensor], Tensor] | None = None,
                 **kwargs) -> "DynamicsModelEnv":
        """The model env of a real ``env``: its action box, and for a zoo arm :class:`ArmReward` by default.

        Args:
            env: the env the model imitates (its ``action_spec`` bounds are copied).
            dynamics: a fitted model of ``env`` (or :class:`~robozoo.agents.dynamics.ArmKinematicsDynamics`).
            reward_fn: default ``ArmReward(env.arm.dof)`` for a ``zoo:reach-<N>dof`` env.
        """
        if reward_fn is None:
            arm = getattr(env, "arm", None)
            if arm is None:
                raise ValueError(f"DynamicsModelEnv.from_env: no default reward for {getattr(env, 'spec', type(env).__name__)!r} "
                                 "(only the zoo arms have one); pass reward_fn=<predicted observation -> reward [..., 1]>")
            reward_fn = ArmReward(arm.dof)
        spec = env.action_spec
        low, high = spec.space.low.reshape(-1, spec.shape[-1])[0], spec.space.high.reshape(-1, spec.shape[-1])[0]
        D = env.observation_spec["observation"].shape[-1]
        return cls(dynamics, reward_fn, observation_dim=D, action_dim=spec.shape[-1], action_low=low, action_high=high,
                   device=str(env.device), **kwargs)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        obs = None if tensordict is None else tensordict.get("observation", None)
        if obs is None:
            if self.reset_observations is None:
                raise RuntimeError("DynamicsModelEnv.reset: pass a tensordict with 'observation' (the state to imagine "
                                   "from), or build the env with reset_observations=<[K, D] tensor> to draw from")
            shape = tensordict.batch_size if tensordict is not None else self.batch_size
            idx = torch.randint(len(self.reset_observations), tuple(shape))
            obs = self.reset_observations[idx]
        return TensorDict({"observation": obs.clone()}, obs.shape[:-1], device=self.device)

    def imagine(self, observation: Tensor, actions: Tensor) -> Tensor:
        """Predicted rewards ``[..., H]`` of action sequences ``actions [..., H, A]`` from ``observation [..., D]``.

        The same as ``rollout`` of this env (mean predictions, no termination), on plain tensors.
        """
        rewards = []
        obs = observation
        for t in range(actions.shape[-2]):
            obs = self.dynamics.predict(obs, actions[..., t, :], with_std=False)[0]
            rewards.append(self.reward_fn(obs)[..., 0])
        return torch.stack(rewards, -1)


# -- CMA-ES ----------------------------------------------------------------------------------------
class BatchedCMAES:
    """(μ/μ_w, λ)-CMA-ES on ``B`` independent problems of dimension ``n`` (Hansen 2016, App. A).

    Sampling ``x_k = m + σ B D z_k``, weighted recombination of the best ``μ = ⌊λ/2⌋``,
    cumulative step-size adaptation and rank-one + rank-μ covariance updates with the
    tutorial's default constants (Hansen 2016, Table 1; ``c_m = 1``). Minimises.

    Args:
        mean: ``[B, n]`` initial means.
        sigma: initial step size (scalar or ``[B]``).
        population: ``λ`` (default ``4 + ⌊3 ln n⌋``).
        generator: RNG of the samples.
    """

    def __init__(self, mean: Tensor, sigma: float | Tensor, *, population: int | None = None,
                 generator: torch.Generator | None = None) -> None:
        if mean.dim() != 2:
            raise ValueError(f"BatchedCMAES: mean must be [B, n], got {list(mean.shape)}")
        B, n = mean.shape
        dt, dev = mean.dtype, mean.device
        lam = population if population is not None else 4 + int(3 * math.log(n))
        if lam < 2:
            raise ValueError(f"BatchedCMAES: population (λ) must be >= 2, got {lam}")
        mu = lam // 2
        w = math.log((lam + 1) / 2) - torch.log(torch.arange(1, mu + 1, dtype=dt, device=dev))
        self.weights = w / w.sum()
        self.mu_eff = float(1.0 / self.weights.square().sum())
        me = self.mu_eff
        self.c_sigma = (me + 2) / (n + me + 5)
        self.d_sigma = 1 + 2 * max(0.0, math.sqrt((me - 1) / (n + 1)) - 1) + self.c_sigma
        self.c_c = (4 + me / n) / (n + 4 + 2 * me / n)
        self.c_1 = 2 / ((n + 1.3) ** 2 + me)
        self.c_mu = min(1 - self.c_1, 2 * (me - 2 + 1 / me) / ((n + 2) ** 2 + me))
        self.chi_n = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n**2))  # E‖N(0, I)‖
        self.n, self.lam, self.mu, self.generator = n, lam, mu, generator
        self.mean = mean.clone()
        self.sigma = torch.as_tensor(sigma, dtype=dt, device=dev).expand(B).clone()
        self.C = torch.eye(n, dtype=dt, device=dev).expand(B, n, n).clone()
        self.Bm = self.C.clone()  # eigenvectors of C
        self.Dv = torch.ones(B, n, dtype=dt, device=dev)  # sqrt of its eigenvalues
        self.p_sigma = torch.zeros(B, n, dtype=dt, device=dev)
        self.p_c = torch.zeros(B, n, dtype=dt, device=dev)
        self.generation = 0
        self._y: Tensor | None = None

    def ask(self) -> Tensor:
        """``λ`` candidates per problem, ``[B, λ, n]``."""
        B = self.mean.shape[0]
        z = torch.randn(B, self.lam, self.n, dtype=self.mean.dtype, device=self.mean.device, generator=self.generator)
        self._y = (z * self.Dv[:, None]) @ self.Bm.transpose(-1, -2)  # y = B D z ~ N(0, C)
        return self.mean[:, None] + self.sigma[:, None, None] * self._y

    def tell(self, fitness: Tensor) -> None:
        """Update from the fitness ``[B, λ]`` (lower is better) of the last :meth:`ask`."""
        if self._y is None:
            raise RuntimeError("BatchedCMAES.tell called before ask")
        n, w = self.n, self.weights
        order = fitness.argsort(-1)[:, : self.mu]
        y_sel = self._y.gather(1, order[..., None].expand(-1, -1, n))  # [B, μ, n], best first
        y_w = (w[None, :, None] * y_sel).sum(1)  # Σ w_i y_{i:λ}
        self.mean = self.mean + self.sigma[:, None] * y_w
        c_inv_half_yw = ((y_w[:, None] @ self.Bm).squeeze(1) / self.Dv)[:, None] @ self.Bm.transpose(-1, -2)  # C^{-1/2} y_w
        cs, cc, c1, cmu = self.c_sigma, self.c_c, self.c_1, self.c_mu
        self.p_sigma = (1 - cs) * self.p_sigma + math.sqrt(cs * (2 - cs) * self.mu_eff) * c_inv_half_yw.squeeze(1)
        ps_norm = self.p_sigma.norm(dim=-1)
        self.generation += 1
        h_sigma = (ps_norm / math.sqrt(1 - (1 - cs) ** (2 * self.generation)) < (1.4 + 2 / (n + 1)) * self.chi_n).to(w.dtype)
        self.p_c = (1 - cc) * self.p_c + h_sigma[:, None] * math.sqrt(cc * (2 - cc) * self.mu_eff) * y_w
        rank_mu = torch.einsum("k,bki,bkj->bij", w, y_sel, y_sel)
        delta_h = ((1 - h_sigma) * cc * (2 - cc))[:, None, None]
        self.C = ((1 - c1 - cmu) * self.C + c1 * (self.p_c[:, :, None] * self.p_c[:, None, :] + delta_h * self.C)
                  + cmu * rank_mu)
        self.sigma = self.sigma * torch.exp((cs / self.d_sigma) * (ps_norm / self.chi_n - 1))
        self.C = 0.5 * (self.C + self.C.transpose(-1, -2))
        evals, self.Bm = torch.linalg.eigh(self.C)
        self.Dv = evals.clamp_min(1e-20).sqrt()
        self._y = None

    def spread(self) -> Tensor:
        """``σ · max sqrt(eig C)`` ``[B]``: the largest standard deviation of the search distribution."""
        return self.sigma * self.Dv.amax(-1)


def cmaes_minimize(fn: Callable[[Tensor], Tensor], mean: Tensor, sigma: float = 0.5, *, low: Tensor | float | None = None,
                   high: Tensor | float | None = None, population: int | None = None, generations: int = 50,
                   tol: float = 0.0, bound_penalty: float = 1.0, generator: torch.Generator | None = None
                   ) -> tuple[Tensor, Tensor]:
    """Minimise a batched function with :class:`BatchedCMAES`; returns the best point found.

    Box constraints: candidates are evaluated at their projection ``clip(x)`` plus
    ``bound_penalty · ‖x − clip(x)‖²`` (the distribution keeps its unprojected samples), and
    the returned point is the best projected candidate.

    Args:
        fn: ``x [B, λ, n] -> f [B, λ]`` (lower is better).
        mean: ``[B, n]`` start.
        sigma: initial step size.
        low, high: optional box (scalars or ``[n]``).
        population: ``λ``; generations: the budget.
        tol: stop early once every problem's :meth:`~BatchedCMAES.spread` is below ``tol``.
        generator: RNG of the samples.

    Returns:
        ``(x_best [B, n], f_best [B])``.

    >>> fn = lambda x: ((x - torch.tensor([0.3, -0.2])) ** 2).sum(-1)
    >>> x, f = cmaes_minimize(fn, torch.zeros(1, 2), 0.5, generations=60, generator=torch.Generator().manual_seed(0))
    >>> torch.allclose(x, torch.tensor([[0.3, -0.2]]), atol=1e-4)
    True
    """
    es = BatchedCMAES(mean, sigma, population=population, generator=generator)
    B = mean.shape[0]
    best_x, best_f = mean.clone(), torch.full((B,), math.inf, dtype=mean.dtype, device=mean.device)
    for _ in range(generations):
        x = es.ask()
        xc = x if low is None and high is None else x.clamp(low, high)
        f = fn(xc)
        if f.shape != x.shape[:2]:
            raise ValueError(f"cmaes_minimize: fn must map [B, λ, n] = {list(x.shape)} to [B, λ], got {list(f.shape)}")
        es.tell(f + bound_penalty * (x - xc).square().sum(-1) if xc is not x else f)
        fmin, imin = f.min(-1)
        better = fmin < best_f
        best_f = torch.where(better, fmin, best_f)
        best_x = torch.where(better[:, None], xc[torch.arange(B), imin], best_x)
        if tol > 0 and bool((es.spread() < tol).all()):
            break
    return best_x, best_f


def _cma_package_minimize(fn: Callable[[Tensor], Tensor], mean: Tensor, sigma: float, *, low: Tensor, high: Tensor,
                          population: int | None, generations: int, tol: float, seed: int) -> tuple[Tensor, Tensor]:
    """As :func:`cmaes_minimize`, with pycma (``cma.CMAEvolutionStrategy``), one per problem, in lockstep."""
    try:
        import cma
    except ImportError as e:  # pragma: no cover - the project installs it
        raise ImportError("CMAESPlanner(backend='cma') needs the cma package: pip install torch==2.13.0 cma") from e
    B, n = mean.shape
    opts = {"bounds": [low.tolist(), high.tolist()], "maxiter": generations, "verbose": -9, "seed": seed + 1,
            "tolx": max(tol, 1e-11), "tolfun": 0.0, "tolflatfitness": 10**9}
    if population is not None:
        opts["popsize"] = population
    if n == 1:  # pycma refuses one-dimensional problems
        raise ValueError("CMAESPlanner(backend='cma'): pycma needs a search dimension >= 2; use backend='torch'")
    ess = [cma.CMAEvolutionStrategy(mean[b].double().numpy(), sigma, dict(opts)) for b in range(B)]
    for _ in range(generations):
        active = [b for b in range(B) if not ess[b].stop()]
        if not active:
            break
        xs = [np.asarray(ess[b].ask()) for b in active]
        x = torch.from_numpy(np.stack(xs)).to(mean.dtype)  # [B', λ, n], inside the bounds (pycma repairs)
        f = fn(x, torch.tensor(active))
        for i, b in enumerate(active):
            ess[b].tell(list(xs[i]), f[i].double().tolist())
    best = torch.from_numpy(np.stack([np.asarray(es.result.xbest if es.result.xbest is not None else es.mean) for es in ess]))
    fbest = torch.tensor([es.result.fbest if es.result.fbest is not None else math.inf for es in ess])
    return best.to(mean.dtype), fbest.to(mean.dtype)


class CMAESPlanner(MPCPlannerBase):
    """MPC by CMA-ES over ``H``-step action sequences on a model-based env (the MBRL thesis' action search).

    Each call searches ``a_{1:H} ∈ [low, high]^{H·|A|}`` maximising the predicted return
    ``Σ_t r(ŝ_t)`` (rewards after a predicted ``done`` are ignored, as torchrl's CEM and MPPI
    do) and writes the first action. A batched input (``[*B]``) plans every state at once.

    Args:
        env: the model env, a :class:`DynamicsModelEnv` (fast path: :meth:`DynamicsModelEnv.imagine`)
            or any stateless TorchRL env, stepped with ``rollout`` like torchrl's planners.
        planning_horizon: ``H`` (1: one-step search).
        optim_steps: CMA-ES generations per action.
        population: ``λ`` candidates per generation (default 32).
        sigma: initial step size in action units (the mean starts at the box centre).
        tol: stop early once the search distribution is narrower than this (action units).
        backend: ``"torch"`` (:func:`cmaes_minimize`) or ``"cma"`` (pycma).
        escape_steps: ``R > 0`` turns on the stall escape (torch backend, :class:`DynamicsModelEnv`):
            where the best ``H``-step plan predicts no progress (its first reward is not above
            the current state's by ``escape_tol``), search again for one action *held* for ``R``
            steps, scored by the predicted return over those ``R`` steps, and take it. A greedy
            step on −distance stalls against joint limits (the straight Cartesian path leaves
            the joint box); a held joint-space step is a straight line in joint space, so the
            search sees configurations up to ``R · max_delta`` away and walks around the limit.
            The held path is scored by its best predicted reward (closest approach), less
            ``escape_tol`` per step so that sooner wins. It costs ``R`` model calls per
            generation, but only on stalled states.
        escape_tol: the progress (reward units: metres for the arms) below which a step counts as stalled.
        restarts: IPOP-CMA-ES (Auger & Hansen 2005) for the held-action search: rows whose best held path
            still predicts a closest approach below ``restart_below`` are searched again, up to this many
            times, each from a uniformly random mean with twice the previous population; the best plan over
            all runs is kept. 0: one search.
        restart_below: the predicted reward a held plan must reach to need no restart (the arms: ``-tolerance``).
        restart_gain: ``g``: restart only rows whose plan is short *and* predicts a closest approach less
            than ``g`` above the current state's reward — a stall, where another basin may do better. A
            plan that still makes progress is acted on and the search runs again from where it leads,
            so far states, which no single held path reaches, cost one search instead of ``1 + restarts``.
            ``None``: restart every short row (IPOP as such).
        use_rollout: score with ``env.rollout`` even on a :class:`DynamicsModelEnv`.
        seed: seeds the search (``None``: torch's global RNG).
        reward_key, action_key: as for torchrl's planners.
    """

    def __init__(self, env: EnvBase, planning_horizon: int = 1, optim_steps: int = 15, population: int | None = 32, *,
                 sigma: float = 0.5, tol: float = 1e-3, backend: Literal["torch", "cma"] = "torch", use_rollout: bool = False,
                 escape_steps: int = 0, escape_tol: float = 1e-3, escape_when: Literal["stalled", "always"] = "stalled",
                 restarts: int = 0, restart_below: float | None = None, restart_gain: float | None = None,
                 seed: int | None = None, reward_key: NestedKey = ("next", "reward"), action_key: NestedKey = "action") -> None:
        super().__init__(env=env, action_key=action_key)
        if planning_horizon < 1 or optim_steps < 1:
            raise ValueError(f"CMAESPlanner: planning_horizon and optim_steps must be >= 1, got {planning_horizon}, {optim_steps}")
        if backend not in ("torch", "cma"):
            raise ValueError(f"CMAESPlanner: backend must be 'torch' or 'cma', got {backend!r}")
        self.planning_horizon, self.optim_steps, self.population = planning_horizon, optim_steps, population
        self.sigma, self.tol, self.backend, self.reward_key = sigma, tol, backend, reward_key
        self.use_rollout = use_rollout or not isinstance(env, DynamicsModelEnv)
        if escape_steps < 0 or (escape_steps and (self.use_rollout or backend != "torch")):
            raise ValueError("CMAESPlanner: escape_steps must be >= 0 and needs the torch backend on a DynamicsModelEnv, got "
                             f"escape_steps={escape_steps}, backend={backend!r}, rollout scoring={self.use_rollout}")
        self.escape_steps, self.escape_tol, self.escape_when = escape_steps, escape_tol, escape_when
        if restarts < 0 or (restarts and restart_below is None):
            raise ValueError(f"CMAESPlanner: restarts must be >= 0 and need restart_below (the reward a plan must reach), "
                             f"got restarts={restarts}, restart_below={restart_below}")
        self.restarts, self.restart_below, self.restart_gain = restarts, restart_below, restart_gain
        self.restarted = 0  # held searches run again by the IPOP restarts (a diagnostic)
        self.seed = seed
        self.generator = None if seed is None else torch.Generator().manual_seed(seed)
        self._calls = 0
        self.escapes = 0  # stalled states re-planned with the held-action search (a diagnostic)
        if self.action_spec.shape.numel() != self.action_spec.shape[-1]:
            raise ValueError(f"CMAESPlanner: expects a flat action spec [A], got {list(self.action_spec.shape)}")
        low, high = self.action_spec.space.low, self.action_spec.space.high
        H = planning_horizon
        self.register_buffer("_low", low.float().repeat(H))
        self.register_buffer("_high", high.float().repeat(H))

    def loop_state(self) -> dict:
        """What a resumed run needs to plan as the uninterrupted one would: the search's RNG and call count."""
        return {"generator": None if self.generator is None else self.generator.get_state(), "calls": self._calls,
                "restarted": self.restarted, "escapes": self.escapes}

    def load_loop_state(self, state: dict) -> None:
        if state["generator"] is not None:
            self.generator.set_state(state["generator"])
        self._calls, self.restarted, self.escapes = state["calls"], state["restarted"], state["escapes"]

    def _returns(self, obs: Tensor, x: Tensor) -> Tensor:
        """Predicted return ``[B, λ]`` of the flat candidates ``x [B, λ, H·A]`` from ``obs [B, D]``."""
        B, lam, _ = x.shape
        actions = x.reshape(B, lam, self.planning_horizon, -1)
        obs = obs[:, None].expand(B, lam, obs.shape[-1])
        if not self.use_rollout:
            return self.env.imagine(obs, actions).sum(-1)
        td = TensorDict({"observation": obs}, [B, lam], device=obs.device)
        steps = iter(range(self.planning_horizon))

        def policy(tensordict: TensorDictBase) -> TensorDictBase:  # rollout passes a TensorDict to this argument name
            return tensordict.set(self.env.action_key, actions[..., next(steps), :])

        out = self.env.rollout(self.planning_horizon, policy, auto_reset=False, tensordict=td, break_when_any_done=False)
        reward = _mask_post_done_reward(out, reward_key=self.reward_key, done_key=_planning_done_keys(self.env), time_dim=2)
        return reward.sum((-2, -1))

    def planning(self, tensordict: TensorDictBase) -> Tensor:
        obs = tensordict.get("observation")
        lead = obs.shape[:-1]
        obs = obs.reshape(-1, obs.shape[-1])
        B = obs.shape[0]
        n = self._low.numel()
        mean = ((self._low + self._high) / 2).expand(B, n)
        A = n // self.planning_horizon
        self.last_hold = torch.ones(B, dtype=torch.int64)  # steps the returned action is meant for (held search: its closest approach)
        with torch.no_grad():
            if self.escape_steps and self.escape_when == "always":  # the one-step search's answer would be discarded
                x = self._escape(obs, mean[:, :A], stalled=torch.ones(B, dtype=torch.bool))
            elif self.backend == "torch":
                x, _ = cmaes_minimize(lambda c: -self._returns(obs, c), mean, self.sigma, low=self._low, high=self._high,
                                      population=self.population, generations=self.optim_steps, tol=self.tol,
                                      generator=self.generator)
            else:
                seed = (self.seed if self.seed is not None else int(torch.randint(2**30, ()))) + self._calls
                x, _ = _cma_package_minimize(lambda c, idx: -self._returns(obs[idx], c), mean, self.sigma, low=self._low,
                                             high=self._high, population=self.population, generations=self.optim_steps,
                                             tol=self.tol, seed=seed)
            x = x[:, :A]
            if self.escape_steps and self.escape_when == "stalled":
                x = self._escape(obs, x)
        self._calls += 1
        return x.reshape(*lead, A).to(self.action_spec.dtype)

    def _escape(self, obs: Tensor, action: Tensor, stalled: Tensor | None = None) -> Tensor:
        """Re-plan stalled rows with one action held for ``escape_steps`` steps (see the class docstring)."""
        env, R = self.env, self.escape_steps
        if stalled is None:
            now = env.reward_fn(obs)[..., 0]
            first = env.imagine(obs, action[:, None])[..., 0]  # the chosen first step's predicted reward
            stalled = first <= now + self.escape_tol
        if not bool(stalled.any()):
            return action
        idx = stalled.nonzero().squeeze(-1)
        A = action.shape[-1]
        low, high = self._low[:A], self._high[:A]

        def held_path(c: Tensor, rows: Tensor = idx) -> Tensor:  # c [b, λ, A] -> reward along the path, less escape_tol a step [b, λ, R]
            o = obs[rows][:, None].expand(len(rows), c.shape[1], obs.shape[-1])
            r = env.imagine(o, c[:, :, None].expand(*c.shape[:2], R, A))
            return r - self.escape_tol * torch.arange(1, R + 1, dtype=r.dtype)

        mean = ((low + high) / 2).expand(len(idx), A)
        # score: the path's closest approach, sooner preferred
        held, f = cmaes_minimize(lambda c: -held_path(c).max(-1).values, mean, self.sigma, low=low, high=high,
                                 population=self.population, generations=self.optim_steps, tol=self.tol,
                                 generator=self.generator)
        population = self.population or 32
        if self.restarts and self.restart_gain is not None:  # the reward now, where --restart-gain measures progress from
            now = env.reward_fn(obs[idx])[..., 0]
        for _ in range(self.restarts):  # IPOP: again where the plan falls short, from anywhere, with 2x the population
            short = -f < self.restart_below
            if self.restart_gain is not None:  # ... and only where it stalls (see restart_gain)
                short &= -f < now + self.restart_gain
            short = short.nonzero().squeeze(-1)
            if not len(short):
                break
            population *= 2
            sub = idx[short]
            start = low + (high - low) * torch.rand(len(sub), A, generator=self.generator, dtype=mean.dtype)
            again, f_again = cmaes_minimize(lambda c, sub=sub: -held_path(c, sub).max(-1).values, start, self.sigma,
                                            low=low, high=high, population=population, generations=self.optim_steps,
                                            tol=self.tol, generator=self.generator)
            better = f_again < f[short]
            held[short[better]], f[short[better]] = again[better], f_again[better]
            self.restarted += len(sub)
        self.escapes += len(idx)
        action = action.clone()
        action[idx] = held
        self.last_hold[idx] = held_path(held[:, None]).squeeze(1).argmax(-1) + 1  # the step of closest approach
        return action


class HeldActionPolicy(nn.Module):
    """Acts on a held-action plan until its predicted closest approach, then plans again.

    The held-action search (:class:`CMAESPlanner` with ``escape_steps``) plans one action held
    for ``R`` steps and knows the step ``j*`` at which the model predicts the closest approach
    (``planner.last_hold``). Re-planning at every step repeats that search ``j*`` times along
    the same straight joint-space line; this policy keeps the action for ``min(j*, max_hold)``
    steps instead and plans again sooner where an episode starts (``is_init``, written by
    torchrl's ``InitTracker``), so noise is still corrected every ``max_hold`` steps at the latest.
    ``max_hold = 1`` is plain MPC (a plan per step).

    Args:
        planner: a :class:`CMAESPlanner` (it sets ``last_hold`` on every call).
        max_hold: the most steps one plan is acted on.
        init_key: the episode-start flag; rows without a plan are planned for anyway.
    """

    def __init__(self, planner: "CMAESPlanner", max_hold: int = 5, *, init_key: NestedKey = "is_init") -> None:
        super().__init__()
        if max_hold < 1:
            raise ValueError(f"HeldActionPolicy: max_hold must be >= 1, got {max_hold}")
        self.planner, self.max_hold, self.init_key = planner, int(max_hold), init_key
        self.action_key = planner.action_key
        self._action: Tensor | None = None
        self._left: Tensor | None = None
        self.plans = 0  # rows planned (a diagnostic: plans / actions is the re-planning rate)

    def loop_state(self) -> dict:
        """The plans being acted on (a resumed run continues them) and the planner's :meth:`CMAESPlanner.loop_state`."""
        clone = lambda t: None if t is None else t.clone()  # noqa: E731  (they are changed in place as it acts)
        return {"action": clone(self._action), "left": clone(self._left), "plans": self.plans,
                "planner": self.planner.loop_state()}

    def load_loop_state(self, state: dict) -> None:
        clone = lambda t: None if t is None else t.clone()  # noqa: E731
        self._action, self._left, self.plans = clone(state["action"]), clone(state["left"]), state["plans"]
        self.planner.load_loop_state(state["planner"])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        lead = obs.shape[:-1]
        B = int(np.prod(lead)) if lead else 1
        A = self.planner.action_spec.shape[-1]
        if self._action is None or self._action.shape[0] != B:
            self._action, self._left = torch.zeros(B, A), torch.zeros(B, dtype=torch.int64)
        init = tensordict.get(self.init_key, None)
        need = self._left <= 0
        if init is not None:
            need = need | init.reshape(B).bool()
        if bool(need.any()):
            idx = need.nonzero().squeeze(-1)
            flat = tensordict.reshape(-1) if lead else tensordict.unsqueeze(0)
            planned = self.planner.planning(flat[idx])
            self._action[idx] = planned.reshape(len(idx), A).float()
            self._left[idx] = self.planner.last_hold.clamp(max=self.max_hold)
            self.plans += len(idx)
        self._left -= 1
        return tensordict.set(self.action_key, self._action.reshape(*lead, A).to(self.planner.action_spec.dtype))


def zero_value_estimator(observation_dim: int, *, gamma: float = 1.0, lmbda: float = 1.0):
    """torchrl's ``TDLambdaEstimator`` on ``V ≡ 0``: MPPI then weighs candidates by their predicted return alone
    (torchrl's ``MPPIPlanner`` needs an advantage module; a model-based arm task has no learnt value)."""
    from torchrl.modules import ValueOperator
    from torchrl.objectives.value import TDLambdaEstimator

    zero = nn.Linear(observation_dim, 1)
    nn.init.zeros_(zero.weight)
    nn.init.zeros_(zero.bias)
    return TDLambdaEstimator(gamma=gamma, lmbda=lmbda, value_network=ValueOperator(zero, in_keys=["observation"]))


@dataclass(frozen=True)
class ArmSearch:
    """The action search of a zoo arm's MBRL agent (:func:`make_arm_planner`); recipes/mbrl_arm.py's flags."""

    planner: Literal["cmaes", "cem", "mppi"] = "cmaes"
    """action search on the model (cem/mppi: torchrl's planners on the same model env)"""
    hold_steps: int | None = None
    """R, steps the searched action is held for; None: enough to cross the widest joint range at full speed"""
    max_hold: int = 8
    """the most steps one held-action plan is acted on before planning again (HeldActionPolicy); 1: every step"""
    horizon: int = 1
    """H, action-sequence length of the search (CEM/MPPI need H >= 1 too)"""
    optim_steps: int = 10
    """search iterations per action (CMA-ES generations, CEM/MPPI steps)"""
    population: int = 16
    """candidates per iteration"""
    sigma: float = 1.0
    """CMA-ES's initial step size (action units; the box is [-1, 1])"""
    escape_tol: float = 1e-4
    """the held path's score is its closest predicted approach less this per step (metres), so sooner wins ties"""
    restarts: int = 2
    """IPOP-CMA-ES restarts of a held search whose plan does not predict reaching the target (2x population each;
    ideal model 95 -> 99.5 %, GP 3-DoF 87 -> 94 %: docs/RESULTS.md, "MBRL")"""
    restart_gain: float | None = None
    """restart only where the short plan also gains less than this (metres) on the current distance (a stall);
    None: wherever it is short"""


def make_arm_planner(env: EnvBase, model_env: DynamicsModelEnv, search: ArmSearch = ArmSearch(), *, seed: int = 0):
    """The action search ``search`` of a zoo arm's MBRL agent on ``model_env``.

    ``cmaes``: CMA-ES over one action held for ``R = hold_steps`` steps, scored by the held
    path's closest predicted approach, acted on for up to ``max_hold`` steps
    (:class:`HeldActionPolicy`); ``cem`` / ``mppi``: torchrl's planners on the same model env
    (MPPI with ``V ≡ 0``).

    Returns:
        ``(acting, planner)``: the policy that acts, and the planner that labels states (distillation).
    """
    s = search
    if s.planner == "cmaes":
        arm = env.arm
        hold = s.hold_steps if s.hold_steps is not None else math.ceil(max(arm.high - arm.low) / env.max_delta)
        planner = CMAESPlanner(model_env, planning_horizon=s.horizon, optim_steps=s.optim_steps, population=s.population,
                               sigma=s.sigma, escape_steps=hold, escape_tol=s.escape_tol,
                               escape_when="always" if hold else "stalled", seed=seed,
                               restarts=s.restarts, restart_below=-env.tolerance if s.restarts else None,
                               restart_gain=s.restart_gain)
        return (HeldActionPolicy(planner, s.max_hold) if hold and s.max_hold > 1 else planner), planner
    from torchrl.modules.planners import CEMPlanner, MPPIPlanner

    top_k = max(2, s.population // 8)
    if s.planner == "cem":
        planner = CEMPlanner(model_env, planning_horizon=s.horizon, optim_steps=s.optim_steps,
                             num_candidates=s.population, top_k=top_k)
    elif s.planner == "mppi":
        value = zero_value_estimator(env.observation_spec["observation"].shape[-1])  # V = 0: the predicted return alone
        planner = MPPIPlanner(model_env, value, temperature=50.0, planning_horizon=s.horizon, optim_steps=s.optim_steps,
                              num_candidates=s.population, top_k=top_k)
    else:
        raise ValueError(f"make_arm_planner: planner must be 'cmaes', 'cem' or 'mppi', got {s.planner!r}")
    return planner, planner
