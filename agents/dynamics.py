"""Learned dynamics models ``s, a -> s'`` for model-based RL (the MBRL thesis' GP, NN and SVR).

Every model follows one interface, :class:`DynamicsModel`:

- :meth:`~DynamicsModel.fit` takes a flat transitions TensorDict with ``observation``
  ``[N, D]``, ``action`` ``[N, A]`` and ``("next", "observation")`` ``[N, D]`` (what
  :func:`robozoo.replay.offline` and :func:`random_transitions` produce);
- :meth:`~DynamicsModel.predict` maps ``obs [..., D]``, ``action [..., A]`` to the mean
  next observation ``[..., D]`` and its standard deviation (or ``None`` where the model has
  no uncertainty, or ``with_std=False``).

The learned ones (:class:`LearnedDynamics`) regress the residual ``Δ = s' − s`` (Deisenroth & Rasmussen 2011, PILCO,
Sec. 2.1), on standardised inputs ``[s, a]`` and standardised outputs, with one output per
state dimension. Output dimensions whose residual is constant in the data (the target
position of a reaching task) are predicted as that constant and not regressed.
``input_dims`` restricts the state part of the input (e.g. to a zoo arm's joint angles,
``range(dof)``: its end effector is a function of them and its target never moves).

- :class:`GPDynamics`: exact GP regression, one independent GP per output dimension as one
  GPyTorch batch GP (``batch_shape=[D]``), ARD RBF or Matérn-5/2 kernel and a learned
  Gaussian noise, hyperparameters by Adam or L-BFGS on the exact marginal log-likelihood.
- :class:`NNDynamics`: an MLP, or a PETS-style ensemble of ``E`` MLPs (bootstrapped, with
  optional probabilistic heads; Chua et al. 2018) in one batched module.
- :class:`SVRDynamics`: scikit-learn's RBF ``SVR``, one per output dimension.
- :class:`ArmKinematicsDynamics`: the ideal one-step model of a zoo arm from its kinematics
  (no fitting), the oracle model the planners are tested with.
- :class:`JointLimitedDynamics`: a learned model fed the joint step the controller commands.
- :class:`ForwardKinematicsDynamics`: a joint model and a learned forward kinematics (an arm's structure).

:func:`make_dynamics` builds one by name (``"gp"``, ``"nn"``, ``"svr"``, ``"kinematics"``).

Why not torchrl's ``GPWorldModel``: docs/ARCHITECTURE.md ("Departures from DESIGN.md").

>>> import torch
>>> from tensordict import TensorDict
>>> g = torch.Generator().manual_seed(0)
>>> s, a = torch.rand(64, 2, generator=g), torch.rand(64, 1, generator=g) * 2 - 1
>>> data = TensorDict({"observation": s, "action": a, ("next", "observation"): s + 0.1 * a}, [64])
>>> model = make_dynamics("nn", hidden=(32,), steps=300, seed=0).fit(data)
>>> mean, std = model.predict(s[:3], a[:3])
>>> mean.shape, std is None
(torch.Size([3, 2]), True)
"""

from __future__ import annotations

import abc
import math
import warnings
from typing import Any, Callable, Literal, Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor, nn

from ..envs.zoo_arm import ArmKinematics
from .networks import EnsembleLinear

__all__ = [
    "DynamicsModel",
    "LearnedDynamics",
    "GPDynamics",
    "NNDynamics",
    "SVRDynamics",
    "ArmKinematicsDynamics",
    "JointLimitedDynamics",
    "ForwardKinematicsDynamics",
    "make_dynamics",
    "make_arm_dynamics",
    "DYNAMICS_MODELS",
    "random_transitions",
    "arm_transitions",
]

_KEYS = ("observation", "action", ("next", "observation"))


def _key_name(key: str | tuple[str, ...]) -> str:
    return key if isinstance(key, str) else "/".join(key)


class DynamicsModel(nn.Module, abc.ABC):
    """The one dynamics-model interface: ``fit(transitions)``, ``predict(obs, action)``.

    Attributes:
        obs_dim, action_dim: ``D`` and ``A``, set by :meth:`fit` (``None`` before).
    """

    #: the model's name in :data:`DYNAMICS_MODELS` (and error messages)
    name: str = "model"

    def __init__(self) -> None:
        super().__init__()
        self.obs_dim: int | None = None
        self.action_dim: int | None = None

    @property
    def fitted(self) -> bool:
        """Whether :meth:`fit` has run."""
        return self.obs_dim is not None

    @abc.abstractmethod
    def fit(self, transitions: TensorDictBase) -> "DynamicsModel":
        """Fit the model to flat transitions (batch ``[N]``: ``observation [N, D]``, ``action [N, A]``,
        ``("next", "observation") [N, D]``); returns ``self``."""

    @abc.abstractmethod
    def predict(self, obs: Tensor, action: Tensor, *, with_std: bool = True) -> tuple[Tensor, Tensor | None]:
        """Mean next observation ``[..., D]`` and its std ``[..., D]`` (or ``None``)."""

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        """The mean next observation (so the model is a module of a TensorDictModule)."""
        return self.predict(obs, action, with_std=False)[0]


