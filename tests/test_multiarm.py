"""DexMimicGen's scheduler and constraints on toy two-arm subtask lists (no env)."""

import pytest

from robozoo.collectors.mimicgen.multiarm import Coordination, MultiArmSpec, Ordering, simulate_schedule
from robozoo.collectors.mimicgen.spec import Subtask


def test_parallel_queues_advance_independently():
    s = simulate_schedule([[3, 2], [5]])
    assert s == {(0, 0): (0, 3), (0, 1): (3, 5), (1, 0): (0, 5)}


def test_a_coordinated_pair_starts_together_and_ends_on_the_same_step():
    pair = Coordination((0, 1), (1, 1), "replay")
    s = simulate_schedule([[3, 4], [5, 2]], coordination=[pair])
    assert s[(0, 1)][1] == s[(1, 1)][1] == 9  # both end at 9: arm 1 was ready at 5, the shorter one is padded
    assert s[(0, 1)][0] == 5 and s[(1, 1)][0] == 7
    assert s[(0, 0)] == (0, 3) and s[(1, 0)] == (0, 5)


@pytest.mark.parametrize("gap", [0, 2])
def test_a_sequential_pair_never_overlaps(gap):
    s = simulate_schedule([[3, 4], [2, 2]], ordering=[Ordering((0, 0), (1, 1), gap)])
    assert s[(1, 1)][0] >= s[(0, 0)][1] + gap  # arm 1's second subtask waits for arm 0's first
    assert s[(1, 0)] == (0, 2) and s[(0, 1)] == (3, 7)  # the rest runs in parallel


def _spec(**kw):
    arm = (Subtask("a", "s0"), Subtask("b"))
    return MultiArmSpec("robosuite:TwoArmLift", (arm, arm), **kw)


def test_bad_constraints_are_refused_before_any_step():
    with pytest.raises(ValueError, match="subtask 5 of arm 0, which does not exist"):
        _spec(ordering=(Ordering((0, 5), (1, 0)),))
    with pytest.raises(ValueError, match="form a cycle"):
        _spec(ordering=(Ordering((0, 1), (1, 0)), Ordering((1, 1), (0, 0))))
    with pytest.raises(ValueError, match="form a cycle"):  # through a coordination
        _spec(coordination=(Coordination((0, 0), (1, 0)),), ordering=(Ordering((0, 1), (1, 0)),))
    with pytest.raises(ValueError, match="pairs two arms"):
        Coordination((0, 0), (0, 1))
    with pytest.raises(ValueError, match="2 arm\\(s\\) but the env has 1"):
        _spec().check(["a", "b"], ["s0"], n_arms=1)
    _spec(coordination=(Coordination((0, 1), (1, 1)),), ordering=(Ordering((0, 0), (1, 1)),)).check(
        ["a", "b"], ["s0"], n_arms=2)  # a valid spec passes
