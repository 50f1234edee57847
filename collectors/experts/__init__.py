"""Scripted experts: TensorDictModules that solve a task from its observation keys.

``make_expert(env)`` picks the expert for an env by its spec. Experts read only the
TensorDict (observation, poses, gripper, subtask signals), never the simulator, so
they also drive hardware whose poses come from a detector.
"""

from __future__ import annotations

from typing import Callable

from tensordict.nn import TensorDictModuleBase

__all__ = ["make_expert", "EXPERTS"]


def _zoo(env):
    from .zoo import make_ik_baseline

    return make_ik_baseline(env)


def _kinova(env):
    from ...envs.kinova import RADIUS_RANGE
    from .kinova import KinovaReachExpert

    options = env.env_args()["env_kwargs"]  # also on the SerialEnv that num_envs=K gives
    return KinovaReachExpert(options["step_size"], options["actions"] == "discrete", r_max=RADIUS_RANGE[1])


def _reacher(env):
    from .reacher import ReacherExpert

    return ReacherExpert()


def _lift(env):
    from .lift import LiftExpert

    return LiftExpert()


def _stack(env):
    from .pick_place import make_stack_expert

    return make_stack_expert(env)


def _pick_place_can(env):
    from .pick_place import make_pick_place_can_expert

    return make_pick_place_can_expert(env)  # reads the can's bin centre from env once


def _square_nut(env):
    from .nut_assembly import make_square_nut_expert

    return make_square_nut_expert(env)  # reads the square peg's position from env once


def _tabletop(env):
    from .tabletop import TabletopExpert

    return TabletopExpert(env.task)  # the task fixes the instance's dimensions


def _two_arm_lift(env):
    from .two_arm import make_two_arm_lift_expert

    return make_two_arm_lift_expert(env)  # reads the handles' place on the pot from env once


def _two_arm_handover(env):
    from .two_arm import TwoArmHandoverExpert

    return TwoArmHandoverExpert(env.controller_frames())


def _two_arm_transport(env):
    from .transport import TwoArmTransportExpert

    return TwoArmTransportExpert(env.controller_frames())


#: spec -> factory(env) -> expert module.
EXPERTS: dict[str, Callable] = {
    "zoo:reach-2dof": _zoo,
    "zoo:reach-3dof": _zoo,
    "zoo:reach-4dof": _zoo,
    "zoo:place-2d": _zoo,
    "zoo:kinova-reach": _kinova,
    "real:kinova": _kinova,  # the same task on the arm (hardware/kinova_env.py)
    "zoo:tabletop": _tabletop,
    "dmc:reacher-easy": _reacher,
    "dmc:reacher-hard": _reacher,
    "robosuite:Lift": _lift,
    "robosuite:Stack": _stack,
    "robosuite:PickPlaceCan": _pick_place_can,
    "robosuite:NutAssemblySquare": _square_nut,
    "robosuite:TwoArmLift": _two_arm_lift,
    "robosuite:TwoArmHandover": _two_arm_handover,
    "robosuite:TwoArmTransport": _two_arm_transport,
}


def make_expert(env) -> TensorDictModuleBase:
    """The scripted expert for ``env`` (looked up by ``env.spec``).

    Raises:
        KeyError: no expert for this task; the message lists the tasks that have one.
    """
    spec = getattr(env, "spec", None)
    if spec not in EXPERTS:
        raise KeyError(f"no scripted expert for env {spec!r}: experts exist for {sorted(EXPERTS)}")
    return EXPERTS[spec](env)