class LearnedDynamics(DynamicsModel):
    """A regressor of ``(s[input_dims], a) → s' − s`` on standardised data (the GP, NN and SVR models).

    Subclasses implement :meth:`_fit` and :meth:`_predict` on standardised tensors; this base
    validates the data, standardises inputs ``x = [s[input_dims], a]`` and residuals
    ``Δ = s' − s``, drops constant output dimensions, and undoes the scaling.

    Args:
        input_dims: observation dimensions fed to the model (default: all). Every dimension
            is still predicted.

    Attributes:
        learned_dims: ``[D]`` bool, the output dimensions regressed (the others are constant).
    """

    def __init__(self, *, input_dims: Sequence[int] | None = None) -> None:
        super().__init__()
        self.input_dims = None if input_dims is None else [int(i) for i in input_dims]
        for buf in ("x_mean", "x_std", "y_mean", "y_std", "learned_dims"):
            self.register_buffer(buf, None)

    def fit(self, transitions: TensorDictBase) -> "DynamicsModel":
        """Fit the model to flat transitions (returns ``self``).

        Args:
            transitions: batch ``[N]`` with ``observation`` ``[N, D]``, ``action`` ``[N, A]``
                and ``("next", "observation")`` ``[N, D]``, float, finite.
        """
        obs, action, next_obs = _read_transitions(transitions, type(self).__name__)
        D, A = obs.shape[-1], action.shape[-1]
        dims = list(range(D)) if self.input_dims is None else self.input_dims
        if any(not 0 <= i < D for i in dims) or len(set(dims)) != len(dims) or not dims:
            raise ValueError(f"{type(self).__name__}: input_dims must be distinct indices in [0, {D}) "
                             f"(the observation has D={D} dims), got {self.input_dims}")
        self._dims = dims
        self.obs_dim = self.action_dim = None  # not fitted until the regression returns
        self.fit_map(torch.cat([obs[:, dims], action], -1), next_obs - obs)
        self.obs_dim, self.action_dim = D, A
        return self

    def fit_map(self, x: Tensor, y: Tensor) -> "LearnedDynamics":
        """Fit the regressor to a static map ``x [N, I] → y [N, K]`` (what :meth:`fit` does with ``x = [s, a]``,
        ``y = Δs``; :class:`ForwardKinematicsDynamics` fits joints → end effector with it): standardises both,
        drops constant outputs (predicted as that constant) and calls the model's ``_fit``. Returns ``self``."""
        x, y = x.double(), y.double()
        y_std = y.std(0) if len(y) > 1 else torch.zeros(y.shape[-1], dtype=y.dtype)
        learned = y_std > 1e-8 * (1.0 + y.abs().amax(0))  # constant residuals are not regressed
        x_std = x.std(0) if len(x) > 1 else torch.ones(x.shape[-1], dtype=x.dtype)
        self.x_mean, self.x_std = x.mean(0).float(), torch.where(x_std > 1e-12, x_std, 1.0).float()
        self.y_mean, self.y_std = y.mean(0).float(), torch.where(learned, y_std, 1.0).float()
        self.learned_dims = learned
        xn = ((x - self.x_mean.double()) / self.x_std.double()).float()
        yn = ((y - self.y_mean.double()) / self.y_std.double()).float()[:, learned]
        if learned.any():
            self._fit(xn, yn)
        return self

    def predict_map(self, x: Tensor, *, with_std: bool = True) -> tuple[Tensor, Tensor | None]:
        """The fitted map's mean ``y [M, K]`` and std (or ``None``) at ``x [M, I]`` (see :meth:`fit_map`)."""
        x = (x.float() - self.x_mean) / self.x_std
        y = self.y_mean.expand(len(x), -1).clone()
        std = torch.zeros_like(y) if with_std else None
        if self.learned_dims.any():
            with torch.no_grad():
                mean_n, std_n = self._predict(x, with_std)
            y[:, self.learned_dims] += mean_n * self.y_std[self.learned_dims]
            if std is not None and std_n is None:
                std = None
            elif std is not None:
                std[:, self.learned_dims] = std_n * self.y_std[self.learned_dims]
        return y, std

    def predict(self, obs: Tensor, action: Tensor, *, with_std: bool = True) -> tuple[Tensor, Tensor | None]:
        """Mean next observation ``[..., D]`` and its std ``[..., D]`` (or ``None``).

        Args:
            obs: ``[..., D]``.
            action: ``[..., A]``, the same leading dims as ``obs``.
            with_std: also return the predictive std (models without one return ``None``
                anyway); the planners pass ``False``, which is faster for the GP.
        """
        cls = type(self).__name__
        if not self.fitted:
            raise RuntimeError(f"{cls}.predict called before fit: call model.fit(transitions) with "
                               "observation, action and ('next', 'observation') first")
        if obs.shape[-1:] != (self.obs_dim,) or action.shape[-1:] != (self.action_dim,) or obs.shape[:-1] != action.shape[:-1]:
            raise ValueError(f"{cls}.predict: expected obs [..., {self.obs_dim}] and action [..., {self.action_dim}] with the "
                             f"same leading dims (the fitted sizes), got obs {list(obs.shape)} and action {list(action.shape)}")
        lead = obs.shape[:-1]
        s = obs.reshape(-1, self.obs_dim).float()
        delta, std = self.predict_map(torch.cat([s[:, self._dims], action.reshape(-1, self.action_dim).float()], -1),
                                      with_std=with_std)
        mean = (s + delta).reshape(*lead, self.obs_dim).to(obs.dtype)
        return mean, None if std is None else std.reshape(*lead, self.obs_dim).to(obs.dtype)

    # -- what a model implements -----------------------------------------------------------------
    @abc.abstractmethod
    def _fit(self, x: Tensor, y: Tensor) -> None:
        """Fit on standardised inputs ``x [N, I]`` and residuals ``y [N, D']`` (learned dims only)."""

    @abc.abstractmethod
    def _predict(self, x: Tensor, with_std: bool) -> tuple[Tensor, Tensor | None]:
        """Standardised residual mean ``[M, D']`` and std (or ``None``) for inputs ``x [M, I]``."""


def _read_transitions(td: TensorDictBase, who: str) -> tuple[Tensor, Tensor, Tensor]:
    """``(obs, action, next_obs)`` as float tensors, validated (keys, shapes, finiteness)."""
    if not isinstance(td, TensorDictBase):
        raise TypeError(f"{who}.fit expects a TensorDict of transitions, got {type(td).__name__}")
    out = []
    for key in _KEYS:
        v = td.get(key, None)
        if v is None:
            raise KeyError(f"{who}.fit: the transitions lack {_key_name(key)!r} (they have "
                           f"{sorted(_key_name(k) for k in td.keys(True, True))}); pass observation, action and "
                           "('next', 'observation'), e.g. robozoo.replay.offline's flat transitions")
        if not torch.is_floating_point(v) or v.dim() != 2:
            raise ValueError(f"{who}.fit: {_key_name(key)!r} must be a flat float tensor [N, dim], got "
                             f"{v.dtype} {list(v.shape)}; flatten episodes with td.reshape(-1)")
        out.append(v.detach().cpu())
    obs, action, next_obs = out
    if obs.shape != next_obs.shape or len(action) != len(obs):
        raise ValueError(f"{who}.fit: observation {list(obs.shape)}, ('next', 'observation') {list(next_obs.shape)} and "
                         f"action {list(action.shape)} must share N, and the observations their dim")
    if len(obs) < 2:
        raise ValueError(f"{who}.fit: needs at least 2 transitions, got {len(obs)}")
    for key, v in zip(_KEYS, out):
        bad = ~torch.isfinite(v).all(-1)
        if bad.any():
            rows = bad.nonzero().flatten()[:5].tolist()
            raise ValueError(f"{who}.fit: {_key_name(key)!r} has NaN/inf in {int(bad.sum())} of {len(v)} transitions "
                             f"(rows {rows}...); drop them first, e.g. td = td[torch.isfinite(td['{_key_name(key)}']).all(-1)]")
    return obs, action, next_obs


