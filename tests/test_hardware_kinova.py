"""hardware/kinova.py against a fake ``kortex_api`` in sys.modules: the calls of Kinova's examples, recorded."""

import math
import socket
import sys
import threading
import time
import types

import numpy as np
import pytest

from robozoo.hardware import HardwareError, SafetyLimits
from robozoo.hardware.kinova import (INSTALL, LIMITS, KinovaGen3, KortexArm, from_arm_degrees, gen3_limits,
                                     to_arm_degrees)

ACTION_END, ACTION_ABORT = 1, 2  # Base_pb2.ActionEvent values (any distinct ints do for the fake)
START_DEG = [0.0, 25.8, 0.0, 108.3, 0.0, 34.4, 270.0]  # about the sim's HOME_QPOS, as the arm reports it


class KServerException(Exception):  # what the API raises when the arm refuses a call
    def get_error_code(self):
        return 9

    def get_error_sub_code(self):
        return 42


class Msg(types.SimpleNamespace):
    """A protobuf message with plain fields."""


class Repeated(list):
    def add(self):
        self.append(Msg())
        return self[-1]


class JointAngles(Msg):  # Base_pb2.JointAngles: a repeated joint_angles field
    def __init__(self):
        super().__init__(joint_angles=Repeated())


class Action(Msg):  # Base_pb2.Action: reach_joint_angles (ConstrainedJointAngles) .joint_angles (JointAngles)
    def __init__(self):
        super().__init__(reach_joint_angles=Msg(joint_angles=JointAngles()))


class FakeArm:
    """The arm's state and every call it received (``calls``); knobs for the failures."""

    def __init__(self):
        self.deg = list(START_DEG)
        self.calls, self.callback = [], None
        self.actuators, self.abort, self.silent, self.fail = 7, False, False, {}  # fail: call name -> exception

    def record(self, name, *args):
        self.calls.append((name, *args))
        if name in self.fail:
            raise self.fail[name]

    @property
    def moves(self):
        return [c[1] for c in self.calls if c[0] == "ExecuteAction"]


def fake_kortex(arm: FakeArm) -> dict:
    """The kortex_api modules the adapter imports, over ``arm``."""

    class TCPTransport:
        def connect(self, ip, port):
            arm.record("connect", ip, port)

        def disconnect(self):
            arm.record("disconnect")

    class RouterClient:
        basicErrorCallback = staticmethod(lambda e: None)

        def __init__(self, transport, callback):
            self.transport = transport

    class SessionManager:
        def __init__(self, router):
            pass

        def CreateSession(self, info):
            arm.record("CreateSession", info.username, info.password, info.connection_inactivity_timeout)

        def CloseSession(self, options):
            arm.record("CloseSession", options.timeout_ms)

    class BaseClient:
        def __init__(self, router):
            pass

        def GetActuatorCount(self):
            arm.record("GetActuatorCount")
            return Msg(count=arm.actuators)

        def SetServoingMode(self, info):
            arm.record("SetServoingMode", info.servoing_mode)

        def OnNotificationActionTopic(self, callback, options):
            arm.record("OnNotificationActionTopic")
            arm.callback = callback
            return "handle"

        def Unsubscribe(self, handle):
            arm.record("Unsubscribe", handle)

        def ExecuteAction(self, action):
            angles = action.reach_joint_angles.joint_angles.joint_angles
            arm.record("ExecuteAction", [a.value for a in angles])
            assert [a.joint_identifier for a in angles] == list(range(7))
            if arm.silent:
                return
            if not arm.abort:
                arm.deg = [a.value for a in angles]
            event = Msg(action_event=ACTION_ABORT if arm.abort else ACTION_END, abort_details=7)
            threading.Thread(target=arm.callback, args=(event,)).start()  # notifications come on another thread

        def ComputeForwardKinematics(self, angles):
            arm.record("ComputeForwardKinematics")
            q2 = math.radians([a.value for a in angles.joint_angles][1])
            return Msg(x=0.4 * math.sin(q2), y=0.0, z=0.7 - 0.4 * (1 - math.cos(q2)))  # a tool that dips as j2 leans

        def Stop(self):
            arm.record("Stop")

        def ApplyEmergencyStop(self):
            arm.record("ApplyEmergencyStop")

    class BaseCyclicClient:
        def __init__(self, router):
            pass

        def RefreshFeedback(self):
            arm.record("RefreshFeedback")
            return Msg(actuators=[Msg(position=d) for d in arm.deg])

    base_pb2 = dict(Action=Action, JointAngles=JointAngles, ServoingModeInformation=Msg, NotificationOptions=Msg,
                    SINGLE_LEVEL_SERVOING=2, ACTION_END=ACTION_END, ACTION_ABORT=ACTION_ABORT)
    specs = {
        "kortex_api": {}, "kortex_api.autogen": {}, "kortex_api.autogen.messages": {},
        "kortex_api.autogen.client_stubs": {},
        "kortex_api.TCPTransport": dict(TCPTransport=TCPTransport),
        "kortex_api.RouterClient": dict(RouterClient=RouterClient, RouterClientSendOptions=Msg),
        "kortex_api.SessionManager": dict(SessionManager=SessionManager),
        "kortex_api.autogen.messages.Session_pb2": dict(CreateSessionInfo=Msg),
        "kortex_api.autogen.messages.Base_pb2": base_pb2,
        "kortex_api.autogen.client_stubs.BaseClientRpc": dict(BaseClient=BaseClient),
        "kortex_api.autogen.client_stubs.BaseCyclicClientRpc": dict(BaseCyclicClient=BaseCyclicClient),
    }
    mods = {}
    for name, attrs in specs.items():
        mods[name] = types.ModuleType(name)
        mods[name].__dict__.update(attrs)
    return mods


