"""Prioritised replay with kept demonstrations (ADQN / DQfD): the sum-tree, the sampler, the writer, the buffer."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from robozoo.replay.prioritized import (DQFD_AGENT_EPS, DQFD_DEMO_BONUS, DemoKeepingWriter, DemoPrioritizedSampler,
                                        SumMinTree, annealed_beta, make_prioritized_buffer, seed_demos)

torch.set_num_threads(1)


def transitions(n: int, start: float = 0.0) -> TensorDict:
    """``n`` transitions with the TRANSITION_KEYS; row ``i``'s observation is ``start + i`` (so a row tells its origin)."""
    value = torch.arange(n, dtype=torch.float32).add(start).unsqueeze(-1)
    flag = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict({"observation": value.expand(n, 3).clone(), "action": value.clone(), "next": {
        "observation": value.expand(n, 3) + 0.5, "reward": value.clone(), "done": flag, "terminated": flag,
        "truncated": flag, "success": flag}}, [n])


def empirical(buffer, n_slots: int, draws: int, batch: int = 4096) -> np.ndarray:
    counts = np.zeros(n_slots)
    for _ in range(draws // batch):
        counts += np.bincount(buffer.sample(batch)["index"].numpy(), minlength=n_slots)
    return counts


def brute_force_p(priority: np.ndarray, alpha: float) -> np.ndarray:
    q = priority ** alpha
    return q / q.sum()  # P(i) = p_i^α / Σ_k p_k^α


# ----------------------------------------------------------------------------- the tree


@pytest.mark.parametrize("capacity", [1, 2, 7, 64, 1000])
def test_tree_sums_and_minima_equal_numpy_after_random_updates(capacity):
    rng = np.random.default_rng(capacity)
    tree, leaves = SumMinTree(capacity), np.zeros(capacity)
    for step in range(60):
        index = rng.integers(0, capacity, size=rng.integers(1, 40))  # with repeats: the last value wins
        value = rng.exponential(size=index.size) * (rng.random(index.size) > 0.1)  # some zeros
        tree.set(index, value)
        for i, v in zip(index, value):
            leaves[i] = v
        assert tree.total == pytest.approx(leaves.sum(), rel=1e-12, abs=1e-12)
        positive = leaves[leaves > 0]
        assert tree.min == (positive.min() if positive.size else np.inf)
    np.testing.assert_array_equal(tree.leaves, leaves)
    # every internal node is exactly the sum (min) of its children
    s, m = tree._sum, tree._min
    internal = np.arange(1, tree.n_leaves)
    np.testing.assert_array_equal(s[internal], s[2 * internal] + s[2 * internal + 1])
    np.testing.assert_array_equal(m[internal], np.minimum(m[2 * internal], m[2 * internal + 1]))
    rebuilt = SumMinTree(capacity)
    rebuilt.rebuild(leaves)
    np.testing.assert_allclose(rebuilt._sum, s, rtol=1e-12)
    np.testing.assert_array_equal(rebuilt._min, m)
    for start, stop in [(0, capacity), (0, 0), *(sorted(rng.integers(0, capacity + 1, 2)) for _ in range(30))]:
        part = leaves[start:stop]
        total, smallest = tree.range_query(start, stop)
        assert total == pytest.approx(part.sum(), rel=1e-12, abs=1e-12)
        assert smallest == (part[part > 0].min() if (part > 0).any() else np.inf)
    with pytest.raises(IndexError, match="range_query"):
        tree.range_query(0, capacity + 1)


def test_prefix_search_matches_searchsorted_and_skips_empty_leaves():
    rng = np.random.default_rng(0)
    values = rng.exponential(size=777) * (rng.random(777) > 0.3)
    tree = SumMinTree(777)
    tree.set(np.arange(777), values)
    cumsum = np.cumsum(values)
    mass = rng.random(20000) * tree.total
    found = tree.find_prefix(mass)
    expected = np.searchsorted(cumsum, mass, side="right")
    tol = 1e-9 * tree.total  # float rounding may move a mass this close to a boundary to the other side
    below = np.where(expected > 0, cumsum[np.maximum(expected - 1, 0)], 0.0)
    near_edge = (np.abs(cumsum[np.minimum(expected, 776)] - mass) < tol) | (np.abs(below - mass) < tol)
    assert near_edge.mean() < 0.01
    assert (found[~near_edge] == expected[~near_edge]).all()
    assert (values[found] > 0).all(), "a zero (empty) leaf was returned"
    # the very top of the range (u·Σ may round up to Σ) lands on the last positive leaf, never past it
    top = tree.find_prefix(np.array([np.nextafter(tree.total, 0), tree.total, tree.total * (1 + 1e-15)]))
    assert top.tolist() == [np.flatnonzero(values)[-1]] * 3


# ----------------------------------------------------------------------------- sampling


def test_sampling_distribution_matches_brute_force():
    torch.manual_seed(0)
    n, alpha = 50, 0.7
    buffer = make_prioritized_buffer(n, alpha=alpha, eps=0.0, demo_bonus=0.0)
    buffer.extend(transitions(n))
    delta = np.random.default_rng(1).exponential(size=n) + 0.01
    buffer.update_priority(torch.arange(n), torch.as_tensor(delta))
    expected = brute_force_p(delta, alpha)
    np.testing.assert_allclose(buffer.sampler.probabilities(), expected, rtol=1e-12)
    draws = 4096 * 50
    counts = empirical(buffer, n, draws)
    chi2 = ((counts - draws * expected) ** 2 / (draws * expected)).sum()
    assert chi2 < stats.chi2.ppf(0.999, df=n - 1), f"chi-square {chi2:.1f} too large"
    tv = 0.5 * np.abs(counts / draws - expected).sum()
    assert tv < 0.01
    # the test can tell: the same draws are far from uniform and from α = 1
    assert 0.5 * np.abs(counts / draws - 1 / n).sum() > 0.1
    assert 0.5 * np.abs(counts / draws - brute_force_p(delta, 1.0)).sum() > 0.05


def test_update_priority_changes_the_distribution():
    torch.manual_seed(1)
    buffer = make_prioritized_buffer(20, alpha=1.0, eps=0.0, demo_bonus=0.0)
    buffer.extend(transitions(20))
    counts = empirical(buffer, 20, 4096 * 5)
    assert counts.max() / counts.min() < 1.5  # all at max priority: uniform
    buffer.update_priority(torch.tensor([3]), torch.tensor([19.0]))  # p_3 = 19, the rest 1: P(3) = 19 / 38
    counts = empirical(buffer, 20, 4096 * 10)
    assert counts[3] / counts.sum() == pytest.approx(0.5, abs=0.01)
    assert buffer.sampler.max_priority == 19.0


def test_new_transitions_get_the_largest_priority_so_far():
    buffer = make_prioritized_buffer(10, eps=0.0, demo_bonus=0.0)
    buffer.extend(transitions(4))
    assert buffer.sampler.priorities[:4].tolist() == [1.0] * 4  # 1 before any update
    buffer.update_priority(torch.arange(4), torch.tensor([0.5, 3.0, 0.1, 0.2]))
    buffer.extend(transitions(2, 100))
    buffer.add(transitions(1, 200)[0])
    np.testing.assert_allclose(buffer.sampler.priorities[:7], [0.5, 3.0, 0.1, 0.2, 3.0, 3.0, 3.0], rtol=1e-6)


def test_importance_weights_equal_a_hand_computation():
    torch.manual_seed(2)
    n, alpha, beta = 6, 0.6, 0.5
    buffer = make_prioritized_buffer(8, alpha=alpha, beta0=beta)  # 8 slots, 6 used: N = 6
    buffer.extend(transitions(n))
    delta = np.array([0.0, 0.3, 1.0, 2.0, 0.05, 4.0])
    buffer.update_priority(torch.arange(n), torch.as_tensor(delta))
    p = delta + DQFD_AGENT_EPS
    P = p ** alpha / (p ** alpha).sum()
    w_all = (n * P) ** (-beta)
    w_hand = w_all / w_all.max()  # w_i = (N·P(i))^−β / max_j w_j
    batch = buffer.sample(8192)  # P(0) ≈ 0.003
    index = batch["index"].numpy()
    assert set(index.tolist()) == set(range(n))
    np.testing.assert_allclose(batch["priority_weight"].numpy(), w_hand[index], rtol=1e-6)
    assert batch["priority_weight"].max() <= 1.0
    assert batch["priority_weight"][index == 0].eq(1.0).all()  # the least likely transition has the largest weight
    small = buffer.sample(4)
    assert 0 not in small["index"].tolist()  # P(0 in a batch of 4) ≈ 0.012; fixed seed
    # normalised by the buffer's largest weight, not the batch's: no weight reaches 1 here
    np.testing.assert_allclose(small["priority_weight"].numpy(), w_hand[small["index"].numpy()], rtol=1e-6)
    assert small["priority_weight"].max() < 1.0


def test_beta_anneals_linearly_from_beta0_to_one():
    assert annealed_beta(0, 0.4, 10) == 0.4 and annealed_beta(10, 0.4, 10) == 1.0 and annealed_beta(99, 0.4, 10) == 1.0
    assert annealed_beta(5, 0.4, 10) == pytest.approx(0.7)
    assert annealed_beta(10**9, 0.4, None) == 0.4  # no schedule: constant
    buffer = make_prioritized_buffer(10, beta0=0.4, beta_steps=10, alpha=1.0, eps=0.0, demo_bonus=0.0)
    buffer.extend(transitions(2))
    buffer.update_priority(torch.tensor([0, 1]), torch.tensor([1.0, 4.0]))
    sampler = buffer.sampler
    assert sampler.beta == 0.4
    first = buffer.sample(512)
    w0 = first["priority_weight"][first["index"] == 1]
    assert torch.allclose(w0, torch.tensor(4.0 ** -0.4))  # (p_1 / p_min)^−β at β0
    for _ in range(9):
        buffer.sample(4)
    assert sampler.steps == 10 and sampler.beta == 1.0
    last = buffer.sample(512)
    assert torch.allclose(last["priority_weight"][last["index"] == 1], torch.tensor(0.25))  # at β = 1: 1/4
    sampler.set_progress(5)
    assert sampler.beta == pytest.approx(0.7)


def test_demo_bonus_raises_the_demo_sampling_probability():
    torch.manual_seed(3)
    n_demo, n_agent, alpha = 5, 15, 0.6

    def demo_share(bonus):
        buffer = make_prioritized_buffer(n_demo + n_agent, transitions(n_demo, 1000), alpha=alpha, demo_bonus=bonus)
        buffer.extend(transitions(n_agent))
        buffer.update_priority(torch.arange(n_demo + n_agent), torch.full((n_demo + n_agent,), 0.1))  # equal |δ|
        batch = buffer.sample(4096 * 4)
        assert torch.equal(batch["is_demo"].squeeze(-1), batch["index"] < n_demo)
        return batch["is_demo"].float().mean().item(), buffer

    share, buffer = demo_share(DQFD_DEMO_BONUS)
    p_demo, p_agent = (0.1 + DQFD_AGENT_EPS + DQFD_DEMO_BONUS) ** alpha, (0.1 + DQFD_AGENT_EPS) ** alpha
    expected = n_demo * p_demo / (n_demo * p_demo + n_agent * p_agent)
    assert buffer.sampler.priorities[:n_demo] == pytest.approx(0.1 + DQFD_AGENT_EPS + DQFD_DEMO_BONUS)
    assert share == pytest.approx(expected, abs=0.015)
    share_without, _ = demo_share(0.0)
    assert share_without == pytest.approx(n_demo / (n_demo + n_agent), abs=0.015)
    assert share > share_without + 0.2


# ----------------------------------------------------------------------------- demos kept


def test_demos_survive_wrap_around():
    capacity, n_demo = 16, 5
    demos = transitions(n_demo, 1000)
    buffer = make_prioritized_buffer(capacity, demos, batch_size=8)
    before = buffer[:n_demo].clone()
    written = 0
    for size in (1, 7, 13, 22, 0, 4):  # 3 × capacity = 48 agent transitions, one extend larger than the agent region
        if size == 0:
            buffer.add(transitions(1, written)[0])
            size = 1
        else:
            buffer.extend(transitions(size, written))
        written += size
        buffer.update_priority(torch.arange(len(buffer)), torch.rand(len(buffer)))
        buffer.sample()
    assert written == 3 * capacity and len(buffer) == capacity
    after = buffer[:]
    assert (after[:n_demo] == before).all(), "a demonstration changed"
    assert after[:n_demo]["observation"][:, 0].tolist() == [1000.0, 1001.0, 1002.0, 1003.0, 1004.0]
    assert after["is_demo"].squeeze(-1).tolist() == [True] * n_demo + [False] * (capacity - n_demo)
    # the agent region holds the last 11 agent transitions, in round-robin slots n_demo + (w mod 11)
    agent = after[n_demo:]["observation"][:, 0]
    w = torch.arange(written - (capacity - n_demo), written)
    assert torch.equal(agent[(w % (capacity - n_demo))], w.float())
    assert torch.equal(after["index"], torch.arange(capacity))
    assert buffer.write_count == n_demo + written


def test_writer_alone_in_a_plain_torchrl_buffer():
    """DemoKeepingWriter + DemoPrioritizedSampler in torchrl's own ReplayBuffer; update_priority through the buffer."""
    buffer = ReplayBuffer(storage=LazyTensorStorage(12), sampler=DemoPrioritizedSampler(12, alpha=1.0, n_demo=2),
                          writer=DemoKeepingWriter(2), generator=torch.Generator().manual_seed(0))
    buffer.extend(transitions(2, 1000))  # the first two writes are the kept demos
    buffer.extend(transitions(30))
    data, info = buffer.sample(64, return_info=True)
    assert set(info) == {"index", "priority_weight"} and info["priority_weight"].shape == (64,)
    assert torch.equal(data["is_demo"].squeeze(-1), info["index"] < 2)
    assert buffer[:2]["observation"][:, 0].tolist() == [1000.0, 1001.0]
    buffer.update_priority(info["index"], torch.zeros(64))
    touched = np.unique(info["index"].numpy())
    expected = DQFD_AGENT_EPS + DQFD_DEMO_BONUS * (touched < 2)
    np.testing.assert_allclose(buffer.sampler.priorities[touched], expected)


def test_factory_buffer_carries_index_and_weights_and_updates_from_the_batch():
    buffer = make_prioritized_buffer(32, transitions(4, 1000), batch_size=16, generator=torch.Generator().manual_seed(0))
    buffer.extend(transitions(10))
    batch = buffer.sample()
    assert batch["priority_weight"].shape == (16,) and batch["index"].dtype == torch.int64
    batch["td_error"] = torch.full((16,), 2.0)
    buffer.update_tensordict_priority(batch)
    assert buffer.sampler.priorities[batch["index"].numpy()].min() >= 2.0
    a = make_prioritized_buffer(32, transitions(4), generator=torch.Generator().manual_seed(5))
    b = make_prioritized_buffer(32, transitions(4), generator=torch.Generator().manual_seed(5))
    assert torch.equal(a.sample(50)["index"], b.sample(50)["index"])  # the buffer's generator drives the sampler


def test_state_dict_and_dumps_round_trip(tmp_path):
    def build():
        return make_prioritized_buffer(20, transitions(3, 1000), batch_size=8, beta_steps=100)

    buffer = build()
    buffer.extend(transitions(25))
    buffer.update_priority(torch.arange(20), torch.rand(20))
    for _ in range(7):
        buffer.sample()
    state = buffer.state_dict()
    restored = build()
    restored.load_state_dict(state)
    buffer.dumps(tmp_path / "rb")
    loaded = make_prioritized_buffer(20, batch_size=8, beta_steps=100)
    loaded.loads(tmp_path / "rb")
    torch.manual_seed(9)
    y = buffer.sample()  # the original's next batch (at step 7)
    for other in (restored, loaded):
        np.testing.assert_array_equal(other.sampler.priorities, buffer.sampler.priorities)
        np.testing.assert_allclose(other.sampler.tree._sum, buffer.sampler.tree._sum, rtol=1e-12)
        np.testing.assert_array_equal(other.sampler.tree._min, buffer.sampler.tree._min)
        assert other.sampler.steps == 7 and other.sampler.n_demo == 3 and other.writer.n_demo == 3
        assert other.sampler.max_priority == buffer.sampler.max_priority
        assert other.write_count == buffer.write_count and (other[:] == buffer[:]).all()
        assert other.sampler.beta == pytest.approx(0.4 + 0.6 * 7 / 100)
        torch.manual_seed(9)
        x = other.sample()
        assert torch.equal(x["index"], y["index"]) and torch.equal(x["priority_weight"], y["priority_weight"])
        other.extend(transitions(2, 500))  # writing continues where it stopped, demos kept
        assert other[:3]["observation"][:, 0].tolist() == [1000.0, 1001.0, 1002.0]
    with pytest.raises(ValueError, match="capacity 20"):
        DemoPrioritizedSampler(30).load_state_dict(buffer.sampler.state_dict())


# ----------------------------------------------------------------------------- errors


def test_bad_hyperparameters_raise():
    with pytest.raises(ValueError, match="alpha"):
        make_prioritized_buffer(10, alpha=-0.1)
    with pytest.raises(ValueError, match="beta0"):
        DemoPrioritizedSampler(10, beta0=1.5)
    with pytest.raises(ValueError, match="eps"):
        DemoPrioritizedSampler(10, eps=float("nan"))
    with pytest.raises(ValueError, match="demo_bonus"):
        DemoPrioritizedSampler(10, demo_bonus=-1.0)
    with pytest.raises(ValueError, match="capacity"):
        DemoPrioritizedSampler(0)


@pytest.mark.parametrize("capacity", [4, 5])
def test_capacity_must_exceed_the_demos(capacity):
    with pytest.raises(ValueError, match=rf"capacity {capacity} must exceed the 5 demonstrations.*capacity > 5"):
        make_prioritized_buffer(capacity, transitions(5))


def test_bad_priorities_raise_and_leave_the_priorities_unchanged():
    buffer = make_prioritized_buffer(10)
    buffer.extend(transitions(4))
    before = buffer.sampler.priorities
    with pytest.raises(ValueError, match=r"2 of 4 priorities are negative.*td_error\.abs\(\)"):
        buffer.update_priority(torch.arange(4), torch.tensor([0.1, -0.2, 0.3, -1.0]))
    with pytest.raises(ValueError, match=r"1 NaN of 4 priorities \(at slots \[2\]\).*NaN/inf"):
        buffer.update_priority(torch.arange(4), torch.tensor([0.1, 0.2, float("nan"), 0.3]))
    with pytest.raises(ValueError, match="1 infinite of 4"):
        buffer.update_priority(torch.arange(4), torch.tensor([0.1, float("inf"), 0.2, 0.3]))
    with pytest.raises(ValueError, match="3 priorities for 4 indices"):
        buffer.update_priority(torch.arange(4), torch.tensor([0.1, 0.2, 0.3]))
    with pytest.raises(IndexError, match=r"1 of 2 indices lie outside the 4 written slots"):
        buffer.update_priority(torch.tensor([1, 7]), torch.tensor([0.1, 0.2]))
    np.testing.assert_array_equal(buffer.sampler.priorities, before)


def test_sampling_an_empty_buffer_raises():
    with pytest.raises(RuntimeError, match="empty buffer.*extend"):
        make_prioritized_buffer(10).sample(4)
    storage = LazyTensorStorage(10)
    storage.set(torch.arange(3), transitions(3))  # written around the buffer: no priorities
    buffer = ReplayBuffer(storage=storage, sampler=DemoPrioritizedSampler(10), writer=DemoKeepingWriter())
    with pytest.raises(RuntimeError, match=r"none has a priority.*sampler\.extend"):
        buffer.sample(4)


def test_demo_writes_are_checked():
    buffer = make_prioritized_buffer(10)
    buffer.extend(transitions(2))
    with pytest.raises(RuntimeError, match="already holds 2 transitions"):
        seed_demos(buffer, transitions(3))
    demo_like = transitions(2)
    demo_like["is_demo"] = torch.ones(2, 1, dtype=torch.bool)
    with pytest.raises(ValueError, match="flagged is_demo=True would be written as agent data"):
        buffer.extend(demo_like)
    with pytest.raises(KeyError, match=r"lacks \['next/reward'\]"):
        buffer.extend(transitions(2).exclude(("next", "reward")))
    with pytest.raises(TypeError, match="DemoKeepingWriter"):
        seed_demos(ReplayBuffer(storage=LazyTensorStorage(10)), transitions(3))


def test_a_fixed_demo_share_draws_that_many_demo_rows_by_priority_with_its_own_weights():
    """demo_share ρ: round(ρ·B) rows among the demo slots and the rest among the agent slots, each by p^α within
    its group; w_i = (P(i) / min_j P(j))^−β with P(i) = ρ_g p_i^α / Σ_g p^α (hand-computed below)."""
    from robozoo.replay.prioritized import DemoPrioritizedSampler

    class Storage(list):
        pass

    sampler = DemoPrioritizedSampler(10, alpha=1.0, beta0=1.0, eps=0.0, demo_bonus=0.0, n_demo=2, demo_share=0.25)
    sampler.extend(torch.arange(5))
    sampler.update_priority(torch.arange(5), torch.tensor([1.0, 3.0, 1.0, 1.0, 2.0]))  # demos 1, 3; agent 1, 1, 2
    torch.manual_seed(0)
    counts, weights = np.zeros(5), {}
    for _ in range(2000):
        index, info = sampler.sample(Storage(range(5)), 8)
        assert (index[:2] < 2).all() and (index[2:] >= 2).all()  # exactly 2 of 8 from the demos
        np.add.at(counts, index.numpy(), 1)
        weights.update(zip(index.tolist(), info["priority_weight"].tolist()))
    assert np.allclose(counts[:2] / counts[:2].sum(), [0.25, 0.75], atol=0.02)  # p^α within the demo group
    assert np.allclose(counts[2:] / counts[2:].sum(), [0.25, 0.25, 0.5], atol=0.02)
    P = np.array([0.25 * 1 / 4, 0.25 * 3 / 4, 0.75 * 1 / 4, 0.75 * 1 / 4, 0.75 * 2 / 4])  # ρ_g p_i / Σ_g p
    assert np.allclose([weights[i] for i in range(5)], (P / P.min()) ** -1.0, rtol=1e-6)
    # with ε = 0 a zero TD error leaves a slot undrawable: the weights stay finite, and a group with no mass
    # gives its rows to the other
    sampler.update_priority(torch.tensor([2]), torch.tensor([0.0]))
    index, info = sampler.sample(Storage(range(5)), 8)
    assert (index != 2).all() and torch.isfinite(info["priority_weight"]).all() and (info["priority_weight"] > 0).all()
    sampler.update_priority(torch.tensor([3, 4]), torch.tensor([0.0, 0.0]))
    index, info = sampler.sample(Storage(range(5)), 8)
    assert (index < 2).all() and torch.isfinite(info["priority_weight"]).all()
    # proportional (None) while no agent row is stored; a share outside [0, 1] is refused
    only_demos = DemoPrioritizedSampler(10, alpha=1.0, eps=0.0, demo_bonus=0.0, n_demo=2, demo_share=0.25)
    only_demos.extend(torch.arange(2))
    assert (only_demos.sample(Storage(range(2)), 8)[0] < 2).all()
    with pytest.raises(ValueError, match="demo_share must be None"):
        DemoPrioritizedSampler(10, demo_share=1.5)
