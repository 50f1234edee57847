"""Symmetric offline/online sampling (RLPD) and the seeded buffer (SACfD)."""

import math

import pytest
import torch
from tensordict import TensorDict

from robozoo.replay import (SymmetricSampler, TRANSITION_KEYS, episodes_to_transitions, make_offline_buffer,
                            make_online_buffer, seed_online_buffer, symmetric_split)


def transitions(n, value, *, demo=False):
    """``n`` transitions whose observation is ``value`` (so a batch row tells its source)."""
    flag = torch.zeros(n, 1, dtype=torch.bool)
    td = TensorDict({"observation": torch.full((n, 2), float(value)), "action": torch.zeros(n, 1), "next": {
        "observation": torch.full((n, 2), float(value)), "reward": torch.zeros(n, 1), "done": flag,
        "terminated": flag, "truncated": flag, "success": flag}}, [n])
    if demo:
        td["is_demo"] = torch.ones(n, 1, dtype=torch.bool)
        td["episode"] = torch.zeros(n, dtype=torch.int64)
    return td


def online_buffer(n, value=0.0, capacity=1000):
    buffer = make_online_buffer(capacity)
    if n:
        buffer.extend(transitions(n, value))
    return buffer


@pytest.mark.parametrize("B", [1, 2, 3, 7, 64, 255, 256, 1000])
@pytest.mark.parametrize("r", [0.0, 0.1, 0.25, 0.29, 0.5, 0.7, 1.0])
def test_split_is_floor_of_B_times_r_and_sums_to_B(B, r):
    n_off, n_on = symmetric_split(B, r)
    assert n_off + n_on == B
    assert n_off == math.floor(round(B * r, 9))


def test_split_rejects_bad_input():
    with pytest.raises(ValueError, match="offline_ratio"):
        symmetric_split(256, 1.5)
    with pytest.raises(ValueError, match="batch_size"):
        symmetric_split(0, 0.5)


@pytest.mark.parametrize("B,r", [(256, 0.5), (255, 0.5), (10, 0.3), (33, 0.75)])
def test_every_batch_has_the_exact_split_and_flags(B, r):
    offline = make_offline_buffer(transitions(50, 1.0, demo=True))
    sampler = SymmetricSampler(offline, online_buffer(40, 0.0), batch_size=B, offline_ratio=r)
    n_off, n_on = symmetric_split(B, r)
    for _ in range(20):
        b = sampler()
        assert b.batch_size == (B,)
        source = b["observation"][:, 0]
        assert int((source == 1.0).sum()) == n_off and int((source == 0.0).sum()) == n_on
        assert torch.equal(b["is_demo"].squeeze(-1), source == 1.0)
        assert b["is_demo"].shape == (B, 1) and b["is_demo"].dtype == torch.bool


def test_tiny_online_buffer_still_fills_its_half_with_replacement():
    online = make_online_buffer(100)
    online.extend(transitions(3, 0.0).update({"observation": torch.tensor([[5.0, 5.0], [6.0, 6.0], [7.0, 7.0]])}))
    sampler = SymmetricSampler(make_offline_buffer(transitions(500, 1.0)), online, batch_size=256)
    for _ in range(5):
        b = sampler()
        online_rows = b["observation"][~b["is_demo"].squeeze(-1), 0]
        assert online_rows.numel() == 128
        assert set(online_rows.tolist()) <= {5.0, 6.0, 7.0}
    assert len(set(online_rows.tolist())) == 3  # with replacement: all three show up among 128 draws


def test_empty_buffer_errors_name_the_buffer_and_the_fix():
    sampler = SymmetricSampler(make_offline_buffer(transitions(10, 1.0)), online_buffer(0), batch_size=8)
    with pytest.raises(RuntimeError, match=r"online buffer is empty.*4 of its 8.*warm-up.*offline_ratio=1"):
        sampler()
    empty_offline = make_online_buffer(10)
    with pytest.raises(RuntimeError, match=r"offline buffer is empty.*offline_ratio=0"):
        SymmetricSampler(empty_offline, online_buffer(5), batch_size=8)()
    with pytest.raises(ValueError, match="no online buffer"):
        SymmetricSampler(empty_offline, None, offline_ratio=0.5)


def test_ratio_zero_is_online_only_and_one_is_offline_only():
    offline, online = make_offline_buffer(transitions(10, 1.0)), online_buffer(10, 0.0)
    sac = SymmetricSampler(None, online, batch_size=16, offline_ratio=0.0)()
    assert bool((sac["observation"] == 0.0).all()) and not bool(sac["is_demo"].any())
    off = SymmetricSampler(offline, None, batch_size=16, offline_ratio=1.0)()
    assert bool((off["observation"] == 1.0).all()) and bool(off["is_demo"].all())
    # an empty online buffer is fine when it is not needed
    assert SymmetricSampler(offline, online_buffer(0), batch_size=4, offline_ratio=1.0)().batch_size == (4,)


def test_batch_keeps_the_keys_both_halves_have():
    offline = make_offline_buffer(transitions(10, 1.0, demo=True))  # has is_demo / episode
    b = SymmetricSampler(offline, online_buffer(10), batch_size=8)()
    keys = {k if isinstance(k, tuple) else (k,) for k in b.keys(True, True)}
    assert keys == set(TRANSITION_KEYS) | {("is_demo",)}  # is_demo / episode are offline-only
    chosen = SymmetricSampler(offline, online_buffer(10), batch_size=8, keys=["observation"])()
    assert set(chosen.keys()) == {"observation", "is_demo"}


