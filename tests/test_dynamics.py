"""Dynamics models (GP, NN, SVR): fitting the zoo arm's one-step dynamics, the interface, errors."""

import math

import pytest
import torch
from tensordict import TensorDict

from robozoo.agents.dynamics import (
    ArmKinematicsDynamics,
    DynamicsModel,
    GPDynamics,
    NNDynamics,
    SVRDynamics,
    arm_transitions,
    make_dynamics,
    random_transitions,
)
from robozoo.envs import make_env
from robozoo.envs.zoo_arm import ARMS

torch.set_num_threads(1)

ARM = ARMS["reach-2dof"]
N = ARM.dof  # observation [q (2), eef (3), target (3)]
TRAIN = arm_transitions(ARM, 250, seed=0)
TEST = arm_transitions(ARM, 200, seed=1)
# The joint angles are the inputs that matter: the end effector is fk(q), the target never moves.
SETTINGS = {
    "gp": dict(iterations=60, input_dims=range(N)),
    "nn": dict(hidden=(64, 64), steps=1500, input_dims=range(N), seed=0),
    "svr": dict(input_dims=range(N)),
}


@pytest.fixture(scope="module")
def fitted():
    return {name: make_dynamics(name, **kw).fit(TRAIN) for name, kw in SETTINGS.items()}


def _errors(model, data):
    mean, std = model.predict(data["observation"], data["action"])
    err = mean - data["next", "observation"]
    return err, std


@pytest.mark.parametrize("name", list(SETTINGS))
def test_fits_arm_one_step_dynamics(fitted, name):
    """250 uniform transitions of the 2-DoF arm's kinematics; 200 held-out ones.

    Stated accuracy: next end effector within 3 mm on average (the arm reaches 0.25 m; one
    step moves it up to ~5 cm), next joint angles within 0.02 rad RMS, and the target
    (a constant residual) exact.
    """
    err, _ = _errors(fitted[name], TEST)
    eef_err = err[:, N : N + 3].norm(dim=-1)
    assert eef_err.mean() < 3e-3, f"{name}: mean eef error {eef_err.mean():.4f} m"
    assert err[:, :N].square().mean().sqrt() < 0.02
    assert err[:, N + 3 :].abs().max() < 1e-6  # the target is predicted as the constant it is
    # at least 4x better than predicting no motion (mean eef step ~17 mm)
    still = (TEST["observation"] - TEST["next", "observation"])[:, N : N + 3].norm(dim=-1)
    assert eef_err.mean() < 0.25 * still.mean()


def test_residual_dims_and_shapes(fitted):
    gp = fitted["gp"]
    # the 2-DoF arm is planar in y-z: eef x (dim 2) and the target (dims 5-7) never change
    assert gp.learned_dims.tolist() == [True, True, False, True, True, False, False, False]
    obs = TEST["observation"][:12].reshape(3, 4, -1)
    mean, std = gp.predict(obs, TEST["action"][:12].reshape(3, 4, -1))
    assert mean.shape == std.shape == (3, 4, 8)
    mean_fast, none = gp.predict(obs, TEST["action"][:12].reshape(3, 4, -1), with_std=False)
    assert none is None and torch.equal(mean, mean_fast)
    assert gp(obs, TEST["action"][:12].reshape(3, 4, -1)).shape == (3, 4, 8)  # module call = mean


def test_gp_mean_matches_gpytorch_posterior(fitted):
    """The cached-α mean path is GPyTorch's posterior mean; the std is positive and grows off the data."""
    gp = fitted["gp"]
    x = torch.cat([TEST["observation"][:, :N], TEST["action"]], -1)
    x = (x - gp.x_mean) / gp.x_std
    mean_fast, _ = gp._predict(x, with_std=False)
    with torch.no_grad():
        post = gp.gp(x.expand(int(gp.learned_dims.sum()), *x.shape))
    assert torch.allclose(mean_fast, post.mean.T, atol=1e-3)
    _, std_in = gp.predict(TEST["observation"], TEST["action"])
    far = TEST["observation"].clone()
    far[:, :N] += 3.0  # joint angles far outside the data
    _, std_far = gp.predict(far, TEST["action"])
    assert (std_in[:, gp.learned_dims] > 0).all()
    assert std_far[:, N + 1].mean() > 5 * std_in[:, N + 1].mean()
    hp = gp.hyperparameters()
    assert hp["lengthscale"].shape == (4, N + N) and (hp["noise"] >= gp.noise_floor).all()