# -- Gaussian process ------------------------------------------------------------------------------
def _import_gpytorch():
    try:
        import gpytorch
    except ImportError as e:  # pragma: no cover - the project installs it
        raise ImportError("GPDynamics needs gpytorch: pip install torch==2.13.0 gpytorch") from e
    return gpytorch


def _kernel(kind: str, a: Tensor, b: Tensor) -> Tensor:
    """Unit-variance stationary kernel between length-scaled inputs ``a [D, M, I]``, ``b [D, N, I]``."""
    sq = torch.cdist(a, b).square()
    if kind == "rbf":
        return torch.exp(-0.5 * sq)
    r = math.sqrt(5.0) * sq.clamp_min(1e-30).sqrt()  # Matérn 5/2: (1 + √5 r + 5/3 r²) e^{−√5 r}
    return (1.0 + r + r.square() / 3.0) * torch.exp(-r)


class GPDynamics(LearnedDynamics):
    """Exact GP regression of each residual dimension (independent GPs, one GPyTorch batch GP).

    ``Δ_d ~ GP(c_d, σ_d² k(x, x'; ℓ_d)) + N(0, σ_{ε,d}²)`` with ARD length-scales ``ℓ_d``
    (one per input), fitted by maximising the exact marginal log-likelihood (Rasmussen &
    Williams 2006, eq. 5.8) with Adam or L-BFGS for a bounded number of iterations.

    Prediction: the mean is ``c_d + σ_d² k(x*, X) α_d`` with ``α_d = (K_d + σ_{ε,d}² I)^{-1}(y_d − c_d)``
    cached after the fit (one kernel matmul over all ``D`` GPs); the std, when asked for, is GPyTorch's
    predictive std (latent + noise) under ``fast_pred_var`` (LOVE).

    Args:
        kernel: ``"rbf"`` (squared exponential) or ``"matern52"``.
        iterations: optimiser iterations (Adam steps, or L-BFGS outer iterations of up to 20
            evaluations).
        optimizer: ``"adam"`` or ``"lbfgs"``.
        lr: the step size (default: 0.1 for Adam, 1.0 for L-BFGS).
        noise_floor: lower bound on the noise variance in standardised units (keeps the
            Cholesky of noise-free kinematics data well conditioned).
        hyper_subset: fit the hyperparameters on a random subset of at most this many points
            (the cost per iteration is ``O(D n³)``), then condition on all the data.
        dtype: of the hyperparameter fit (a fit that loses positive definiteness in float32 is
            redone in float64, with a warning).
            The cached ``α`` is always solved in float64.
        input_dims: see :class:`LearnedDynamics`.
        seed: for ``hyper_subset``.
    """

    name = "gp"

    def __init__(self, *, kernel: Literal["rbf", "matern52"] = "rbf", iterations: int = 100,
                 optimizer: Literal["adam", "lbfgs"] = "adam", lr: float | None = None, noise_floor: float = 1e-4,
                 hyper_subset: int | None = None, dtype: torch.dtype = torch.float32,
                 input_dims: Sequence[int] | None = None, seed: int = 0) -> None:
        super().__init__(input_dims=input_dims)
        if kernel not in ("rbf", "matern52"):
            raise ValueError(f"GPDynamics: kernel must be 'rbf' or 'matern52', got {kernel!r}")
        if optimizer not in ("adam", "lbfgs"):
            raise ValueError(f"GPDynamics: optimizer must be 'adam' or 'lbfgs', got {optimizer!r}")
        if iterations < 0 or noise_floor <= 0:
            raise ValueError(f"GPDynamics: iterations must be >= 0 and noise_floor > 0, got {iterations}, {noise_floor}")
        self.kernel, self.iterations, self.optimizer = kernel, int(iterations), optimizer
        self.lr = float(lr) if lr is not None else (0.1 if optimizer == "adam" else 1.0)
        self.noise_floor, self.hyper_subset, self.dtype, self.seed = float(noise_floor), hyper_subset, dtype, seed
        self.gp = None  # the GPyTorch model, built by fit
        self.fit_losses: list[float] = []
        for buf in ("_xs", "_alpha", "_ls", "_outputscale", "_const"):
            self.register_buffer(buf, None)

    def _make_gp(self, x: Tensor, y: Tensor):
        gpytorch = _import_gpytorch()
        D, I = y.shape[-1], x.shape[-1]
        batch = torch.Size([D])

        class _BatchGP(gpytorch.models.ExactGP):
            def __init__(self, train_x, train_y, likelihood, kernel):
                super().__init__(train_x, train_y, likelihood)
                self.mean_module = gpytorch.means.ConstantMean(batch_shape=batch)
                base = (gpytorch.kernels.RBFKernel(ard_num_dims=I, batch_shape=batch) if kernel == "rbf"
                        else gpytorch.kernels.MaternKernel(nu=2.5, ard_num_dims=I, batch_shape=batch))
                self.covar_module = gpytorch.kernels.ScaleKernel(base, batch_shape=batch)

            def forward(self, z):
                return gpytorch.distributions.MultivariateNormal(self.mean_module(z), self.covar_module(z))

        likelihood = gpytorch.likelihoods.GaussianLikelihood(
            batch_shape=batch, noise_constraint=gpytorch.constraints.GreaterThan(self.noise_floor))
        likelihood.noise = max(1e-2, 2 * self.noise_floor)
        return _BatchGP(x.expand(D, *x.shape), y.T.contiguous(), likelihood, self.kernel)

    def _fit_hyperparameters(self, x: Tensor, y: Tensor):
        """The GPyTorch batch GP with its hyperparameters fitted (on ``hyper_subset`` points at most)."""
        gpytorch = _import_gpytorch()
        n = len(x)
        xh, yh = x, y
        if self.hyper_subset is not None and n > self.hyper_subset:
            idx = torch.randperm(n, generator=torch.Generator().manual_seed(self.seed))[: self.hyper_subset]
            xh, yh = x[idx], y[idx]
        gp = self._make_gp(xh, yh).to(x.dtype)
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(gp.likelihood, gp)
        gp.train()
        self.fit_losses = []

        def closure():
            opt.zero_grad()
            loss = -mll(gp(*gp.train_inputs), gp.train_targets).sum()  # Σ_d −log p(y_d | X, θ_d) / n  (R&W eq. 5.8)
            loss.backward()
            return loss

        if self.optimizer == "adam":
            opt = torch.optim.Adam(gp.parameters(), lr=self.lr)
        else:
            opt = torch.optim.LBFGS(gp.parameters(), lr=self.lr, max_iter=20, line_search_fn="strong_wolfe")
        with gpytorch.settings.max_cholesky_size(10_000):  # exact Cholesky, never CG/Lanczos
            for _ in range(self.iterations):
                self.fit_losses.append(float(opt.step(closure).detach()))
        return gp

    def _fit(self, x: Tensor, y: Tensor) -> None:
        _import_gpytorch()
        from linear_operator.utils.errors import NotPSDError

        dtype = self.dtype
        try:
            gp = self._fit_hyperparameters(x.to(dtype), y.to(dtype))
        except NotPSDError:
            if dtype == torch.float64:
                raise
            warnings.warn("GPDynamics.fit: the float32 kernel matrix lost positive definiteness; refitting in float64",
                          RuntimeWarning, stacklevel=3)
            dtype = torch.float64
            gp = self._fit_hyperparameters(x.to(dtype), y.to(dtype))
        x, y = x.to(dtype), y.to(dtype)
        gp.set_train_data(x.expand(y.shape[-1], *x.shape), y.T.contiguous(), strict=False)
        gp.eval()
        self.gp = gp
        # cache α = (K + σ_ε² I)^{-1} (y − c) in float64 for the fast mean path
        with torch.no_grad():
            ls = gp.covar_module.base_kernel.lengthscale.double()  # [D', 1, I]
            os2 = gp.covar_module.outputscale.double()  # [D']
            noise = gp.likelihood.noise.double().reshape(-1)  # [D']
            c = gp.mean_module.constant.double().reshape(-1)  # [D']
            xs = x.double().unsqueeze(0) / ls
            K = os2[:, None, None] * _kernel(self.kernel, xs, xs)
            K.diagonal(dim1=-2, dim2=-1).add_(noise[:, None] + 1e-8)
            L, info = torch.linalg.cholesky_ex(K)
            if info.any():
                raise RuntimeError(f"GPDynamics.fit: the kernel matrix is not positive definite for output dims "
                                   f"{info.nonzero().flatten().tolist()}; raise noise_floor (now {self.noise_floor}) "
                                   "or remove duplicate transitions")
            alpha = torch.cholesky_solve((y.double().T - c[:, None]).unsqueeze(-1), L)
        self._xs, self._alpha, self._ls = xs.float(), alpha.float(), ls.float()
        self._outputscale, self._const = os2.float()[:, None, None], c.float()[:, None]

    def _predict(self, x: Tensor, with_std: bool) -> tuple[Tensor, Tensor | None]:
        ks = self._outputscale * _kernel(self.kernel, x.unsqueeze(0) / self._ls, self._xs)  # [D', M, n]
        mean = (ks @ self._alpha).squeeze(-1) + self._const  # [D', M]
        if not with_std:
            return mean.T, None
        gpytorch = _import_gpytorch()
        with gpytorch.settings.fast_pred_var(), gpytorch.settings.max_cholesky_size(10_000):
            xg = x.to(self.gp.train_targets.dtype)
            var = self.gp.likelihood(self.gp(xg.expand(mean.shape[0], *xg.shape))).variance  # latent + noise
        return mean.T, var.clamp_min(0).sqrt().float().T

    def hyperparameters(self) -> dict[str, Tensor]:
        """The fitted ``lengthscale [D', I]``, ``outputscale [D']``, ``noise [D']`` (standardised units)."""
        if self.gp is None:
            raise RuntimeError("GPDynamics.hyperparameters: call fit(transitions) first")
        return {"lengthscale": self._ls.squeeze(1), "outputscale": self._outputscale.flatten(),
                "noise": self.gp.likelihood.noise.detach().reshape(-1)}


