"""CMA-ES, the model env, torchrl's planners on it, the IK baseline, and actor distillation."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.modules.planners import CEMPlanner, MPPIPlanner

from robozoo.agents.dynamics import ArmKinematicsDynamics, GPDynamics, random_transitions
from robozoo.agents.planners import (
    ArmReward,
    BatchedCMAES,
    CMAESPlanner,
    DynamicsModelEnv,
    cmaes_minimize,
    zero_value_estimator,
)
from robozoo.collectors import evaluate, make_ik_baseline, run_episodes
from robozoo.envs import make_env
from robozoo.envs.zoo_arm import ARMS
from robozoo.trainers import collect_planner_dataset, distill_actor, planner_labels

torch.set_num_threads(1)


def _model_env(env):
    return DynamicsModelEnv.from_env(env, ArmKinematicsDynamics(env.arm, env.max_delta))


def _distance(obs, dof):
    return (obs[..., dof : dof + 3] - obs[..., dof + 3 : dof + 6]).norm(dim=-1)


# -- CMA-ES ----------------------------------------------------------------------------------------
def test_cmaes_minimises_quadratics():
    """Three independent problems in one batch: an ill-conditioned rotated quadratic in 5-D, different optima."""
    g = torch.Generator().manual_seed(0)
    n = 5
    Q, _ = torch.linalg.qr(torch.randn(n, n, generator=g, dtype=torch.float64))
    H = Q @ torch.diag(torch.logspace(0, 3, n, dtype=torch.float64)) @ Q.T  # condition number 1e3
    opt = torch.randn(3, n, generator=g, dtype=torch.float64)

    def f(x):  # [B, λ, n] -> [B, λ]
        d = x - opt[:, None]
        return torch.einsum("bki,ij,bkj->bk", d, H, d)

    x, fx = cmaes_minimize(f, torch.zeros(3, n, dtype=torch.float64), 1.0, generations=400, tol=1e-9, generator=g)
    assert torch.allclose(x, opt, atol=1e-5) and (fx < 1e-8).all()


def test_cmaes_box_and_population():
    fn = lambda x: (x - 3.0).square().sum(-1)  # noqa: E731 - the optimum (3, 3) is outside the box
    x, _ = cmaes_minimize(fn, torch.zeros(2, 2), 0.5, low=-1.0, high=1.0, generations=40, generator=torch.Generator().manual_seed(1))
    assert torch.allclose(x, torch.ones(2, 2), atol=1e-3)
    es = BatchedCMAES(torch.zeros(4, 3), 0.3, population=50)
    assert es.ask().shape == (4, 50, 3)
    with pytest.raises(ValueError, match=r"fn must map \[B, λ, n\]"):
        cmaes_minimize(lambda x: x.sum(), torch.zeros(1, 2), generations=1)


def test_cmaes_solves_arm_ik():
    """CMA-ES over the joint angles of the 4-DoF arm with its true forward kinematics: the IK problem."""
    arm = ARMS["reach-4dof"]
    rng = np.random.default_rng(0)
    target = torch.from_numpy(arm.fk(rng.uniform(arm.low, arm.high, (16, arm.dof)))[:, :3, 3])
    low, high = torch.from_numpy(arm.low), torch.from_numpy(arm.high)

    def err(q):  # [B, λ, 4] -> [B, λ] metres
        return (torch.from_numpy(arm.fk(q.numpy())[..., :3, 3]) - target[:, None]).norm(dim=-1)

    q, e = cmaes_minimize(err, ((low + high) / 2).expand(16, 4).clone(), 0.5, low=low, high=high, population=24,
                          generations=150, tol=1e-8, generator=torch.Generator().manual_seed(0))
    assert ((q >= low) & (q <= high)).all()
    assert e.max() < 1e-4, e  # ArmKinematics.ik (closed form + sweep) reaches these to < 1 mm as well


# -- the planner on the arm's true kinematics ------------------------------------------------------
@pytest.mark.parametrize("name,rate", [("reach-2dof", 0.75), ("reach-4dof", 0.375)])
def test_cmaes_planner_reaches_with_true_model(name, rate):
    """One-step CMA-ES on the ideal kinematic model, in the simulated arm (servo lag included).

    Greedy search on ``−distance`` stalls where the path to the target first leads away from
    it: at a joint limit (2-DoF), or at the yaw limit for targets behind the base that need
    the arm to lean back over it (4-DoF). With seed 0: 2-DoF 13/16, 4-DoF 4/8 episodes
    succeed; the analytic IK baseline reaches all of them. No episode ends farther from the
    target than it started.
    """
    env = make_env(f"zoo:{name}", num_envs=8)
    env.set_seed(0)
    planner = CMAESPlanner(_model_env(env), planning_horizon=1, seed=0)
    episodes = list(run_episodes(env, planner, 8, keep_steps=True))
    assert np.mean([e.success for e in episodes]) >= rate
    dof = env.arm.dof
    for e in episodes:
        assert _distance(e.steps["next", "observation"][-1], dof) <= _distance(e.steps["observation"][0], dof) or e.success
    env.set_seed(0)
    assert evaluate(env, make_ik_baseline(env), episodes=8)["success_rate"] == 1.0


def test_horizon_pycma_and_rollout_paths():
    env = make_env("zoo:reach-2dof", num_envs=4)
    model_env = _model_env(env)
    env.set_seed(1)
    td = env.reset()
    d0 = _distance(td["observation"], 2)
    model = model_env.dynamics
    for kw in (dict(planning_horizon=3, optim_steps=25), dict(backend="cma"), dict(use_rollout=True)):
        action = CMAESPlanner(model_env, seed=0, **kw)(td.clone())["action"]
        assert action.shape == (4, 2) and action.abs().max() <= 1.0
        d1 = _distance(model.predict(td["observation"], action)[0], 2)
        assert ((d1 < d0 - 0.01) | (d1 < 0.005)).float().mean() >= 0.75, kw  # one step closes >= 1 cm (or arrives)
    # rollout-based scoring (TorchRL's step loop) equals DynamicsModelEnv.imagine
    planner = CMAESPlanner(model_env, planning_horizon=2, use_rollout=True)
    x = torch.rand(4, 6, 4) * 2 - 1
    fast = model_env.imagine(td["observation"][:, None].expand(4, 6, 8), x.reshape(4, 6, 2, 2)).sum(-1)
    assert torch.allclose(planner._returns(td["observation"], x), fast, atol=1e-6)


def test_torchrl_cem_and_mppi_run_on_the_model_env():
    env = make_env("zoo:reach-2dof", num_envs=4)
    model_env = _model_env(env)
    env.set_seed(2)
    td = env.reset()
    d0 = _distance(td["observation"], 2)
    torch.manual_seed(0)
    cem = CEMPlanner(model_env, planning_horizon=2, optim_steps=5, num_candidates=64, top_k=8)
    value = zero_value_estimator(8, gamma=0.99, lmbda=0.95)  # V = 0: MPPI's advantage is the λ-return of the rewards
    mppi = MPPIPlanner(model_env, value, temperature=50.0,
                       planning_horizon=2, optim_steps=5, num_candidates=64, top_k=8)
    for planner in (cem, mppi):
        action = planner(td.clone())["action"]  # the real env's TensorDict, with all its keys
        assert action.shape == (4, 2) and action.abs().max() <= 1.0
        d1 = _distance(model_env.dynamics.predict(td["observation"], action)[0], 2)
        assert (d1 < d0).float().mean() >= 0.75, type(planner).__name__
    rollout = model_env.rollout(3, cem, tensordict=model_env.reset(TensorDict({"observation": td["observation"]}, [4])))
    assert rollout["next", "reward"].shape == (4, 3, 1)


def test_gp_model_closed_loop():
    """The MBRL loop: motor babbling -> GP -> CMA-ES in the simulated arm (servo lag not in the model)."""
    env = make_env("zoo:reach-2dof", num_envs=8)
    model = GPDynamics(iterations=50, input_dims=range(2)).fit(random_transitions(env, 400, seed=0))
    env.set_seed(3)
    result = evaluate(env, CMAESPlanner(DynamicsModelEnv.from_env(env, model), seed=0), episodes=8)
    assert result["success_rate"] >= 0.5  # the ideal model: 13/16 (its misses are the search's, not the model's)


# -- distillation ----------------------------------------------------------------------------------
def test_distilled_actor_matches_planner():
    env = make_env("zoo:reach-2dof", num_envs=16)
    env.set_seed(4)
    planner = CMAESPlanner(_model_env(env), seed=0)
    data = collect_planner_dataset(env, planner, episodes=32, reset_states=2000)
    assert set(data.keys()) == {"observation", "action"} and data["action"].shape[-1] == 2
    result = distill_actor(data, hidden=(128, 128), steps=2000, seed=0)
    assert result.val_mse < 0.1
    # held-out states: fresh resets and the planner's own trajectories from new starts
    env.set_seed(5)
    held_out = torch.cat([env.reset()["observation"] for _ in range(16)])
    target = planner_labels(planner, held_out)
    actor_action = result.actor(TensorDict({"observation": held_out}, [len(held_out)]))["action"]
    assert (actor_action - target).abs().mean() < 0.15
    env.set_seed(6)
    assert evaluate(env, result.actor, episodes=16)["success_rate"] >= 0.5


# -- errors ----------------------------------------------------------------------------------------
def test_errors():
    env = make_env("zoo:reach-2dof")
    with pytest.raises(RuntimeError, match=r"not fitted; call dynamics.fit\(transitions\) first"):
        DynamicsModelEnv(GPDynamics(), ArmReward(2))
    with pytest.raises(TypeError, match="must be a robozoo DynamicsModel"):
        DynamicsModelEnv(torch.nn.Linear(2, 2), ArmReward(2))
    with pytest.raises(ValueError, match="refit the model"):
        DynamicsModelEnv(ArmKinematicsDynamics(env.arm, 0.15), ArmReward(2), observation_dim=9)
    model_env = _model_env(env)
    with pytest.raises(ValueError, match="backend must be 'torch' or 'cma'"):
        CMAESPlanner(model_env, backend="scipy")
    with pytest.raises(RuntimeError, match="pass a tensordict with 'observation'"):
        model_env.reset()
    with pytest.raises(KeyError, match="needs 'observation' and 'action'"):
        distill_actor(TensorDict({"observation": torch.zeros(4, 8)}, [4]))
    dmc = SimpleNamespace(spec="dmc:cartpole-balance")  # any env without a zoo arm
    with pytest.raises(ValueError, match="pass reward_fn="):
        DynamicsModelEnv.from_env(dmc, ArmKinematicsDynamics(env.arm, 0.15))
    with pytest.raises(ValueError, match="is not a zoo arm"):
        make_ik_baseline(dmc)


def test_held_action_policy_plans_again_at_closest_approach_and_episode_start():
    """The held plan is acted on for min(j*, max_hold) steps; is_init rows are planned at once; it still reaches."""
    from torchrl.envs import InitTracker, TransformedEnv

    from robozoo.agents.planners import HeldActionPolicy

    env = TransformedEnv(make_env("zoo:reach-2dof", num_envs=4), InitTracker())
    env.set_seed(0)
    planner = CMAESPlanner(_model_env(env), optim_steps=10, population=16, escape_steps=40, escape_when="always", seed=0)
    policy = HeldActionPolicy(planner, max_hold=6)
    td = env.reset()
    first = policy(td.clone())["action"]
    assert policy.plans == 4 and (1 <= planner.last_hold).all() and (planner.last_hold <= 40).all()
    left = policy._left.clone()
    assert torch.equal(left, planner.last_hold.clamp(max=6) - 1)
    again = td.clone().set("is_init", torch.tensor([[True], [False], [False], [False]]))
    policy._left[1:] = 3  # rows 1-3 are mid-plan: only row 0 (a new episode) is planned again
    out = policy(again)["action"]
    assert policy.plans == 5 and torch.equal(out[1:], first[1:])
    env.set_seed(0)
    res = evaluate(env, HeldActionPolicy(planner, max_hold=6), episodes=8)
    assert res["success_rate"] >= 0.85
    with pytest.raises(ValueError, match="max_hold"):
        HeldActionPolicy(planner, max_hold=0)


def test_restart_gain_restarts_only_short_plans_that_stall():
    """IPOP restarts (one round) rerun exactly the rows whose held plan is short of the target,
    and with ``restart_gain`` only those of them whose plan also gains less than ``g`` on the
    current reward; the first search is the same either way (same seed), so the counts are exact."""
    env = make_env("zoo:reach-4dof", num_envs=16)
    env.set_seed(3)
    obs = env.reset()["observation"]
    model_env, R, tol, g = _model_env(env), 6, 1e-4, 0.02  # R = 6 steps: far targets are out of one plan's reach

    def planner(**kw):
        return CMAESPlanner(model_env, optim_steps=8, population=16, escape_steps=R, escape_tol=tol,
                            escape_when="always", seed=0, restart_below=-env.tolerance, **kw)

    held = planner(restarts=0).planning(TensorDict({"observation": obs}, [16]))
    path = model_env.imagine(obs[:, None], held[:, None, None].expand(16, 1, R, held.shape[-1]))[:, 0]
    best = (path - tol * torch.arange(1, R + 1)).max(-1).values  # the plan's score, as the planner computes it
    now = model_env.reward_fn(obs)[..., 0]
    short, stalled = best < -env.tolerance, best < now + g
    assert 0 < int((short & stalled).sum()) < int(short.sum())  # the seed gives both kinds of short row
    for kw, expected in (({}, short), ({"restart_gain": g}, short & stalled)):
        p = planner(restarts=1, **kw)
        p.planning(TensorDict({"observation": obs}, [16]))
        assert p.restarted == int(expected.sum())
