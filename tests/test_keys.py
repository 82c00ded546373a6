"""The shared vocabulary: one definition of the tags, obs modes, keys and seed ranges."""

from __future__ import annotations

import subprocess
import sys

import pytest
import ur7e_envs
import ur7e_envs.operator
import ur7e_envs.types

import uniintervene_trl
from uniintervene_trl import _keys
from uniintervene_trl.data import replay
from uniintervene_trl.modules.intervention import InterventionConfig, default_in_keys
from uniintervene_trl.modules.sac import obs_keys_for
from uniintervene_trl.modules.value import INSTRUCTION_KEY, value_in_keys


def test_intervener_is_one_enum_everywhere():
    enum = ur7e_envs.types.Intervener
    assert [(m.name, int(m)) for m in enum] == [("POLICY", 0), ("AGENT", 1), ("HUMAN", 2)]
    assert _keys.Intervener is enum and uniintervene_trl.Intervener is enum and ur7e_envs.Intervener is enum
    for mod in (ur7e_envs.operator, replay):
        assert (mod.POLICY, mod.AGENT, mod.HUMAN) == tuple(enum)
        assert all(isinstance(t, enum) for t in (mod.POLICY, mod.AGENT, mod.HUMAN))


def test_obs_modes_are_one_definition():
    assert uniintervene_trl.OBS_MODES is ur7e_envs.types.OBS_MODES is _keys.OBS_MODES
    assert ur7e_envs.OBS_MODES == ("state", "pixels", "state+pixels")
    from ur7e_envs import base

    assert base.OBS_MODES is ur7e_envs.types.OBS_MODES and base.ObsMode is ur7e_envs.types.ObsMode


@pytest.mark.parametrize("mode", ["state", "pixels", "state+pixels"])
def test_obs_key_functions_agree(mode):
    assert obs_keys_for(mode) == value_in_keys(mode) == _keys.obs_keys(mode)
    assert value_in_keys(mode, instruction=True) == _keys.obs_keys(mode, True)
    assert default_in_keys(InterventionConfig(state_dim=3, obs_mode=mode, instruction_dim=2)) == [
        *_keys.obs_keys(mode, True), "action", "value_history"]
    assert len([k for k in _keys.obs_keys(mode) if k in _keys.PIXEL_KEYS]) in (0, _keys.NUM_CAMERAS)


def test_unknown_obs_mode_raises():
    with pytest.raises(ValueError, match="unknown obs_mode"):
        _keys.obs_keys("rgb")


def test_keys_and_seed_ranges_keep_their_values():
    assert INSTRUCTION_KEY == _keys.INSTRUCTION_KEY == _keys.INSTRUCTION_EMBEDDING_KEY == "instruction_embedding"
    assert (_keys.EVAL_SEED_BASE, _keys.DEMO_SEED_BASE, _keys.ROLLOUT_SEED_BASE) == (10_000, 1_000_000, 2_000_000)
    assert (_keys.INTERVENER_KEY, _keys.POLICY_ACTION_KEY, _keys.EXECUTED_ACTION_KEY) == (
        "intervener", "policy_action", "executed_action")
    assert _keys.PIXEL_KEYS == ("pixels_scene", "pixels_wrist") and _keys.CAMERAS == ("scene_cam", "wrist_cam")


def test_ur7e_envs_types_imports_neither_torch_nor_the_library():
    code = ("import sys, ur7e_envs.types, ur7e_envs.operator; "
            "print(any(m == 'torch' or m.startswith('uniintervene_trl') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
