"""The critic code's old import paths (``objectives``, ``objectives.proxy_value``, ``objectives.intervention``) keep working."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

#: name -> (its module now, the old modules it stays importable from)
MOVED = {
    "CANDIDATES_KEY": ("uniintervene_trl.data.value_batches", ["objectives", "objectives.proxy_value"]),
    "add_instruction_embedding": ("uniintervene_trl.data.value_batches", ["objectives", "objectives.proxy_value"]),
    "make_value_batch": ("uniintervene_trl.data.value_batches", ["objectives", "objectives.proxy_value"]),
    "ProxyValueTrainConfig": ("uniintervene_trl.trainers.value", ["objectives", "objectives.proxy_value"]),
    "train_proxy_value": ("uniintervene_trl.trainers.value", ["objectives", "objectives.proxy_value"]),
    "spearman": ("uniintervene_trl.metrics.scores", ["objectives", "objectives.proxy_value"]),
    "episode_values": ("uniintervene_trl.metrics.value", ["objectives", "objectives.proxy_value"]),
    "value_quality": ("uniintervene_trl.metrics.value", ["objectives", "objectives.proxy_value"]),
    "INTERVENTION_TARGET_KEYS": ("uniintervene_trl.data.critic_targets", ["objectives", "objectives.intervention"]),
    "TargetConfig": ("uniintervene_trl.data.critic_targets", ["objectives", "objectives.intervention"]),
    "prepare_intervention_data": ("uniintervene_trl.data.critic_targets", ["objectives", "objectives.intervention"]),
    "running_normalize_history": ("uniintervene_trl.data.targets", ["objectives", "objectives.intervention"]),
    "InterventionTrainConfig": ("uniintervene_trl.trainers.intervention", ["objectives", "objectives.intervention"]),
    "train_intervention": ("uniintervene_trl.trainers.intervention", ["objectives", "objectives.intervention"]),
    "fit_normalization": ("uniintervene_trl.trainers.intervention", ["objectives", "objectives.intervention"]),
    "evaluate_intervention": ("uniintervene_trl.trainers.intervention", ["objectives", "objectives.intervention"]),
    "trigger_label_report": ("uniintervene_trl.metrics.intervention", ["objectives", "objectives.intervention"]),
}


@pytest.mark.parametrize("name", sorted(MOVED))
def test_old_import_paths_give_the_new_objects(name):
    home, old = MOVED[name]
    obj = getattr(importlib.import_module(home), name)
    for mod in old:
        assert getattr(importlib.import_module(f"uniintervene_trl.{mod}"), name) is obj, (mod, name)


def test_unknown_names_still_raise():
    import uniintervene_trl.objectives as objectives

    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        objectives.nope  # noqa: B018


def _imported(code: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", code + "; import sys; print(sorted(sys.modules))"],
                         capture_output=True, text=True, check=True)
    return eval(out.stdout)  # noqa: S307 (our own child's output)


def test_losses_do_not_import_the_trainers_and_tables_stay_light():
    mods = _imported("import uniintervene_trl.objectives")
    assert not any(m.startswith("uniintervene_trl.trainers") for m in mods)
    mods = _imported("import uniintervene_trl.metrics, uniintervene_trl.tables")
    assert "torch" not in mods
