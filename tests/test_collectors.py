"""Evaluation runner and demo collection."""

import pytest
import torch

from robozoo.collectors import collect_demos, evaluate, make_expert, random_policy, run_episodes
from robozoo.envs import make_env


def test_evaluate_counts_every_slot_equally():
    """Batched evaluation runs a fixed quota per slot, so fast (successful) episodes are not over-counted."""
    env = make_env("zoo:reach-2dof", num_envs=4)
    env.set_seed(0)
    # An expert ends its episodes early; a policy that never moves runs to max_steps. Mixed in one
    # batch, the first 10 episodes to finish would all be the expert's: quotas keep 3/3/2/2 per slot.
    expert = make_expert(env)

    def half_expert(td):
        td = expert(td)
        td["action"][2:] = 0.0  # slots 2 and 3 never move
        return td

    eps = list(run_episodes(env, half_expert, 10))
    assert len(eps) == 10
    assert sum(e.length == env.max_steps for e in eps) == 4  # slots 2, 3: two full-length episodes each
    res = evaluate(env, random_policy(env), 10)
    assert res["episodes"] == 10 and res["env_steps"] == round(res["length_mean"] * 10)
    assert 0.0 <= res["success_rate"] <= 1.0


def test_evaluate_reports_return_and_success_by_hand():
    env = make_env("zoo:reach-2dof", sparse=True)
    env.set_seed(3)
    eps = list(run_episodes(env, make_expert(env), 3, keep_steps=True))
    for ep in eps:
        assert ep.ret == pytest.approx(float(ep.steps["next", "reward"].sum()))
        assert ep.length == ep.steps.shape[0] and ep.success == bool(ep.steps["next", "success"].any())
        assert ep.ret == 1.0  # sparse: one rewarded step, then termination


def test_video_is_written(tmp_path):
    env = make_env("zoo:reach-2dof", render_size=64)
    env.set_seed(0)
    res = evaluate(env, make_expert(env), 2, video_path=tmp_path / "eval.mp4")
    assert (tmp_path / "eval.mp4").stat().st_size > 1000 and res["video"].endswith("eval.mp4")


def test_never_ending_policy_is_an_error():
    env = make_env("zoo:reach-2dof", max_steps=10_000)
    with pytest.raises(RuntimeError, match="never ends its episodes"):
        list(run_episodes(env, lambda td: td.set("action", torch.zeros(2)), 1, max_env_steps=200))


def test_collect_demos_only_success_and_failure_message():
    env = make_env("zoo:reach-2dof", num_envs=4)
    env.set_seed(0)
    demos = collect_demos(env, make_expert(env), 6)
    assert len(demos) == 6 and all(bool(d["next", "success"][-1]) for d in demos)
    # next observation of each step is the following step's observation inside an episode
    for d in demos:
        assert torch.equal(d["next", "observation"][:-1], d["observation"][1:])
    with pytest.raises(RuntimeError, match=r"kept 0/3 demos after 12 episodes.*success rate 0%"):
        # tolerance 1 µm: a start that happens to lie on its target (seen once: 1 success in 12) cannot pass
        collect_demos(make_env("zoo:reach-2dof", max_steps=2, tolerance=1e-6), lambda td: td.set("action", torch.zeros(2)), 3)


def test_unknown_expert_lists_available():
    with pytest.raises(KeyError, match="experts exist for"):
        make_expert(make_env("dmc:cheetah-run"))