def test_gp_matern_and_lbfgs():
    small = arm_transitions(ARM, 120, seed=2)
    for kw in (dict(kernel="matern52", iterations=40), dict(optimizer="lbfgs", iterations=5, dtype=torch.float64)):
        model = GPDynamics(input_dims=range(N), **kw).fit(small)
        err, _ = _errors(model, TEST)
        assert err[:, N : N + 3].norm(dim=-1).mean() < 8e-3, kw
        assert model.fit_losses[-1] < model.fit_losses[0]


def test_nn_ensemble_std():
    model = NNDynamics(hidden=(32, 32), ensemble_size=3, probabilistic=True, steps=600, input_dims=range(N), seed=0)
    model.fit(TRAIN)
    err, std = _errors(model, TEST)
    assert std is not None and (std[:, model.learned_dims] > 0).all()
    assert err[:, N : N + 3].norm(dim=-1).mean() < 2e-2  # a short budget (600 steps): coarse, but a model
    assert model.layers[0].weight.shape[0] == 3  # E stacked members
    plain = NNDynamics(hidden=(16,), steps=5).fit(TRAIN)
    assert plain.predict(TEST["observation"], TEST["action"])[1] is None  # one deterministic MLP: no std


def test_fits_real_env_transitions():
    """GP on motor babbling in the simulated arm (servo lag and hidden velocities included)."""
    env = make_env("zoo:reach-2dof", num_envs=20)
    train = random_transitions(env, 300, seed=0)
    test = random_transitions(env, 200, seed=1)
    assert train["observation"].shape == (300, 8) and train["action"].shape == (300, 2)
    model = GPDynamics(iterations=50, input_dims=range(N)).fit(train)
    err, _ = _errors(model, test)
    assert err[:, N : N + 3].norm(dim=-1).mean() < 5e-3


def test_kinematics_model_is_the_arm():
    model = make_dynamics("kinematics", arm=ARM, max_delta=0.15)
    err, std = _errors(model, TEST)
    assert std is None and err.abs().max() < 1e-6
    assert model.fit(TRAIN) is model


# -- errors ----------------------------------------------------------------------------------------
def test_unknown_model_name():
    with pytest.raises(KeyError, match=r"unknown dynamics model 'pilco'.*\['gp', 'nn', 'svr'"):
        make_dynamics("pilco")


@pytest.mark.parametrize("cls", [GPDynamics, NNDynamics, SVRDynamics])
def test_predict_before_fit(cls):
    with pytest.raises(RuntimeError, match=r"before fit: call model.fit\(transitions\)"):
        cls().predict(torch.zeros(3, 8), torch.zeros(3, 2))


def test_shape_mismatch(fitted):
    for name, model in fitted.items():
        with pytest.raises(ValueError, match=r"expected obs \[\.\.\., 8\] and action \[\.\.\., 2\]"):
            model.predict(torch.zeros(3, 7), torch.zeros(3, 2))
        with pytest.raises(ValueError, match="same leading dims"):
            model.predict(torch.zeros(3, 8), torch.zeros(4, 2))


def test_bad_transitions():
    model = NNDynamics(steps=1)
    bad = TRAIN[:20].clone()
    bad["next", "observation"][3, 1] = math.nan
    with pytest.raises(ValueError, match=r"'next/observation' has NaN/inf in 1 of 20 transitions \(rows \[3\]"):
        model.fit(bad)
    with pytest.raises(KeyError, match=r"lack 'action'.*observation, action and \('next', 'observation'\)"):
        model.fit(TRAIN.exclude("action"))
    with pytest.raises(ValueError, match=r"flat float tensor \[N, dim\].*reshape\(-1\)"):
        model.fit(TensorDict({k: v.reshape(10, 25, -1) for k, v in TRAIN.items(True, True)}, [10, 25]))
    with pytest.raises(ValueError, match=r"must share N"):
        model.fit(TensorDict({"observation": torch.zeros(5, 8), "action": torch.zeros(5, 2),
                              ("next", "observation"): torch.zeros(5, 7)}, [5]))
    with pytest.raises(ValueError, match=r"input_dims must be distinct indices in \[0, 8\)"):
        NNDynamics(steps=1, input_dims=[0, 9]).fit(TRAIN)
    with pytest.raises(ValueError, match="kernel must be 'rbf' or 'matern52'"):
        GPDynamics(kernel="linear")
    assert issubclass(GPDynamics, DynamicsModel) and ArmKinematicsDynamics(ARM, 0.15).fitted


def test_svr_torch_prediction_is_sklearns(fitted):
    """The torch decision function (one kernel matrix for every output) equals SVR.predict."""
    model = fitted["svr"]
    x = torch.randn(300, model.x_mean.shape[0])
    ours, _ = model._predict(x, with_std=False)
    assert torch.allclose(ours, model.predict_sklearn(x), atol=1e-5)


