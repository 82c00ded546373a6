"""A person in the loop without hardware: scripted devices, recorded reports, a fake viewer."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
import threading
import time

import gymnasium as gym
import numpy as np
import pytest
import ur7e_envs
from gymnasium.utils import passive_env_checker
from gymnasium.utils.env_checker import check_env
from ur7e_envs.operator import OperatorWrapper
from ur7e_envs.teleop import (
    GLFW_KEYS,
    DeviceInput,
    GamepadMap,
    HumanOperator,
    HumanOperatorConfig,
    KeyboardDevice,
    PolledDevice,
    RealTimePacing,
    ScriptedDevice,
    SpaceMouseParser,
    TeleopDeviceError,
    make_device,
    make_teleop_env,
    overlay_text,
    twist_to_action,
)
from ur7e_envs.teleop.viewer import AgenticReadout

UP = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]


def human_env(script, task="PickEggplant", **config):
    device = script if isinstance(script, ScriptedDevice) else ScriptedDevice(script)
    return OperatorWrapper(ur7e_envs.make(task), operator=HumanOperator(device, HumanOperatorConfig(**config)))


def run(env, steps, action=None):
    action = np.full(7, 0.25) if action is None else action
    return [env.step(action)[4] for _ in range(steps)]


# ------------------------------------------------------------------ the operator
def test_takeover_and_hand_back_are_tagged_like_the_simulated_operator():
    env = human_env([{}, {}, {"twist": UP}, {"twist": UP}, {}, {"twist": [0.5, 0, 0, 0, 0, 0]}, {}])
    env.reset(seed=0)
    infos = run(env, 7)
    assert [int(i["intervener"]) for i in infos] == [0, 0, 2, 2, 0, 2, 0]
    policy = np.full(7, 0.25, dtype=np.float32)
    for i in infos:  # the policy's proposal is always reported; the executed action is whoever acted
        assert np.array_equal(i["policy_action"], policy)
    assert np.array_equal(infos[0]["executed_action"], policy)
    # PickEggplant's active dims are xyz, yaw and the gripper: the person's twist, no gripper input
    assert infos[2]["executed_action"].tolist() == [0, 0, 1, 0, 0, 0, 0]
    assert infos[5]["executed_action"].tolist() == [0.5, 0, 0, 0, 0, 0, 0]
    assert [i["operator_takeovers"] for i in infos] == [0, 0, 1, 1, 1, 2, 2]
    assert not any(i["human_reset"] or i["human_done"] for i in infos)


def test_the_intervention_threshold_is_hil_serls_norm_test():
    env = human_env([{"twist": [5e-4, 0, 0, 0, 0, 0]}, {"twist": [2e-3, 0, 0, 0, 0, 0]}, {"intervene": True}])
    env.reset(seed=0)
    assert [int(i["intervener"]) for i in run(env, 3)] == [0, 2, 2]  # below 1e-3: the policy; the button: the person


def test_release_steps_keep_control_after_the_last_input():
    env = human_env([{"twist": UP}, {}, {}, {}], release_steps=2)
    env.reset(seed=0)
    infos = run(env, 4)
    assert [int(i["intervener"]) for i in infos] == [2, 2, 2, 0]
    assert infos[1]["executed_action"].tolist() == [0] * 7  # holding still under the person's control


def test_gripper_buttons_and_toggle_drive_the_gripper():
    env = human_env([{"gripper": 1.0}, {}, {"toggle_gripper": True}, {"toggle_gripper": True}])
    env.reset(seed=0)
    base = env.unwrapped
    assert not base.gripper_closed_command
    i = env.step(np.zeros(7))[4]
    assert i["executed_action"][6] == 1.0 and base.gripper_closed_command and int(i["intervener"]) == 2
    assert env.step(np.zeros(7))[4]["executed_action"][6] == 0.0 and base.gripper_closed_command  # held
    assert env.step(np.zeros(7))[4]["executed_action"][6] == -1.0 and not base.gripper_closed_command
    assert env.step(np.zeros(7))[4]["executed_action"][6] == 1.0 and base.gripper_closed_command


def test_the_person_cannot_leave_the_pose_limits():
    env = human_env(ScriptedDevice([{"twist": [0, 0, 1, 0, 0, 1]}], loop=True), task="PickEggplant")
    env.reset(seed=0)
    control = env.unwrapped.control
    for info in run(env, 60):
        assert int(info["intervener"]) == 2 and info["executed_action"][2] == 1.0
    c = env.unwrapped.controller
    assert c.target_pos[2] <= control.workspace_high[2] + 1e-9  # clamped to the box
    assert c.tcp_pos[2] <= control.workspace_high[2] + control.max_pos_error
    assert c.target_pos[2] >= control.workspace_high[2] - 1e-3  # and it did climb to the limit


def test_unused_dimensions_are_zeroed_for_the_task():
    dims = ur7e_envs.make("RAMInsertion").unwrapped.active_action_dims
    a = twist_to_action(DeviceInput(twist=[0.2, 0.2, 0.2, 1, 1, 1], gripper=1.0), dims, False)
    assert [bool(a[d]) for d in range(7)] == [d in dims for d in range(7)]
    scaled = twist_to_action(DeviceInput(twist=[0.5] * 6), (0, 1, 2, 3, 4, 5), False,
                             HumanOperatorConfig(translation_scale=3.0, rotation_scale=0.5))
    assert scaled.tolist() == [1.0, 1.0, 1.0, 0.25, 0.25, 0.25, 0.0]  # clipped to the action box


def test_a_reset_request_ends_the_episode():
    env = human_env([{}, {"reset": True}, {}])
    env.reset(seed=0)
    first = env.step(np.zeros(7))
    second = env.step(np.zeros(7))
    assert not first[3] and second[3] and second[4]["human_reset"]
    env.reset(seed=1)
    assert not env.step(np.zeros(7))[4]["human_reset"]  # a new episode starts clean


def test_teleop_env_passes_gymnasiums_checker():
    # a constant input: the checker asserts that the same seed and action give the same step
    env = make_teleop_env("Reach", ScriptedDevice([{"twist": UP}], loop=True), view=False, realtime=False)
    check_env(env.unwrapped)
    obs, info = passive_env_checker.env_reset_passive_checker(env, seed=0)
    assert env.observation_space.contains(obs) and int(info["intervener"]) == 0
    for _ in range(3):
        obs, reward, terminated, truncated, info = passive_env_checker.env_step_passive_checker(env, np.zeros(7))
        assert env.observation_space.contains(obs) and int(info["intervener"]) == 2


# ------------------------------------------------------------------ devices
def test_scripted_device_files_round_trip_and_bad_lines_are_named(tmp_path):
    path = tmp_path / "script.jsonl"
    path.write_text('{"twist": [0, 0, 1, 0, 0, 0], "repeat": 2}\n\n{"gripper": -1}\n')
    dev = ScriptedDevice.load(path)
    assert [d.twist[2] for d in dev.inputs] == [1, 1, 0] and dev.inputs[2].gripper == -1.0
    dev.save(tmp_path / "copy.jsonl")
    assert [d.to_dict() for d in ScriptedDevice.load(tmp_path / "copy.jsonl").inputs] == [d.to_dict() for d in dev.inputs]
    (tmp_path / "bad.jsonl").write_text('{"twist": [0, 0, 1]}\n')
    with pytest.raises(ValueError, match=r"bad.jsonl:1: .*6 entries"):
        ScriptedDevice.load(tmp_path / "bad.jsonl")
    (tmp_path / "typo.jsonl").write_text('{}\n{"gripr": 1}\n')
    with pytest.raises(ValueError, match=r"typo.jsonl:2: .*gripr"):
        ScriptedDevice.load(tmp_path / "typo.jsonl")
    with pytest.raises(ValueError, match="gripper"):
        DeviceInput(gripper=0.5)
    with pytest.raises(ValueError, match="script"):
        make_device("scripted")
    with pytest.raises(ValueError, match="unknown device"):
        make_device("joystick")


def _report(rid, *values):
    out = [rid]
    for v in values:
        out += list(int(v).to_bytes(2, "little", signed=True))
    return out


def test_spacemouse_parser_reads_raw_hid_reports():
    p = SpaceMouseParser("split")
    # report 1: x = +175 (half), y = -350, z = +350; pyspacemouse flips y and z; HIL-SERL maps [-y, x, z, ...]
    inp = p.feed(_report(1, 175, -350, 350))
    assert inp.twist.tolist() == [-1.0, 0.5, -1.0, 0.0, 0.0, 0.0] and not inp.intervene
    # report 2: pitch, roll, yaw (flipped -1, -1, +1) -> [-roll, -pitch, -yaw]
    inp = p.feed(_report(2, 350, -175, 70))
    assert np.allclose(inp.twist, [-1.0, 0.5, -1.0, -0.5, 1.0, -0.2])
    assert np.allclose(p.feed([7, 1, 2, 3]).twist, inp.twist)  # an unknown report id changes nothing
    assert p.feed([3, 1, 0]).gripper == 1.0 and p.current().intervene  # left button: close
    assert p.feed([3, 2, 0]).gripper == -1.0                            # right button: open
    assert p.feed([3, 3, 0]).gripper == 0.0 and p.current().intervene   # both: no gripper command
    assert p.feed([3, 0, 0]).gripper == 0.0 and not p.current().intervene
    combined = SpaceMouseParser("combined", axis_deadzone=0.05).feed(_report(1, 0, 0, 700, 10, 0, -350))
    assert combined.twist.tolist() == [0.0, 0.0, -1.0, 0.0, 0.0, 1.0]  # clipped at 1; 10 / 350 < dead-zone
    with pytest.raises(ValueError, match="13 bytes"):
        SpaceMouseParser("combined").feed(_report(1, 0, 0, 0))
    with pytest.raises(ValueError, match="layout"):
        SpaceMouseParser("usb")


def test_gamepad_map_on_recorded_readings():
    m = GamepadMap()
    rest = [0.0, 0.0, -1.0, 0.0, 0.0, -1.0]  # triggers rest at -1 under SDL
    inp = m.read(rest, [0] * 11, [(0, 0)])
    assert inp.twist.tolist() == [0.0] * 6 and not inp.intervene and inp.gripper == 0.0
    drift = m.read([0.05, -0.08, -1, 0.09, 0.0, -1], [0] * 11, [(0, 0)])
    assert drift.twist.tolist() == [0.0] * 6  # inside the stick dead-zone
    inp = m.read([-0.5, -1.0, -1, 1.0, -0.3, -1], [0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0], [(1, -1)])
    # left stick up-left: +x, +y; right stick up: +z, right: -yaw; d-pad right / down: +rx, -ry; B: open; RB
    assert inp.twist.tolist() == [1.0, 0.5, 0.3, 1.0, -1.0, -1.0]
    assert inp.gripper == -1.0 and inp.intervene
    assert m.read(rest, [0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0], [(0, 0)]).done
    with pytest.raises(ValueError, match="axes"):
        m.read([0.0] * 3, [0] * 11, [(0, 0)])


def test_keyboard_holds_repeats_and_toggles():
    t = [0.0]
    kb = KeyboardDevice(clock=lambda: t[0])
    kb.on_key(GLFW_KEYS["page_up"])
    assert kb.read().twist.tolist() == [0, 0, 0.5, 0, 0, 0]
    t[0] = 0.25
    kb.on_key(GLFW_KEYS["page_up"])  # auto-repeat: renewed by repeat_hold_s
    t[0] = 0.35
    assert kb.read().twist[2] == 0.5
    t[0] = 0.4
    assert kb.read().twist[2] == 0.0 and not kb.read().intervene  # released
    kb.on_key(GLFW_KEYS["space"])
    assert kb.read().intervene and kb.read().twist.tolist() == [0] * 6  # hold the arm still, in control
    kb.on_key(GLFW_KEYS["enter"])
    first, second = kb.read(), kb.read()
    assert first.toggle_gripper and not second.toggle_gripper  # one toggle per press
    kb.on_key(GLFW_KEYS["end"])
    kb.on_key(GLFW_KEYS["home"])
    first, second = kb.read(), kb.read()
    assert first.done and first.reset and not (second.done or second.reset)
    kb.release_all()
    assert not kb.read().intervene
    kb.on_key(ord("W"))  # a viewer key the map does not use: ignored
    assert not kb.read().intervene


class SlowDevice(PolledDevice):
    name = "slow device"

    def __init__(self, fail=False):
        self.fail = fail
        super().__init__(poll_hz=1000)

    def _poll(self):
        if self.fail:
            raise OSError("unplugged")
        time.sleep(0.3)
        return DeviceInput(twist=UP)


def test_a_slow_device_never_stalls_a_step():
    dev = SlowDevice()
    try:
        start = time.perf_counter()
        first = dev.read()
        assert time.perf_counter() - start < 0.05 and first.twist.tolist() == [0] * 6
        time.sleep(0.5)
        assert dev.read().twist.tolist() == UP  # the reader thread's latest value
    finally:
        dev.close()
    broken = SlowDevice(fail=True)
    time.sleep(0.05)
    with pytest.raises(TeleopDeviceError, match="slow device reader stopped.*unplugged"):
        broken.read()
    broken.close()


def test_missing_packages_and_devices_are_clear_errors(monkeypatch):
    monkeypatch.setitem(sys.modules, "pygame", None)
    monkeypatch.setitem(sys.modules, "hid", None)
    with pytest.raises(TeleopDeviceError, match=r"gamepad needs the Python package 'pygame'.*\.\[teleop\]"):
        make_device("gamepad")
    with pytest.raises(TeleopDeviceError, match=r"SpaceMouse needs the Python package 'hidapi'.*\.\[teleop\]"):
        make_device("spacemouse")


def test_no_spacemouse_connected_names_the_udev_rule():
    pytest.importorskip("hid", reason="hidapi is not installed (the teleop extra)")
    import hid

    if any(d["vendor_id"] in (0x256F, 0x046D) for d in hid.enumerate()):
        pytest.skip("a 3Dconnexion device is connected")
    with pytest.raises(TeleopDeviceError, match=r"(?s)no SpaceMouse found.*udev.*256f"):
        make_device("spacemouse")


def test_no_gamepad_connected_is_a_clear_error(monkeypatch):
    pytest.importorskip("pygame", reason="pygame is not installed (the teleop extra)")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    import pygame

    pygame.display.init()
    pygame.joystick.init()
    if pygame.joystick.get_count():
        pytest.skip("a joystick is connected")
    with pytest.raises(TeleopDeviceError, match="no gamepad found: pygame sees 0"):
        make_device("gamepad")


# ------------------------------------------------------------------ pacing
def test_pacing_sleeps_to_the_tick_and_counts_overruns(caplog):
    t = [0.0]
    slow = {"on": False}

    class Busy(gym.Wrapper):
        def step(self, action):
            if slow["on"]:
                t[0] += 0.25  # a step slower than the 0.1 s period
            return self.env.step(action)

    env = RealTimePacing(Busy(ur7e_envs.make("Reach")), clock=lambda: t[0], sleep=lambda s: t.__setitem__(0, t[0] + s))
    env.reset(seed=0)
    infos = run(env, 3, np.zeros(7))
    assert t[0] == pytest.approx(0.3) and [i["pacing_overruns"] for i in infos] == [0, 0, 0]
    slow["on"] = True
    infos = run(env, 2, np.zeros(7))
    assert [i["pacing_overruns"] for i in infos] == [1, 2]
    slow["on"] = False
    assert env.step(np.zeros(7))[4]["pacing_overruns"] == 2  # back on time: the clock restarted, no catch-up
    with caplog.at_level(logging.INFO, logger="ur7e_envs.teleop.pacing"):
        env.reset(seed=1)
    assert "2 of 6 steps overran the 100 ms period" in caplog.text
    with pytest.raises(ValueError, match="rate_hz"):
        RealTimePacing(ur7e_envs.make("Reach"), rate_hz=0)


# ------------------------------------------------------------------ the viewer
class FakeHandle:
    def __init__(self, key_callback):
        self.key_callback = key_callback
        self.texts = []
        self.syncs = 0
        self.running = True

    def lock(self):
        return threading.Lock()

    def set_texts(self, texts):
        self.texts = texts

    def sync(self):
        self.syncs += 1

    def is_running(self):
        return self.running

    def close(self):
        self.running = False


def fake_launch(handles):
    def launch(model, data, *, key_callback, show_left_ui, show_right_ui):
        handles.append(FakeHandle(key_callback))
        return handles[-1]

    return launch


def test_viewer_overlay_keys_and_requests():
    handles = []
    kb = KeyboardDevice()
    env = make_teleop_env("Reach", kb, realtime=False, launch=fake_launch(handles))
    [h] = handles
    env.reset(seed=0)
    h.key_callback(GLFW_KEYS["up"])  # forwarded to the keyboard device
    info = env.step(np.zeros(7))[4]
    assert int(info["intervener"]) == 2 and info["executed_action"][0] == 0.5
    left, right = h.texts[0][2], h.texts[0][3]
    assert left.splitlines()[:2] == ["acting", "progress"] and right.splitlines()[0] == "HUMAN"
    env.get_wrapper_attr("set_agentic_readout")(True, 0.4, 0.93, True)
    kb.release_all()
    env.step(np.zeros(7))
    assert h.texts[0][3].splitlines()[0] == "AGENTIC" and "0.93  FIRED" in h.texts[0][3]
    h.key_callback(GLFW_KEYS["home"])  # reset: the next step truncates
    obs, _, _, truncated, info = env.step(np.zeros(7))
    assert truncated and info["human_reset"]
    env.reset(seed=1)
    h.running = False  # the person closed the window: the session ends
    assert env.step(np.zeros(7))[4]["human_done"]
    assert h.syncs >= 4
    env.close()
    with pytest.raises(ValueError, match="needs view=True"):
        make_teleop_env("Reach", KeyboardDevice(), view=False)


def test_overlay_text_without_a_readout_has_no_value_rows():
    left, right = overlay_text({"intervener": 0, "progress": 0.25, "pacing_overruns": 3})
    assert left.splitlines() == ["acting", "progress", "takeovers", "overruns"]
    assert right.splitlines() == ["policy", "0.25", "0", "3"]
    assert "s_int" in overlay_text({}, AgenticReadout(score=0.5))[0]


def _has_display() -> str | None:
    if os.environ.get("DISPLAY"):
        return None
    if shutil.which("xvfb-run") or shutil.which("Xvfb"):
        return None
    return "no display and no Xvfb on this machine (the viewer needs GLFW)"


@pytest.mark.skipif(_has_display() is not None, reason=str(_has_display()))
def test_the_real_viewer_opens_and_shows_the_overlay(tmp_path):
    """The MuJoCo passive viewer itself, under Xvfb when there is no display."""
    code = ("import numpy as np\nfrom ur7e_envs.teleop import ScriptedDevice, make_teleop_env\n"
            "env = make_teleop_env('Reach', ScriptedDevice([{'twist': [0, 0, 1, 0, 0, 0]}]), realtime=False)\n"
            "env.reset(seed=0)\nprint(int(env.step(np.zeros(7))[4]['intervener']))\nenv.close()\n")
    cmd = [sys.executable, "-c", code]
    if not os.environ.get("DISPLAY"):
        cmd = ["xvfb-run", "-a", *cmd]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=dict(os.environ, MUJOCO_GL="glfw"))
    assert out.returncode == 0 and out.stdout.strip().endswith("2"), out.stderr[-2000:]