# -- neural network (ensemble) ---------------------------------------------------------------------
class NNDynamics(LearnedDynamics):
    """An MLP residual model, or a PETS-style ensemble of ``E`` MLPs (Chua et al. 2018).

    The ``E`` members are one batched module (:class:`~robozoo.agents.networks.EnsembleLinear`,
    weights ``[E, in, out]``). With ``E > 1`` each member trains on its own bootstrap of the
    data; the prediction is the mean over members and the std their spread. With
    ``probabilistic=True`` each member outputs a Gaussian (mean, log-variance with PETS'
    learned soft bounds) trained by Gaussian NLL, and the std adds the mean aleatoric
    variance to the spread: ``σ² = mean_e σ_e² + var_e μ_e``.

    Args:
        hidden: hidden layer sizes.
        ensemble_size: ``E`` (1: a single MLP, no std unless ``probabilistic``).
        probabilistic: Gaussian heads (PETS' "PE" model).
        steps: Adam steps; batch_size: minibatch per member; lr, weight_decay: Adam's.
        bootstrap: resample the data per member (only with ``E > 1``).
        input_dims: see :class:`LearnedDynamics`.
        seed: initialisation, bootstraps and minibatches (drawn on the CPU: the same fit on every device).
        device: where the MLPs train (``"cuda"``: a GPU) and then predict, until the model is moved
            (``.to()``; torchrl's model-based env moves it to its own device); ``predict`` takes and
            returns CPU tensors, so a CPU planner can query a GPU model.
    """

    name = "nn"

    def __init__(self, *, hidden: Sequence[int] = (200, 200), ensemble_size: int = 1, probabilistic: bool = False,
                 steps: int = 2000, batch_size: int = 256, lr: float = 1e-3, weight_decay: float = 1e-5,
                 bootstrap: bool = True, input_dims: Sequence[int] | None = None, seed: int = 0,
                 device: str | torch.device = "cpu") -> None:
        super().__init__(input_dims=input_dims)
        self.device = torch.device(device)
        if ensemble_size < 1 or steps < 0 or batch_size < 1:
            raise ValueError(f"NNDynamics: ensemble_size and batch_size must be >= 1, steps >= 0; got "
                             f"{ensemble_size}, {batch_size}, {steps}")
        self.hidden, self.E, self.probabilistic = tuple(hidden), int(ensemble_size), probabilistic
        self.steps, self.batch_size, self.lr, self.weight_decay = steps, batch_size, lr, weight_decay
        self.bootstrap, self.seed = bootstrap, seed
        self.layers = nn.ModuleList()
        self.fit_losses: list[float] = []

    def _net(self, x: Tensor) -> tuple[Tensor, Tensor | None]:
        h = x
        for layer in self.layers[:-1]:
            h = torch.nn.functional.silu(layer(h))
        out = self.layers[-1](h)  # [E, B, D'] or [E, B, 2D']
        if not self.probabilistic:
            return out, None
        mean, logvar = out.chunk(2, -1)
        logvar = self.max_logvar - torch.nn.functional.softplus(self.max_logvar - logvar)  # PETS soft bounds
        logvar = self.min_logvar + torch.nn.functional.softplus(logvar - self.min_logvar)
        return mean, logvar

    def _fit(self, x: Tensor, y: Tensor) -> None:
        g = torch.Generator().manual_seed(self.seed)
        with torch.random.fork_rng():
            torch.manual_seed(self.seed)
            sizes = [x.shape[-1], *self.hidden, y.shape[-1] * (2 if self.probabilistic else 1)]
            layers = nn.ModuleList(EnsembleLinear(self.E, i, o) for i, o in zip(sizes[:-1], sizes[1:]))
        self.layers = layers.to(self.device)  # the standardisation buffers stay on the CPU
        if self.probabilistic:
            self.max_logvar = nn.Parameter(torch.full((y.shape[-1],), 0.5, device=self.device))
            self.min_logvar = nn.Parameter(torch.full((y.shape[-1],), -10.0, device=self.device))
        x, y = x.to(self.device), y.to(self.device)
        n = len(x)
        boot = (torch.randint(n, (self.E, n), generator=g) if self.E > 1 and self.bootstrap
                else torch.arange(n).expand(self.E, n))
        opt = torch.optim.Adam(self.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        self.train()
        self.fit_losses = []
        for _ in range(self.steps):
            idx = boot.gather(1, torch.randint(n, (self.E, min(self.batch_size, n)), generator=g)).to(self.device)
            mean, logvar = self._net(x[idx])  # idx: [E, B]
            target = y[idx]
            if logvar is None:
                loss = (mean - target).square().mean()
            else:  # Gaussian NLL + PETS' penalty keeping the log-variance bounds tight
                loss = (((mean - target).square() * torch.exp(-logvar) + logvar).mean()
                        + 0.01 * (self.max_logvar.sum() - self.min_logvar.sum()))
            opt.zero_grad()
            loss.backward()
            opt.step()
            self.fit_losses.append(loss.detach())
        self.fit_losses = torch.stack(self.fit_losses).tolist() if self.fit_losses else []  # one device sync
        self.eval()

    def _predict(self, x: Tensor, with_std: bool) -> tuple[Tensor, Tensor | None]:
        # the layers' device, not self.device: torchrl's ModelBasedEnvBase moves its world model to the env's
        mean, logvar = self._net(x.to(next(self.layers.parameters()).device))  # [E, M, D']
        mu = mean.mean(0)
        if not with_std or (self.E == 1 and logvar is None):
            return mu.to(x.device), None
        var = mean.var(0, unbiased=False) if self.E > 1 else torch.zeros_like(mu)
        if logvar is not None:
            var = var + logvar.exp().mean(0)
        return mu.to(x.device), var.sqrt().to(x.device)


# -- support vector regression ---------------------------------------------------------------------
class SVRDynamics(LearnedDynamics):
    """scikit-learn's ``SVR`` (RBF kernel), one per output dimension, on standardised data.

    Fitting is scikit-learn's (libsvm). Prediction is the fitted SVRs' own decision function
    evaluated in torch, all output dimensions in one kernel matrix::

        f_d(x) = Σ_i α_{d,i} exp(−γ ‖x − x_i‖²) + b_d      (α: ``dual_coef_``, b: ``intercept_``)

    over the training inputs ``x_i`` (each SVR's support vectors are a subset of them; the
    others get α = 0). It equals ``SVR.predict`` (tests/test_dynamics.py); the held-action
    search calls it ``R`` times per CMA-ES generation.

    Args:
        C, epsilon, gamma: ``sklearn.svm.SVR``'s (``epsilon`` in standardised output units).
        input_dims: see :class:`LearnedDynamics`.
    """

    name = "svr"

    def __init__(self, *, C: float = 10.0, epsilon: float = 0.01, gamma: float | str = "scale",
                 input_dims: Sequence[int] | None = None) -> None:
        super().__init__(input_dims=input_dims)
        self.C, self.epsilon, self.gamma = C, epsilon, gamma
        self.svrs: list[Any] = []

    def _fit(self, x: Tensor, y: Tensor) -> None:
        try:
            from sklearn.svm import SVR
        except ImportError as e:  # pragma: no cover - the project installs it
            raise ImportError("SVRDynamics needs scikit-learn: pip install torch==2.13.0 scikit-learn") from e
        xn = x.double().numpy()
        self.svrs = [SVR(kernel="rbf", C=self.C, epsilon=self.epsilon, gamma=self.gamma).fit(xn, y[:, d].double().numpy())
                     for d in range(y.shape[-1])]
        alpha = np.zeros((len(xn), len(self.svrs)))
        for d, svr in enumerate(self.svrs):
            alpha[svr.support_, d] = svr.dual_coef_[0]
        gammas = {float(svr._gamma) for svr in self.svrs}  # "scale" depends on x only: one γ for every dimension
        if len(gammas) != 1:  # pragma: no cover - gamma is one setting for every output
            raise RuntimeError(f"SVRDynamics: the output dimensions got different kernel widths {sorted(gammas)}")
        self._x, self._alpha = x.double(), torch.from_numpy(alpha)
        self._b = torch.tensor([float(svr.intercept_[0]) for svr in self.svrs], dtype=torch.float64)
        self._gamma = gammas.pop()

    def _predict(self, x: Tensor, with_std: bool) -> tuple[Tensor, Tensor | None]:
        k = torch.exp(-self._gamma * torch.cdist(x.double(), self._x).square())  # K(x, x_i)  [B, N]
        return (k @ self._alpha + self._b).float(), None  # f_d(x) = Σ_i α_{d,i} K(x, x_i) + b_d

    def predict_sklearn(self, x: Tensor) -> Tensor:
        """``SVR.predict`` per output dimension, in the model's standardised units (the reference for ``_predict``)."""
        xn = x.double().numpy()
        return torch.from_numpy(np.stack([s.predict(xn) for s in self.svrs], -1)).float()


# -- the ideal kinematic model of a zoo arm --------------------------------------------------------
class ArmKinematicsDynamics(DynamicsModel):
    """The ideal one-step model of a ``zoo:reach-<N>dof`` arm: no lag, no noise, no fitting.

    ``q' = clip(q + a·max_delta, low, high)``, ``eef' = fk(q')`` (:meth:`ArmKinematics.fk`),
    ``target' = target``, on the observation ``[q (N), eef (3), target (3)]``: the model a
    perfect learner of the commanded motion would find, not the simulator (whose servos lag).

    Args:
        arm: the arm's kinematics (an entry of :data:`robozoo.envs.zoo_arm.ARMS`).
        max_delta: the env's joint step for an action of 1 (rad).

    >>> from robozoo.envs.zoo_arm import ARMS
    >>> m = ArmKinematicsDynamics(ARMS["reach-2dof"], 0.15)
    >>> obs = torch.tensor([[1.5708, 0.0, 0.0, 0.0, 0.25, 0.0, 0.1, 0.1]])
    >>> (m.predict(obs, torch.zeros(1, 2))[0][0, 2:5].round(decimals=4) + 0.0).tolist()  # + 0.0: no -0.0
    [0.0, 0.0, 0.25]
    """

    name = "kinematics"

    def __init__(self, arm: ArmKinematics, max_delta: float) -> None:
        super().__init__()
        self.arm, self.max_delta = arm, float(max_delta)
        self.obs_dim, self.action_dim = arm.dof + 6, arm.dof
        self._low, self._high = torch.tensor(arm.low), torch.tensor(arm.high)

    def fit(self, transitions: TensorDictBase) -> "ArmKinematicsDynamics":
        """Nothing to fit: the model is the arm's kinematics (returns ``self``)."""
        return self

    def predict(self, obs: Tensor, action: Tensor, *, with_std: bool = True) -> tuple[Tensor, None]:
        n = self.arm.dof
        if obs.shape[-1:] != (self.obs_dim,) or action.shape[-1:] != (n,) or obs.shape[:-1] != action.shape[:-1]:
            raise ValueError(f"ArmKinematicsDynamics.predict: expected obs [..., {self.obs_dim}] and action [..., {n}] "
                             f"with the same leading dims, got {list(obs.shape)} and {list(action.shape)}")
        q = (obs[..., :n].double() + action.double().clamp(-1, 1) * self.max_delta).clamp(self._low, self._high)
        eef = torch.from_numpy(self.arm.fk(q.numpy())[..., :3, 3])
        return torch.cat([q, eef, obs[..., n + 3 :].double()], -1).to(obs.dtype), None



class JointLimitedDynamics(DynamicsModel):
    """A learned model fed the joint step the arm's controller actually commands (known joint limits).

    The zoo arms command ``q_ref = clip(q + clip(a, −1, 1)·max_delta, low, high)``, so an
    action that pushes a joint into its limit moves it less, or not at all. A smooth regressor
    (GP, MLP, SVR) of ``(q, a) → Δs`` rounds that kink off and predicts motion into the limit,
    and the planner then pushes against it for the rest of the episode. This wrapper gives the inner model the effective action
    ``a_eff = (clip(q + clip(a, −1, 1)·max_delta, low, high) − q) / max_delta`` when fitting
    and predicting; the joint range is the robot's spec, which analytic IK uses too.

    Args:
        model: the learned model (its ``input_dims`` should include the joints).
        low, high: joint limits ``[N]`` (rad); the joints are the observation's first ``N`` dims.
        max_delta: the joint step of an action of 1 (rad).
    """

    def __init__(self, model: DynamicsModel, low: Sequence[float], high: Sequence[float], max_delta: float) -> None:
        super().__init__()
        self.model, self.max_delta, self.input_dims = model, float(max_delta), model.input_dims
        self.name = model.name
        self.register_buffer("_low", torch.as_tensor(np.asarray(low), dtype=torch.float32))
        self.register_buffer("_high", torch.as_tensor(np.asarray(high), dtype=torch.float32))
        if self._low.shape != self._high.shape or self._low.dim() != 1 or not (self._low < self._high).all():
            raise ValueError(f"JointLimitedDynamics: low and high must be [N] with low < high, got {low} and {high}")

    def effective_action(self, obs: Tensor, action: Tensor) -> Tensor:
        """``a_eff`` (class docstring), the same shape as ``action``."""
        n = self._low.numel()
        if action.shape[-1] != n or obs.shape[-1] < n:
            raise ValueError(f"JointLimitedDynamics: expected {n} joints first in obs [..., D >= {n}] and action [..., {n}], "
                             f"got obs {list(obs.shape)} and action {list(action.shape)}")
        q = obs[..., :n].float()
        target = (q + action.float().clamp(-1, 1) * self.max_delta).clamp(self._low, self._high)
        return ((target - q) / self.max_delta).to(action.dtype)

    @property
    def fitted(self) -> bool:
        return self.model.fitted

    def fit(self, transitions: TensorDictBase) -> "JointLimitedDynamics":
        obs, action, _ = _read_transitions(transitions, type(self).__name__)
        td = transitions.select("observation", ("next", "observation")).set("action", self.effective_action(obs, action))
        self.model.fit(td)
        self.obs_dim, self.action_dim = self.model.obs_dim, self.model.action_dim
        return self

    def predict(self, obs: Tensor, action: Tensor, *, with_std: bool = True) -> tuple[Tensor, Tensor | None]:
        if not self.fitted:
            self.model.predict(obs, action, with_std=with_std)  # raises the inner model's "called before fit"
        return self.model.predict(obs, self.effective_action(obs, action), with_std=with_std)


class ForwardKinematicsDynamics(DynamicsModel):
    """A learned model with a serial arm's structure: the joints' motion, then a learned forward kinematics.

    ``q' = q + f(q, a)``  (``joints``: a learned model of the joints alone, ``(q, a) → Δq``)
    ``x' = g(q')``        (``fk``: a static regression of the end effector on the joints)
    and the observation's other dims (a reaching target) carry over unchanged.

    Why: the flat model (:class:`LearnedDynamics` on ``[q, a] → Δs``) regresses the end effector's
    step on ``2N`` inputs, although the end effector is a function of the ``N`` joints it arrives at.
    ``g`` is fitted on every distinct state in the data (each transition gives two), so the
    same data covers a space of half the dimension. Measured on the 4-DoF arm (870 transitions
    of the recipe's online phase, one-step error on the 1,310 steps of its 50 test episodes): the
    flat GP's end-effector error is 7.7 mm mean (6.5 median; 7.7 with 4× the hyperparameter
    steps), this model's 5.4 mm (3.7; 4.5 with 150 steps) — against a 10 mm success radius (docs/RESULTS.md).
    Nothing privileged: the kinematic chain is learned; only "the end effector is where the
    joints put it" is assumed, which the flat model's ``input_dims`` (joints only) assumes too.

    ``predict``'s std: the joints' std for ``q'``, and ``g``'s at the predicted ``q'`` for ``x'``
    (the joints' uncertainty is not propagated through ``g``).

    Args:
        joints: the joint model (fitted on the observation's first ``dof`` dims alone).
        fk: the end-effector regressor (fitted with :meth:`LearnedDynamics.fit_map`).
        dof: ``N``, the joints are the observation's first ``N`` dims.
        eef_dims: the observation dims that ``fk`` predicts (default: the three after the joints).

    >>> from robozoo.envs.zoo_arm import ARMS
    >>> data = arm_transitions(ARMS["reach-2dof"], 200, seed=0)
    >>> m = ForwardKinematicsDynamics(make_dynamics("gp", iterations=30), make_dynamics("gp", iterations=30), dof=2)
    >>> mean, std = m.fit(data).predict(data["observation"][:4], data["action"][:4])
    >>> bool((mean - data["next", "observation"][:4]).abs().max() < 0.02), list(std.shape)
    (True, [4, 8])
    """

    def __init__(self, joints: LearnedDynamics, fk: LearnedDynamics, *, dof: int,
                 eef_dims: Sequence[int] | None = None) -> None:
        super().__init__()
        self.joints, self.fk, self.dof = joints, fk, int(dof)
        self.eef_dims = list(range(self.dof, self.dof + 3)) if eef_dims is None else [int(i) for i in eef_dims]
        self.name, self.input_dims = joints.name, list(range(self.dof))
        if set(self.eef_dims) & set(self.input_dims) or len(set(self.eef_dims)) != len(self.eef_dims):
            raise ValueError(f"ForwardKinematicsDynamics: eef_dims must be distinct and not among the joints "
                             f"[0, {self.dof}), got {self.eef_dims}")

    def fit(self, transitions: TensorDictBase) -> "ForwardKinematicsDynamics":
        obs, action, next_obs = _read_transitions(transitions, type(self).__name__)
        n, D = self.dof, obs.shape[-1]
        if max(self.eef_dims) >= D or n >= D:
            raise ValueError(f"ForwardKinematicsDynamics: dof={n} joints and eef_dims {self.eef_dims} do not fit an "
                             f"observation of D={D} dims")
        rest = [i for i in range(D) if i >= n and i not in self.eef_dims]
        if rest and not torch.equal(obs[:, rest], next_obs[:, rest]):
            raise ValueError(f"ForwardKinematicsDynamics: observation dims {rest} (neither joints nor eef_dims) change "
                             "within a transition; this model carries them over unchanged, so it cannot predict them: "
                             "use the flat model (make_dynamics(name)) or name them in eef_dims")
        self.obs_dim = None
        self.joints.fit(TensorDict({"observation": obs[:, :n], "action": action,
                                    ("next", "observation"): next_obs[:, :n]}, [len(obs)]))
        states = torch.unique(torch.cat([obs, next_obs])[:, self.input_dims + self.eef_dims], dim=0)  # each state once
        self.fk.fit_map(states[:, :n], states[:, n:])
        self.obs_dim, self.action_dim = D, action.shape[-1]
        return self

    def predict(self, obs: Tensor, action: Tensor, *, with_std: bool = True) -> tuple[Tensor, Tensor | None]:
        if not self.fitted:
            raise RuntimeError("ForwardKinematicsDynamics.predict called before fit: call model.fit(transitions) first")
        n = self.dof
        if obs.shape[-1:] != (self.obs_dim,) or action.shape[-1:] != (self.action_dim,) or obs.shape[:-1] != action.shape[:-1]:
            raise ValueError(f"ForwardKinematicsDynamics.predict: expected obs [..., {self.obs_dim}] and action "
                             f"[..., {self.action_dim}] with the same leading dims, got {list(obs.shape)} and {list(action.shape)}")
        q, q_std = self.joints.predict(obs[..., :n], action, with_std=with_std)
        x, x_std = self.fk.predict_map(q.reshape(-1, n), with_std=with_std)
        mean = obs.clone()
        mean[..., :n], mean[..., self.eef_dims] = q, x.reshape(*obs.shape[:-1], -1).to(obs.dtype)
        if q_std is None or x_std is None:
            return mean, None
        std = torch.zeros_like(obs)
        std[..., :n], std[..., self.eef_dims] = q_std, x_std.reshape(*obs.shape[:-1], -1).to(obs.dtype)
        return mean, std


#: name -> class, for :func:`make_dynamics`
DYNAMICS_MODELS: dict[str, type[DynamicsModel]] = {
    "gp": GPDynamics,
    "nn": NNDynamics,
    "svr": SVRDynamics,
    "kinematics": ArmKinematicsDynamics,
}


def make_dynamics(name: str, **kwargs) -> DynamicsModel:
    """Build a dynamics model by name: ``"gp"``, ``"nn"``, ``"svr"`` (or ``"kinematics"``).

    Args:
        name: a key of :data:`DYNAMICS_MODELS`.
        **kwargs: the model's constructor arguments.

    >>> type(make_dynamics("gp", kernel="matern52")).__name__
    'GPDynamics'
    >>> make_dynamics("lstm")
    Traceback (most recent call last):
    ...
    KeyError: "unknown dynamics model 'lstm': choose one of ['gp', 'nn', 'svr', 'kinematics']"
    """
    if name not in DYNAMICS_MODELS:
        raise KeyError(f"unknown dynamics model {name!r}: choose one of {list(DYNAMICS_MODELS)}")
    return DYNAMICS_MODELS[name](**kwargs)


def make_arm_dynamics(name: str, arm: ArmKinematics, max_delta: float, *, learned_fk: bool = True,
                      joint_limits: bool = True, **kwargs) -> DynamicsModel:
    """The model a zoo arm's MBRL plans with (``recipes/mbrl_arm.py``): ``name``'s regressor on the joints and the action.

    Args:
        name: ``"gp"``, ``"nn"``, ``"svr"``, or ``"kinematics"`` (the ideal model; the other options are ignored).
        arm, max_delta: the arm's kinematics (its joint count and limits) and joint step.
        learned_fk: :class:`ForwardKinematicsDynamics` (a joint model and a learned forward kinematics, two
            regressors of ``name``); ``False``: the thesis' flat ``[q, a] → Δs`` regressor.
        joint_limits: wrap it in :class:`JointLimitedDynamics` (the known joint range).
        **kwargs: each regressor's constructor arguments.

    >>> from robozoo.envs.zoo_arm import ARMS
    >>> m = make_arm_dynamics("svr", ARMS["reach-2dof"], 0.15)
    >>> type(m).__name__, type(m.model).__name__, m.name, m.input_dims
    ('JointLimitedDynamics', 'ForwardKinematicsDynamics', 'svr', [0, 1])
    """
    if name == "kinematics":
        return make_dynamics("kinematics", arm=arm, max_delta=max_delta)
    model = (ForwardKinematicsDynamics(make_dynamics(name, **kwargs), make_dynamics(name, **kwargs), dof=arm.dof)
             if learned_fk else make_dynamics(name, input_dims=range(arm.dof), **kwargs))
    return JointLimitedDynamics(model, arm.low, arm.high, max_delta) if joint_limits else model


# -- data ------------------------------------------------------------------------------------------
def random_transitions(env, n: int, *, seed: int | None = None,
                       policy: Callable[[TensorDictBase], TensorDictBase] | None = None) -> TensorDict:
    """``n`` flat transitions of ``env`` under uniform random actions (motor babbling) or ``policy``.

    Args:
        env: a TorchRL env, unbatched or with one batch dim (batched envs fill ``n`` faster).
        n: number of transitions.
        seed: seeds the env and the action draws.
        policy: writes ``action`` (default: uniform over the action spec).

    Returns:
        batch ``[n]`` with ``observation``, ``action`` and ``next/{observation, reward, done, ...}``.
    """
    if seed is not None:
        env.set_seed(seed)
        torch.manual_seed(seed)
    B = int(np.prod(env.batch_size)) if len(env.batch_size) else 1
    steps = -(-n // B)
    td = env.rollout(steps, policy, break_when_any_done=False, auto_reset=True)
    flat = td.reshape(-1) if td.batch_dims > 1 else td
    keep = [k for k in ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"),
                        ("next", "applied_action")) if k in flat.keys(True)]  # applied: trainers.model_rows
    return flat.select(*keep)[:n].clone()


def arm_transitions(arm: ArmKinematics, n: int, *, max_delta: float = 0.15, seed: int = 0) -> TensorDict:
    """``n`` transitions of the ideal kinematic model (:class:`ArmKinematicsDynamics`) from uniform states.

    Joint angles and targets are uniform in the joint ranges (targets through forward
    kinematics), actions uniform in ``[-1, 1]``: a known function to fit and test on.

    >>> from robozoo.envs.zoo_arm import ARMS
    >>> arm_transitions(ARMS["reach-2dof"], 5)["next", "observation"].shape
    torch.Size([5, 8])
    """
    rng = np.random.default_rng(seed)
    q = rng.uniform(arm.low, arm.high, (n, arm.dof))
    target = arm.fk(rng.uniform(arm.low, arm.high, (n, arm.dof)))[:, :3, 3]
    obs = torch.from_numpy(np.concatenate([q, arm.fk(q)[:, :3, 3], target], -1)).float()
    action = torch.from_numpy(rng.uniform(-1, 1, (n, arm.dof))).float()
    nxt, _ = ArmKinematicsDynamics(arm, max_delta).predict(obs, action)
    return TensorDict({"observation": obs, "action": action, ("next", "observation"): nxt}, [n])
