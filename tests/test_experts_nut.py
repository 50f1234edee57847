"""Tests of the square-nut expert (robozoo.collectors.experts.nut_assembly).

The action logic is checked on hand-made TensorDicts (no simulator, milliseconds); one short
rollout in ``robosuite:NutAssemblySquare`` checks that it solves the task, grasp first.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
import torch
from tensordict import TensorDict

from robozoo.collectors.experts import EXPERTS
from robozoo.collectors.experts.nut_assembly import PEG_POS, TABLE_Z, SquareNutExpert, make_square_nut_expert

PEG = torch.tensor(PEG_POS)
NUT_Z = TABLE_Z + 0.01  # the nut's centre when it lies on the table


def _rot_z(yaw: float) -> torch.Tensor:
    c, s = math.cos(yaw), math.sin(yaw)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pose(pos, rot: torch.Tensor) -> torch.Tensor:
    pose = torch.eye(4)
    pose[:3, :3], pose[:3, 3] = rot, torch.as_tensor(pos, dtype=torch.float32)
    return pose


def _down(yaw: float) -> torch.Tensor:
    """Gripper pointing down, finger axis (grip-site x) at ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return torch.tensor([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def _td(eef_pos, eef_yaw, nut_pos, nut_yaw, *, gap=0.08, grasp=False) -> TensorDict:
    """One observation as the env gives it, batch [1]."""
    nut = _pose(nut_pos, _rot_z(nut_yaw))
    parked = _pose([10.0, 10.0, 10.0], torch.eye(3))  # the round nut, off the table in this task
    return TensorDict(
        eef_pose=_pose(eef_pos, _down(eef_yaw))[None, None],
        object_poses=torch.stack((nut, parked))[None],
        gripper=torch.tensor([[[gap / 2, -gap / 2]]]),
        subtask_signals=torch.tensor([[grasp, False]]),
        batch_size=[1],
    )


@pytest.fixture(scope="module")
def expert() -> SquareNutExpert:
    return SquareNutExpert(PEG_POS, table_z=TABLE_Z)


def _grasp_point(expert, nut_pos, nut_yaw) -> torch.Tensor:
    x, y, z = nut_pos
    return torch.tensor(
        [x + expert.handle_x * math.cos(nut_yaw), y + expert.handle_x * math.sin(nut_yaw), z + expert.grasp_offset]
    )


def test_descends_onto_the_handle_once_centred_turned_and_open(expert):
    nut_pos, nut_yaw = (-0.11, 0.17, NUT_Z), 0.3
    grasp_point = _grasp_point(expert, nut_pos, nut_yaw)
    yaw = float(expert.grasp_yaw(torch.tensor(nut_yaw, dtype=torch.float64)))
    above = grasp_point + torch.tensor([0.0, 0.0, 0.15])
    action = expert(_td(above.tolist(), yaw, nut_pos, nut_yaw))["action"][0]
    assert action.shape == (7,) and action.dtype == torch.float32
    assert action[2] == -1.0 and action[:2].abs().max() < 1e-3, f"centred and open: straight down, got {action}"
    assert action[3:6].abs().max() < 1e-3, f"already turned across the handle: no rotation, got {action}"
    assert action[6] == -1.0, "fingers stay open on the approach"


def test_approach_stays_high_and_moves_over_the_handle_when_off(expert):
    nut_pos, nut_yaw = (-0.11, 0.17, NUT_Z), 0.3
    grasp_point = _grasp_point(expert, nut_pos, nut_yaw)
    yaw = float(expert.grasp_yaw(torch.tensor(nut_yaw, dtype=torch.float64)))
    eef = grasp_point + torch.tensor([-0.1, -0.1, expert.hover])  # 14 cm off in xy, at hover height
    action = expert(_td(eef.tolist(), yaw, nut_pos, nut_yaw))["action"][0]
    assert action[0] > 0.5 and action[1] > 0.5, f"must head for the handle (+x, +y), got {action}"
    assert abs(action[2]) < 1e-3, f"must not descend while 14 cm off, got dz={action[2]}"
    half_open = expert(_td(grasp_point.tolist(), yaw, nut_pos, nut_yaw, gap=0.0))["action"][0]
    assert half_open[6] == -1.0 and half_open[2] > 0, "closed fingers at the grasp point (a miss): open and back up"


def test_grasp_yaw_is_across_the_handle_and_inside_the_wrist_range(expert):
    for nut_yaw in torch.linspace(-math.pi, math.pi, 73, dtype=torch.float64):
        g = expert.grasp_yaw(nut_yaw)
        assert abs(math.cos(g - nut_yaw)) < 1e-9, f"nut yaw {nut_yaw:.2f}: finger axis {g:.2f} not across the handle"
        lo, hi = expert.yaw_limits
        assert lo <= g <= hi, f"nut yaw {nut_yaw:.2f}: grasp yaw {g:.2f} outside the wrist range {expert.yaw_limits}"
        approach = g - expert.grasp_ref_yaw
        assert abs(approach) <= math.pi / 2 + 1e-9, f"nut yaw {nut_yaw:.2f}: approach turn {approach:.2f} > 90 deg"
        turn = expert.carry_turn(nut_yaw, g)
        assert abs(turn) <= 0.75 * math.pi + 1e-9, f"nut yaw {nut_yaw:.2f}: carry turn {turn:.2f} > 135 deg"
        assert lo <= g + turn <= hi, f"nut yaw {nut_yaw:.2f}: hand ends at yaw {g + turn:.2f}, outside the wrist range"
        handle = nut_yaw + turn
        assert min(abs(math.sin((handle - d) / 2)) for d in expert.handle_yaws) < 1e-9, f"handle ends at {handle:.2f}"


def test_closes_at_the_grasp_point_and_keeps_closing(expert):
    nut_pos, nut_yaw = (-0.11, 0.17, NUT_Z), -2.0
    grasp_point = _grasp_point(expert, nut_pos, nut_yaw)
    yaw = float(expert.grasp_yaw(torch.tensor(nut_yaw, dtype=torch.float64)))
    action = expert(_td(grasp_point.tolist(), yaw, nut_pos, nut_yaw))["action"][0]
    assert action[6] == 1.0 and action[3:6].abs().max() == 0, f"at the grasp point: close, hold the turn, got {action}"
    # closing (fingers half shut) and pushed 1.2 cm off: keep closing, servo back
    off = grasp_point + torch.tensor([0.012, 0.0, 0.0])
    closing = expert(_td(off.tolist(), yaw, nut_pos, nut_yaw, gap=0.05))["action"][0]
    assert closing[6] == 1.0 and closing[0] < 0, f"closing fingers must keep closing and servo back, got {closing}"


def test_carry_lifts_first_then_travels_over_the_peg(expert):
    nut_pos, nut_yaw = (-0.11, 0.17, NUT_Z + 0.005), math.pi  # just grasped, handle already at -x
    eef = _grasp_point(expert, nut_pos, nut_yaw)
    low = expert(_td(eef.tolist(), math.pi / 2, nut_pos, nut_yaw, gap=0.031, grasp=True))["action"][0]
    assert low[6] == 1.0 and low[2] == 1.0, f"grasped: hold and lift, got {low}"
    assert low[:2].abs().max() < 1e-3, f"low and away from the peg: no sideways motion yet, got {low}"
    high_nut = (-0.11, 0.17, expert.peg_top + expert.clear)
    eef = _grasp_point(expert, high_nut, nut_yaw)
    high = expert(_td(eef.tolist(), math.pi / 2, high_nut, nut_yaw, gap=0.031, grasp=True))["action"][0]
    assert high[0] == 1.0 and high[1] < -0.5, f"clear of the peg: travel towards it (+x, -y), got {high}"
    assert high[6] == 1.0


def test_carry_turns_the_nut_and_moves_the_hand_rigidly_with_it(expert):
    nut_yaw = math.pi - 0.4  # handle 23 degrees off -x: turn it 0.4 rad counter-clockwise
    nut_pos = (float(PEG[0]), float(PEG[1]), expert.peg_top + expert.clear)
    eef = _grasp_point(expert, nut_pos, nut_yaw)
    eef_yaw = nut_yaw - math.pi / 2
    action = expert(_td(eef.tolist(), eef_yaw, nut_pos, nut_yaw, gap=0.031, grasp=True))["action"][0]
    assert action[5] > 0.5, f"must turn counter-clockwise about the vertical, got {action}"
    assert action[2] > -1e-4, f"still turning: must not descend onto the peg, got {action}"
    # the hand orbits the nut centre: it heads for the nut->hand arm turned by 0.4 rad
    arm = eef - torch.tensor(nut_pos)
    target = torch.tensor(nut_pos) + _rot_z(0.4) @ arm
    expected = torch.sign(target[:2] - eef[:2])
    assert torch.equal(torch.sign(action[:2]), expected), f"hand must orbit the nut ({expected}), got {action}"


def test_inserts_when_aligned_and_releases_when_down(expert):
    nut_yaw, eef_yaw = math.pi, math.pi / 2
    over = (float(PEG[0]), float(PEG[1]), expert.peg_top + 0.02)
    eef = _grasp_point(expert, over, nut_yaw)
    down = expert(_td(eef.tolist(), eef_yaw, over, nut_yaw, gap=0.031, grasp=True))["action"][0]
    assert down[2] == pytest.approx(-expert.descend_speed), f"aligned over the peg: slide down gently, got {down}"
    assert down[6] == 1.0
    off = (float(PEG[0]) + 0.01, float(PEG[1]), expert.peg_top + 0.02)  # 1 cm off the axis: stay above
    eef = _grasp_point(expert, off, nut_yaw)
    stay = expert(_td(eef.tolist(), eef_yaw, off, nut_yaw, gap=0.031, grasp=True))["action"][0]
    assert stay[2] >= 0 and stay[0] < 0, f"off the axis: re-centre above the peg top, got {stay}"
    low = (float(PEG[0]), float(PEG[1]), expert.release_z - 0.005)
    eef = _grasp_point(expert, low, nut_yaw)
    release = expert(_td(eef.tolist(), eef_yaw, low, nut_yaw, gap=0.031, grasp=True))["action"][0]
    assert release[6] == -1.0 and release[2] == 0, f"nut down the peg: open where it is, got {release}"
    retreat = expert(_td(eef.tolist(), eef_yaw, low, nut_yaw, gap=0.08))["action"][0]
    assert retreat[6] == -1.0 and retreat[2] == 1.0, f"released, fingers open: rise, got {retreat}"


def test_batched_input_matches_one_by_one(expert):
    tds = [
        _td((-0.05, 0.1, 1.0), 1.6, (-0.11, 0.17, NUT_Z), 0.5),
        _td((0.0, 0.1, 0.95), 0.0, (-0.05, 0.1, 0.94), -1.57, gap=0.031, grasp=True),
        _td((0.17, 0.1, 0.86), 1.57, (0.23, 0.1, 0.85), math.pi, gap=0.031, grasp=True),
    ]
    one_by_one = torch.cat([expert(td.clone())["action"] for td in tds])
    batched = expert(torch.cat(tds))["action"]
    assert batched.shape == (3, 7) and torch.allclose(batched, one_by_one, atol=1e-6)
    assert batched.abs().max() <= 1.0


def test_wrong_shapes_name_the_env_to_make(expert):
    td = _td((0.0, 0.0, 1.0), 1.57, (-0.11, 0.17, NUT_Z), 0.0)
    td["object_poses"] = td["object_poses"][:, :1]  # one object, as robosuite:Lift gives
    wanted = r"object_poses \[\.\.\., 2, 4, 4\].*make_env\('robosuite:NutAssemblySquare'\)"
    with pytest.raises(ValueError, match=wanted):
        expert(td)
    with pytest.raises(ValueError, match="peg_pos must be a finite"):
        SquareNutExpert((0.23, 0.1))
    with pytest.raises(ValueError, match="kp_pos must be > 0"):
        SquareNutExpert(PEG_POS, kp_pos=0.0)


def test_registered_and_factory_without_simulator():
    assert "robosuite:NutAssemblySquare" in EXPERTS

    class Batched:  # e.g. a SerialEnv: a spec but no robosuite_env
        spec = "robosuite:NutAssemblySquare"

    expert = make_square_nut_expert(Batched())
    assert torch.allclose(expert.peg_pos, torch.tensor(PEG_POS, dtype=torch.float64))

    class Other:
        spec = "robosuite:Lift"

    with pytest.raises(ValueError, match="expected a robosuite:NutAssemblySquare env"):
        make_square_nut_expert(Other())


def test_expert_solves_square_nut_and_grasp_comes_first():
    from robozoo.collectors.experts import make_expert
    from robozoo.envs import make_env

    env = make_env("robosuite:NutAssemblySquare", horizon=SIM_STEPS)
    expert = make_expert(env)
    peg = env.robosuite_env.sim.data.body_xpos[env.robosuite_env.peg1_body_id]
    assert torch.allclose(expert.peg_pos, torch.as_tensor(peg, dtype=torch.float64)), "factory must read peg1"
    env.set_seed(SIM_SEED)
    td = env.rollout(SIM_STEPS, expert)
    success, grasp = td["next", "success"][:, 0], td["next", "subtask_signals"][:, 0]
    assert success.any(), f"seed {SIM_SEED}: the nut is not on the peg after {SIM_STEPS} steps"
    first = int(success.float().argmax())
    assert not td["subtask_signals"][0, 0] and grasp[:first].any(), f"grasp must turn on before success (step {first})"


SIM_SEED, SIM_STEPS = 5, 100  # seed 5 succeeds at about step 85