def test_joint_limited_model_learns_the_stop_at_a_limit():
    """Pushing a joint into its limit does not move it; the wrapped GP predicts that, the raw GP rounds it off."""
    import numpy as np

    from robozoo.agents.dynamics import JointLimitedDynamics

    wrapped = JointLimitedDynamics(make_dynamics("gp", **SETTINGS["gp"]), ARM.low, ARM.high, 0.15)
    eff = wrapped.effective_action(torch.tensor([[ARM.high[0] - 0.05, 0.0]]), torch.tensor([[1.0, -2.0]]))
    assert torch.allclose(eff, torch.tensor([[0.05 / 0.15, -1.0]]), atol=1e-5)  # stopped by the limit; clipped to [-1, 1]
    # 250 more transitions from states on the base joint's limits, where the stop matters
    rng = np.random.default_rng(3)
    q = np.stack([rng.choice([ARM.low[0], ARM.high[0]], 250), rng.uniform(ARM.low[1], ARM.high[1], 250)], -1)
    target = ARM.fk(rng.uniform(ARM.low, ARM.high, (250, N)))[:, :3, 3]
    obs = torch.from_numpy(np.concatenate([q, ARM.fk(q)[:, :3, 3], target], -1)).float()
    action = torch.from_numpy(rng.uniform(-1, 1, (250, N))).float()
    edge = TensorDict({"observation": obs, "action": action,
                       ("next", "observation"): ArmKinematicsDynamics(ARM, 0.15).predict(obs, action)[0]}, [250])
    train = torch.cat([TRAIN, edge])
    wrapped.fit(train)
    raw = make_dynamics("gp", **SETTINGS["gp"]).fit(train)
    push = torch.zeros(50, N)
    push[:, 0] = torch.where(obs[:50, 0] > 1.0, 1.0, -1.0)  # into the limit
    moved = {name: (m.predict(obs[:50], push)[0][:, 0] - obs[:50, 0]).abs() for name, m in (("wrapped", wrapped), ("raw", raw))}
    assert moved["wrapped"].max() < 2e-3, moved["wrapped"].max()  # rad; a free step is 0.15
    assert moved["raw"].mean() > 3 * moved["wrapped"].mean()
    assert wrapped.name == "gp" and wrapped.fitted


def test_learned_forward_kinematics_beats_the_flat_gp_on_the_same_data():
    """On the 4-DoF arm the flat GP regresses the end effector's step on 8 inputs; the learned-FK model's end
    effector is a 4-input map of the joints it arrives at, fitted on every state: several times more accurate."""
    from robozoo.agents.dynamics import ForwardKinematicsDynamics, make_arm_dynamics

    arm = ARMS["reach-4dof"]
    train, test = arm_transitions(arm, 200, seed=0), arm_transitions(arm, 300, seed=1)
    err = {}
    for learned_fk in (False, True):
        m = make_arm_dynamics("gp", arm, 0.15, learned_fk=learned_fk, iterations=50).fit(train)
        mean, std = m.predict(test["observation"], test["action"])
        err[learned_fk] = (mean[:, 4:7] - test["next", "observation"][:, 4:7]).norm(dim=-1).mean()
        assert torch.equal(mean[:, 7:], test["observation"][:, 7:])  # the target carries over
        assert std.shape == mean.shape and (std[:, :7] > 0).all()
    assert isinstance(m.model, ForwardKinematicsDynamics)
    assert err[True] < 0.5 * err[False], err  # measured: 2.4 mm vs 11.0 mm


def test_learned_forward_kinematics_refuses_dims_it_cannot_predict():
    from robozoo.agents.dynamics import ForwardKinematicsDynamics

    with pytest.raises(ValueError, match="eef_dims must be distinct and not among the joints"):
        ForwardKinematicsDynamics(make_dynamics("svr"), make_dynamics("svr"), dof=2, eef_dims=[1, 2, 3])
    moving_target = TRAIN.clone()
    moving_target["next", "observation"][:, -1] += 0.01
    with pytest.raises(ValueError, match=r"observation dims \[5, 6, 7\] .* change within a transition"):
        ForwardKinematicsDynamics(make_dynamics("svr"), make_dynamics("svr"), dof=N).fit(moving_target)
    with pytest.raises(RuntimeError, match="called before fit"):
        ForwardKinematicsDynamics(make_dynamics("svr"), make_dynamics("svr"), dof=N).predict(TEST["observation"], TEST["action"])
