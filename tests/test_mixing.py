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