def test_generator_makes_batches_reproducible():
    rows = transitions(30, 1.0).update({"observation": torch.arange(60.0).reshape(30, 2)})  # distinct rows
    offline = make_offline_buffer(episodes_to_transitions([rows]))
    online = online_buffer(30)
    a = SymmetricSampler(offline, online, batch_size=16, generator=torch.Generator().manual_seed(0))
    b = SymmetricSampler(offline, online, batch_size=16, generator=torch.Generator().manual_seed(0))
    first = a()["observation"]
    assert torch.equal(first, b()["observation"])
    assert not torch.equal(a()["observation"], first)  # a fresh draw per call


def test_seeded_buffer_holds_the_prior_data_then_the_online_data():
    online = make_online_buffer(100)
    seed_online_buffer(online, make_offline_buffer(transitions(20, 1.0, demo=True)))
    assert len(online) == 20
    online.extend(transitions(30, 0.0).select(*TRANSITION_KEYS))  # later env data, same keys
    assert len(online) == 50
    b = SymmetricSampler(None, online, batch_size=4000, offline_ratio=0.0,
                         generator=torch.Generator().manual_seed(0))()
    share = float((b["observation"][:, 0] == 1.0).float().mean())
    assert abs(share - 20 / 50) < 0.05  # uniform over the seeded buffer: the prior share dilutes
    with pytest.raises(ValueError, match="larger capacity"):
        seed_online_buffer(make_online_buffer(10), transitions(20, 1.0))


def _indexed(n, offset):
    """``n`` transitions whose observation[0] is its row index + ``offset`` (a batch row tells its source and row)."""
    return transitions(n, 0.0).update({"observation": (torch.arange(n, dtype=torch.float32)[:, None] + offset).expand(n, 2)})


@pytest.mark.parametrize("B,r,G", [(256, 0.5, 20), (255, 0.5, 3), (10, 0.3, 5), (7, 1.0, 2), (7, 0.0, 2)])
def test_sample_many_gives_G_batches_each_with_the_exact_split(B, r, G):
    offline = make_offline_buffer(episodes_to_transitions([_indexed(50, 1000.0)]))
    online = make_online_buffer(100)
    online.extend(_indexed(40, 0.0))
    sampler = SymmetricSampler(offline if r > 0 else None, online if r < 1 else None, batch_size=B, offline_ratio=r)
    n_off, n_on = symmetric_split(B, r)
    many = sampler.sample_many(G)
    assert many.batch_size == (G, B)
    for g in range(G):
        source = many[g]["observation"][:, 0]
        assert bool((source[:n_off] >= 1000).all()) and bool((source[n_off:] < 1000).all())
        assert torch.equal(many[g]["is_demo"].squeeze(-1), source >= 1000)
    with pytest.raises(ValueError, match="num_batches must be >= 1"):
        sampler.sample_many(0)


def test_sample_many_draws_once_per_buffer_and_one_batch_is_sample():
    """One index draw per buffer for all G batches (batch g holds rows g*n..(g+1)*n-1 of each draw), with the
    RNG stream a seeded run had: G = 1 is exactly sample(), the draws of the single-batch sampler."""
    offline = make_offline_buffer(episodes_to_transitions([_indexed(50, 1000.0)]))
    online = make_online_buffer(100)
    online.extend(_indexed(40, 0.0))
    sampler = SymmetricSampler(offline, online, batch_size=8, offline_ratio=0.5)
    torch.manual_seed(0)
    many = sampler.sample_many(3)
    torch.manual_seed(0)
    off, on = torch.randint(50, (12,)), torch.randint(40, (12,))
    for g in range(3):
        expected = torch.cat([off[4 * g:4 * g + 4] + 1000.0, on[4 * g:4 * g + 4].float()])
        assert torch.equal(many[g]["observation"][:, 0], expected)
    torch.manual_seed(1)
    one = sampler.sample()
    torch.manual_seed(1)
    assert torch.equal(one["observation"], sampler.sample_many(1)[0]["observation"])
    torch.manual_seed(1)
    assert torch.equal(one["observation"][:, 0], torch.cat([torch.randint(50, (4,)) + 1000.0, torch.randint(40, (4,)).float()]))


def test_the_updater_asks_a_sampler_once_per_env_step_and_the_generator_state_round_trips():
    from robozoo.agents import EnsembleCritic, RLPDLoss, make_actor
    from robozoo.trainers import Updater

    offline = make_offline_buffer(transitions(50, 1.0, demo=True))
    sampler = SymmetricSampler(offline, online_buffer(40, 0.0), batch_size=6, generator=torch.Generator().manual_seed(3))
    calls = []
    many = sampler.sample_many
    sampler.sample_many = lambda G: calls.append(G) or many(G)
    Updater(RLPDLoss(make_actor(2, 1, hidden=(8,)), EnsembleCritic(2, 1, num_qs=2, hidden=8)), utd_ratio=4).step(sampler)
    assert calls == [4]
    state = sampler.state_dict()
    first = sampler()["observation"]
    sampler.load_state_dict(state)
    assert torch.equal(sampler()["observation"], first)
    with pytest.raises(ValueError, match="differ in having their own generator"):
        SymmetricSampler(offline, online_buffer(4), batch_size=6).load_state_dict(state)


def test_the_online_relabel_sees_each_of_the_G_minibatches_apart():
    offline = make_offline_buffer(transitions(50, 1.0, demo=True))
    seen = []

    def relabel(rows, idx):
        seen.append(len(idx))
        rows.set(("next", "reward"), torch.ones(len(idx), 1))
        return rows

    sampler = SymmetricSampler(offline, online_buffer(40, 0.0), batch_size=8, online_relabel=relabel)
    many = sampler.sample_many(5)
    assert seen == [4] * 5 and bool((many["next", "reward"][:, 4:] == 1).all())