@pytest.fixture
def arm(monkeypatch):
    fake = FakeArm()
    for name, mod in fake_kortex(fake).items():
        monkeypatch.setitem(sys.modules, name, mod)
    return fake


@pytest.fixture
def port():
    """Something listening on localhost, for the adapter's TCP probe (the fake transport does the rest)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(8)
        yield s.getsockname()[1]


def gen3(port, **kw):
    return KinovaGen3("127.0.0.1", port=port, password="secret", **kw)


def names(arm, since=0):
    return [c[0] for c in arm.calls[since:]]


def test_degrees_at_the_boundary_and_the_joint_layout():
    assert to_arm_degrees(-math.pi / 2) == 270.0 and to_arm_degrees(-1e-17) == 0.0
    assert to_arm_degrees(0.5) == pytest.approx(28.6479, abs=1e-4)
    assert from_arm_degrees(270.0) == pytest.approx(-math.pi / 2)
    assert from_arm_degrees(359.0) == pytest.approx(math.radians(-1))
    assert LIMITS["joint_2.pos"][1] == pytest.approx(math.radians(128.9))
    assert LIMITS["joint_1.pos"] == (-math.pi, math.pi)
    assert list(KortexArm().observation_features) == [f"joint_{i}.pos" for i in range(1, 8)]


def test_the_sim_kinova_has_the_same_joints_in_the_same_order_and_its_home_is_in_range():
    """zoo:kinova-reach's MJCF (read, not imported: importing the env takes seconds): Actuator1..7 in qpos
    order, 2/4/6 limited (and wider than the real arm), and HOME_QPOS inside the real ranges."""
    import ast
    import importlib.util
    import xml.etree.ElementTree as ET
    from pathlib import Path

    src = (Path(__file__).resolve().parents[1] / "envs" / "kinova.py").read_text()
    home = next(node.value for node in ast.parse(src).body if isinstance(node, ast.AnnAssign | ast.Assign)
                and "HOME_QPOS" in ast.unparse(node.targets[0] if isinstance(node, ast.Assign) else node.target))
    home = eval(compile(ast.Expression(home), "HOME_QPOS", "eval"), {"np": np, "math": math})
    assert len(home) == 7 and all(lo <= q <= hi for q, (lo, hi) in zip(home, LIMITS.values()))
    spec = importlib.util.find_spec("robosuite")
    if spec is None:
        pytest.skip("robosuite (the sim's model files) is not installed")
    xml = Path(spec.submodule_search_locations[0]) / "models/assets/robots/kinova3/robot.xml"
    joints = [j for j in ET.parse(xml).iter("joint")]
    assert [j.get("name") for j in joints] == [f"Actuator{i}" for i in range(1, 8)]
    for j, (lo, hi) in zip(joints, LIMITS.values()):
        if j.get("limited") == "true":
            sim_lo, sim_hi = map(float, j.get("range").split())
            assert sim_lo <= lo < hi <= sim_hi  # the real arm's range is the narrower one: sim poses get clamped
        else:
            assert (lo, hi) == (-math.pi, math.pi)


def test_connect_observe_and_disconnect_stops_the_arm_and_closes_the_session(arm, port):
    robot = gen3(port)
    with robot:
        assert robot.is_connected
        assert ("connect", "127.0.0.1", port) in arm.calls and ("CreateSession", "admin", "secret", 2000) in arm.calls
        assert ("SetServoingMode", 2) in arm.calls and "OnNotificationActionTopic" in names(arm)
        obs = robot.get_observation()
        assert obs["joint_7.pos"] == pytest.approx(-math.pi / 2)
        assert obs["joint_4.pos"] == pytest.approx(math.radians(108.3))
        n = len(arm.calls)
    after = names(arm, n)
    assert "Stop" in after and after.index("Stop") < after.index("CloseSession") < after.index("disconnect")
    assert ("Unsubscribe", "handle") in arm.calls and not robot.is_connected
    robot.disconnect()  # twice is harmless


def test_an_in_limit_command_reaches_the_arm_in_degrees_and_is_returned(arm, port):
    with gen3(port) as robot:
        cmd = {**robot.get_observation(), "joint_2.pos": 0.5, "joint_6.pos": 0.55}
        sent = robot.send_action(cmd)
        assert sent == pytest.approx(cmd) and not robot.violations
        assert arm.moves[-1][1] == pytest.approx(28.6479, abs=1e-4) and arm.moves[-1][6] == pytest.approx(270.0)
        time.sleep(0.06)  # min_period
        back = robot.send_action({**sent, "joint_1.pos": -0.05})  # a small step across the arm's 0/360 seam
        assert arm.moves[-1][0] == pytest.approx(360 - math.degrees(0.05)) and back["joint_1.pos"] == -0.05
        assert robot.get_observation()["joint_1.pos"] == pytest.approx(-0.05)


def test_out_of_limit_large_step_nan_and_out_of_box_commands_are_clamped_or_refused(arm, port):
    limits = gen3_limits(workspace=([-1, -1, 0.5], [1, 1, 1.5]), min_period=0.0)
    with gen3(port, safety=limits) as robot:
        here = robot.get_observation()
        sent = robot.send_action({**here, "joint_4.pos": 3.0})  # past +147.8 deg, and a 1.1 rad step
        assert sent["joint_4.pos"] == pytest.approx(here["joint_4.pos"] + 0.1)
        assert any("joint limits" in v for v in limits.violations) and any("max_relative_target" in v
                                                                          for v in limits.violations)
        assert arm.moves[-1][3] == pytest.approx(108.3 + math.degrees(0.1), abs=1e-4)  # only the checked one
        n = len(arm.moves)
        assert robot.send_action({**here, "joint_2.pos": float("nan")}) == robot.get_observation()
        assert "non-finite" in limits.violations[-1]
        assert robot.send_action({k: v for k, v in here.items() if k != "joint_3.pos"}) == robot.get_observation()
        assert "lacks" in limits.violations[-1]
        limits.max_relative_target = None
        assert robot.send_action({**here, "joint_2.pos": 2.0}) == robot.get_observation()  # the tool at z 0.43 m
        assert "outside the workspace" in limits.violations[-1] and "ComputeForwardKinematics" in names(arm)
        assert len(arm.moves) == n  # nothing refused reached the arm
        wide = robot.limits.joint_limits["joint_2.pos"][1]
        assert all(abs(from_arm_degrees(m[1])) <= wide + 1e-9 for m in arm.moves)
        with pytest.raises(ValueError, match="outside the joint ranges: joint_2.pos=2.5; nothing was sent"):
            robot.robot.send_action({**here, "joint_2.pos": 2.5})  # the bare adapter keeps the hard ranges too
        assert len(arm.moves) == n


def test_the_watchdog_stops_the_arm_when_commands_stop(arm, port):
    with gen3(port, safety=gen3_limits(watchdog_s=0.2)) as robot:
        robot.send_action(robot.get_observation())
        n = len(arm.calls)
        deadline = time.monotonic() + 5.0
        while not robot.stopped_by_watchdog and time.monotonic() < deadline:
            time.sleep(0.02)
        assert robot.stopped_by_watchdog == 1 and "Stop" in names(arm, n) and "watchdog" in robot.violations[-1]


def test_arm_errors_become_hardware_errors_and_a_safe_stop(arm, port):
    robot = gen3(port, move_timeout=0.2)
    robot.connect()
    here = robot.get_observation()
    arm.fail["ExecuteAction"] = KServerException("device busy")
    n = len(arm.calls)
    with pytest.raises(HardwareError, match="ExecuteAction failed.*device busy.*error code 9, sub-code 42.*stopped"):
        robot.send_action(here)
    assert "Stop" in names(arm, n)
    del arm.fail["ExecuteAction"]
    arm.abort, n = True, len(arm.calls)
    time.sleep(0.06)
    with pytest.raises(HardwareError, match="aborted it \\(abort_details 7"):
        robot.send_action(here)
    assert "Stop" in names(arm, n)
    arm.abort, arm.silent, n = False, True, len(arm.calls)
    time.sleep(0.06)
    with pytest.raises(HardwareError, match="no ACTION_END within 0.2 s"):
        robot.send_action(here)
    assert "Stop" in names(arm, n)
    arm.fail["RefreshFeedback"], n = ConnectionResetError("link down"), len(arm.calls)
    with pytest.raises(HardwareError, match="RefreshFeedback failed.*link down.*stopped"):
        robot.get_observation()
    arm.fail["Stop"], arm.fail["ApplyEmergencyStop"] = KServerException("gone"), KServerException("gone")
    with pytest.raises(HardwareError, match="STOPPING FAILED: press the hardware e-stop"):
        robot.get_observation()
    del arm.fail["Stop"]
    assert names(arm, n).count("ApplyEmergencyStop") == 1  # Stop failed: escalated
    del arm.fail["RefreshFeedback"], arm.fail["ApplyEmergencyStop"]
    robot.disconnect()
    assert "CloseSession" in names(arm)


def test_a_missing_wrong_or_silent_arm_is_a_clear_error(arm, port):
    with socket.socket() as s:  # a port where nothing listens
        s.bind(("127.0.0.1", 0))
        closed = s.getsockname()[1]
    with pytest.raises(HardwareError, match="does not answer.*Ethernet cable"):
        KinovaGen3("127.0.0.1", port=closed).connect()
    arm.fail["CreateSession"] = KServerException("wrong credentials")
    with pytest.raises(HardwareError, match="could not open or set up a session.*wrong credentials.*password"):
        gen3(port).connect()
    assert arm.calls[-1] == ("disconnect",)  # the transport was closed again
    del arm.fail["CreateSession"]
    arm.fail["connect"] = ConnectionRefusedError("refused")
    with pytest.raises(HardwareError, match="could not open or set up a session.*refused"):
        gen3(port).connect()
    del arm.fail["connect"]
    arm.actuators = 6
    with pytest.raises(HardwareError, match="has 6 actuators; this adapter drives the 7-DoF Gen3"):
        gen3(port).connect()
    with pytest.raises(HardwareError, match="not connected"):
        KortexArm().get_observation()


def test_a_missing_kortex_api_names_the_manual_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "kortex_api", None)  # what an absent package looks like to import
    with pytest.raises(HardwareError, match="kortex_api-2.6.0.post3-py3-none-any.whl.*pip install.*protobuf==3.5.1"):
        KinovaGen3().connect()
    assert "artifactory.kinovaapps.com" in INSTALL
    with pytest.raises(ValueError, match="workspace box needs fk"):  # the safety layer's own check still applies
        from robozoo.hardware import SafeRobot

        SafeRobot(KortexArm(), SafetyLimits(dict(LIMITS), workspace=([0, 0, 0], [1, 1, 1])))
    assert np.isfinite(list(LIMITS["joint_4.pos"])).all()


def _real_kinova(port, min_period=0.0, **task):
    from robozoo.envs import make_env

    safety = gen3_limits(workspace=None, min_period=min_period, watchdog_s=None)  # the fake's FK is a toy
    return make_env("real:kinova", ip="127.0.0.1", port=port, password="secret", safety=safety, **task)


def test_real_kinova_runs_the_sim_expert_on_the_arm_as_the_sim_does(arm, port):
    """The sim's task and expert, unchanged, on the (fake) arm: each command within the safety layer's 0.1 rad,
    the twin mirroring the reported joints, and the same episodes as zoo:kinova-reach from the same seed."""
    import torch

    from robozoo.collectors import make_expert
    from robozoo.envs import make_env

    real, sim = _real_kinova(port, max_steps=60), make_env("zoo:kinova-reach", max_steps=60)
    assert real.spec == "real:kinova" and real.replayable is False
    expert = make_expert(real)
    outcomes = {}
    for name, env in (("real", real), ("sim", sim)):
        env.set_seed(3)
        outcomes[name] = []
        for _ in range(3):
            td = env.reset()
            for _ in range(60):
                td = env.step(expert(td))["next"]
                if td["done"].item():
                    break
            outcomes[name].append((bool(td["success"].item()), td["observation"][:3].clone()))
    assert [s for s, _ in outcomes["real"]] == [s for s, _ in outcomes["sim"]] and sum(s for s, _ in outcomes["sim"]) >= 2
    for (_, eef_real), (_, eef_sim) in zip(outcomes["real"], outcomes["sim"]):
        assert torch.allclose(eef_real, eef_sim, atol=5e-3)  # the start is reached to 1e-3 rad, not exactly
    moves = np.radians(np.array(arm.moves))
    steps = np.abs((np.diff(moves, axis=0) + np.pi) % (2 * np.pi) - np.pi)  # joint steps between commands
    assert len(moves) > 20 and steps.max() <= 0.1 + 1e-9
    assert np.allclose(real.qpos, np.array([from_arm_degrees(d) for d in arm.deg]))  # the twin is the arm
    real.close()
    assert not real.robot.is_connected


def test_real_kinova_never_sends_a_pose_that_touches_a_virtual_obstacle(arm, port):
    env = _real_kinova(port, n_obstacles=1, actions="continuous")
    env.set_seed(0)
    env.reset()
    eef, q = env.eef_position, env.qpos
    state = np.concatenate([q, eef + [0.0, 0.0, -0.3], eef + [0.0, 0.0, -0.06], [0.05]])  # a sphere just below the hand
    env.reset_to(state)
    sent = len(arm.moves)
    td = env.step(env.full_action_spec.zero().update({"action": torch_tensor([0.0, 0.0, -1.0])}))["next"]
    assert len(arm.moves) == sent and env.blocked == 1  # the arm was not asked to go there
    assert td["reward"].item() == -10 and td["terminated"].item()
    assert np.allclose(np.array([from_arm_degrees(d) for d in arm.deg]), q, atol=1e-3)  # it stands where it was


def test_real_kinova_bad_options_are_named(arm, port):
    from robozoo.envs import EnvOptionError, make_env

    with pytest.raises(EnvOptionError, match="one arm: num_envs"):
        make_env("real:kinova", num_envs=4)
    with pytest.raises(EnvOptionError, match="valid real tasks are \\['real:braccio', 'real:kinova'\\]"):
        make_env("real:ur5")
    with pytest.raises(EnvOptionError, match="n_obstacles"):
        _real_kinova(port, n_obstacles=12)


def test_real_kinova_keeps_to_the_rate_limit_and_its_options_rebuild_it(arm, port):
    """At the Gen3's 20 Hz limit, back-to-back resets and steps wait instead of being refused; env_args rebuilds it."""
    from robozoo.envs import make_env

    env = _real_kinova(port, min_period=0.05, actions="continuous")
    env.set_seed(1)
    env.reset()
    for _ in range(3):
        env.step(env.full_action_spec.zero().update({"action": torch_tensor([1.0, 0.0, 0.0])}))
    assert not env.robot.violations  # nothing refused for coming too soon
    kwargs = env.env_args()["env_kwargs"]
    assert make_env("real:kinova", ip="127.0.0.1", port=port, password="secret", **kwargs).options == env.options


def torch_tensor(values):
    import torch

    return torch.tensor(values, dtype=torch.float32)
