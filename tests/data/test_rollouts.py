"""Prior rollouts: the perturbed-expert generator, the rollout log and RolloutDataset."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from uniintervene_trl.collectors import (
    PerturbationConfig,
    RolloutConfig,
    collect_rollouts,
    sample_plan,
)
from uniintervene_trl.data import (
    HUMAN,
    PERTURBATIONS,
    EpisodeLog,
    RolloutDataset,
    SplitConfig,
    assign_splits,
    load_episodes,
)
from uniintervene_trl.data.rollouts import _toy_episodes

MIXED = RolloutConfig(modes={"clean": 0.5, "persistent": 0.5},
                      perturbation=PerturbationConfig(kinds={"stall": 0.5, "jam": 0.5}))


REACH = RolloutConfig(modes={"clean": 0.2, "transient": 0.4, "persistent": 0.4}, max_episode_steps=30)


@pytest.fixture(scope="module")
def reach_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("reach"))
    eps, metas = collect_rollouts("Reach", 10, out, config=REACH, seed=100)
    return out, eps, metas


def _check_outcomes(eps, metas, horizon):
    assert any(m["success"] for m in metas) and not all(m["success"] for m in metas)
    for ep, m in zip(eps, metas):
        assert m["length"] == ep.shape[0]
        assert bool(ep["next", "done"][-1]) and not ep["next", "done"][:-1].any()
        if m["success"]:
            assert bool(ep["next", "terminated"][-1]) and bool(ep["next", "success"][-1])
        else:  # failures run to the horizon
            assert m["length"] == horizon and bool(ep["next", "truncated"][-1])


def test_reach_gives_successes_and_failures(reach_run):
    out, eps, metas = reach_run
    _check_outcomes(eps, metas, 30)
    assert {m["mode"] for m in metas} >= {"clean", "persistent"}
    assert all(m["success"] for m in metas if m["mode"] == "clean")


def test_pick_eggplant_gives_successes_and_failures():
    cfg = RolloutConfig(modes=MIXED.modes, perturbation=MIXED.perturbation, max_episode_steps=50)
    eps, metas = collect_rollouts("PickEggplant", 4, config=cfg, seed=3)
    _check_outcomes(eps, metas, 50)
    assert eps[0]["observation"].shape[-1] == 46  # 22 proprio + 24 task features


def test_perturbation_key_marks_the_injected_steps(reach_run):
    _, eps, metas = reach_run
    seen = set()
    for ep, m in zip(eps, metas):
        code = ep["perturbation"].reshape(-1)
        expected = torch.zeros_like(code)
        for ev in m["perturbations"]:
            end = ev["end"] if ev["end"] is not None else m["length"]
            expected[ev["start"]:end] = PERTURBATIONS[ev["kind"]]
            seen.add(ev["kind"])
            pa = ep["policy_action"][ev["start"]:end]
            if ev["kind"] == "stall":
                assert (pa == 0).all()
            elif ev["kind"] == "drop":
                assert (pa[:, 6] == -1).all()
            elif ev["kind"] == "jam":  # press down off-target: a constant push
                assert (pa == pa[:1]).all() and (pa[:, 2] == -1).all()
        assert torch.equal(code, expected)
        assert m["perturbed_steps"] == int(code.ne(0).sum())
        if m["mode"] == "clean":
            assert m["perturbations"] == [] and not code.any()
    assert len(seen) >= 3


def test_log_roundtrip_metadata_and_append(reach_run, tmp_path):
    out, eps, metas = reach_run
    loaded, lmetas = load_episodes(out, with_meta=True)
    assert len(loaded) == 10 and [m["episode"] for m in lmetas] == list(range(10))
    assert [m["seed"] for m in lmetas] == [100 + i for i in range(10)]
    for key in ("task", "instruction", "success", "mode", "perturbations", "human_steps", "length"):
        assert key in lmetas[0]
    assert torch.equal(loaded[3]["perturbation"], eps[3]["perturbation"])
    assert torch.equal(loaded[3]["action"], eps[3]["action"])
    assert loaded[0]["perturbation"].dtype == torch.int64
    # reproducible episode by episode; appending continues ids and seeds
    d = str(tmp_path)
    collect_rollouts("Reach", 1, d, config=REACH, seed=106)
    _, m2 = collect_rollouts("Reach", 1, d, config=REACH, seed=106)
    assert m2[0]["episode"] == 1 and m2[0]["seed"] == 107
    again = load_episodes(d)
    assert torch.equal(again[0]["action"], eps[6]["action"])
    assert torch.equal(again[1]["action"], eps[7]["action"])
    with open(os.path.join(d, "rollout_config.jsonl")) as f:
        assert len([json.loads(line) for line in f]) == 2


def test_operator_corrects_after_a_stall():
    cfg = RolloutConfig(modes={"corrected": 1.0},
                        perturbation=PerturbationConfig(kinds={"stall": 1.0}, final_kinds=None, final_onset=None),
                        events=(1, 1), max_episode_steps=80)
    eps, metas = collect_rollouts("PickEggplant", 2, config=cfg, seed=7)
    for ep, m in zip(eps, metas):
        who = ep["intervener"].reshape(-1)
        human = torch.nonzero(who == HUMAN).reshape(-1)
        assert human.numel() == m["human_steps"] > 0
        (ev,) = m["perturbations"]
        assert ev["kind"] == "stall" and ev["corrected"]
        assert int(human[0]) == ev["end"] > ev["start"]  # takeover right after the stall
        assert not ep["perturbation"][who == HUMAN].any()
        assert m["success"]


def test_wander_leaves_the_task_and_fails():
    pc = PerturbationConfig(final_kinds={"wander": 1.0}, final_onset=(0.0, 0.05), wander_distance=(0.15, 0.15),
                            wander_release=1.0)
    cfg = RolloutConfig(modes={"persistent": 1.0}, perturbation=pc, events=(1, 1), max_episode_steps=60)
    eps, metas = collect_rollouts("PickEggplant", 2, config=cfg, seed=11)
    for ep, m in zip(eps, metas):
        (ev,) = m["perturbations"]
        assert ev["kind"] == "wander" and ev["end"] is None and not m["success"]
        pert = ep["perturbation"].reshape(-1)
        assert bool((pert[ev["start"]:] == PERTURBATIONS["wander"]).all())
        tcp = ep["observation"][:, :3]  # the TCP position leads the state vector
        travelled = (tcp[ev["start"]:] - tcp[ev["start"]]).norm(dim=-1).max()
        assert travelled > 0.08  # it went far away, not a jitter in place
        assert bool((ep["action"][ev["start"]:, 6] < -0.5).all())  # and let go


def test_final_perturbation_onset_and_kinds():
    pc = PerturbationConfig(kinds={"stall": 1.0}, final_kinds={"jam": 1.0}, final_onset=(0.1, 0.2))
    rng = np.random.default_rng(0)
    for _ in range(20):
        mode, events = sample_plan(RolloutConfig(modes={"persistent": 1.0}, perturbation=pc, events=(2, 3)), rng)
        assert [e["kind"] for e in events[:-1]] == ["stall"] * (len(events) - 1)
        assert events[-1]["kind"] == "jam" and events[-1]["duration"] is None
        assert 0.1 <= events[-1]["onset"] <= 0.2 and all(e["onset"] <= events[-1]["onset"] for e in events)
    # transient episodes draw only from ``kinds``, with the usual onsets
    _, events = sample_plan(RolloutConfig(modes={"transient": 1.0}, perturbation=pc, events=(3, 3)), rng)
    assert all(e["kind"] == "stall" and e["duration"] is not None for e in events)
    with pytest.raises(ValueError, match="durations lacks"):
        PerturbationConfig(final_kinds={"wander": 1.0}, durations={"stall": (1, 2)}, kinds={"stall": 1.0})


def test_nttg_labels_hand_case():
    eps, metas = _toy_episodes([5, 3, 1, 2], [True, False, True, True])
    ds = RolloutDataset.from_episodes(eps, metas, SplitConfig(fractions=(1, 0, 0)))
    got = [e["nttg"].reshape(-1).tolist() for e in ds.episodes("train")]
    assert got == [[0.0, 0.25, 0.5, 0.75, 1.0], [0.0, 0.0, 0.0], [1.0], [0.0, 1.0]]
    flat = ds.split("train")
    assert flat["success"].reshape(-1).tolist() == [True] * 5 + [False] * 3 + [True] * 3
    assert flat["t"].reshape(-1).tolist() == [0, 1, 2, 3, 4, 0, 1, 2, 0, 0, 1]
    assert flat["T"].reshape(-1).tolist() == [5] * 5 + [3] * 3 + [1] + [2, 2]
    assert flat["episode_id"].reshape(-1).tolist() == [0] * 5 + [1] * 3 + [2] + [3, 3]
    assert (flat["task_id"] == 0).all() and ds.tasks == ["Toy"]


def test_split_is_episode_level_deterministic_and_disjoint():
    n = 60
    eps, metas = _toy_episodes([4 + i % 5 for i in range(n)], [i % 3 != 0 for i in range(n)])
    ds = RolloutDataset.from_episodes(eps, metas)
    ids = {s: set(ds.episode_ids(s)) for s in ("train", "val", "test")}
    assert set.union(*ids.values()) == set(range(n)) and sum(map(len, ids.values())) == n
    for s in ("train", "val", "test"):
        flat = ds.split(s)
        assert set(flat["episode_id"].reshape(-1).tolist()) == ids[s]
        # rows of an episode are its full, ordered time range
        for i in ids[s]:
            rows = flat["t"][flat["episode_id"] == i]
            assert rows.tolist() == list(range(metas[i]["episode"] % 5 + 4))
    assert 0.65 <= len(ids["train"]) / n <= 0.95 and ids["val"] and ids["test"]
    # deterministic, seeded, and stable when episodes are appended
    again = RolloutDataset.from_episodes(eps, metas)
    assert [m["split"] for m in again.metas] == [m["split"] for m in ds.metas]
    other = RolloutDataset.from_episodes(eps, metas, SplitConfig(seed=1))
    assert [m["split"] for m in other.metas] != [m["split"] for m in ds.metas]
    first = RolloutDataset.from_episodes(eps[:40], metas[:40])
    assert [m["split"] for m in first.metas] == [m["split"] for m in ds.metas[:40]]
    # exact counts with the permutation method
    perm = assign_splits([RolloutDataset.identity(m) for m in metas], SplitConfig(method="permutation"))
    assert [perm.count(s) for s in ("train", "val", "test")] == [48, 6, 6]


def test_balanced_sampler():
    eps, metas = _toy_episodes([20, 3, 4, 30, 2], [True, False, False, True, False])
    ds = RolloutDataset.from_episodes(eps, metas, SplitConfig(fractions=(1, 0, 0)))
    g = torch.Generator().manual_seed(0)
    b = ds.sample_balanced(64, generator=g)
    assert b.shape == (64,) and int(b["success"].sum()) == 32
    assert int(ds.sample_balanced(64, success_fraction=0.25, generator=g)["success"].sum()) == 16
    b1 = ds.sample_balanced(16, generator=torch.Generator().manual_seed(3))
    b2 = ds.sample_balanced(16, generator=torch.Generator().manual_seed(3))
    assert torch.equal(b1["observation"], b2["observation"])
    # the failed side (9 of 59 transitions) is over-sampled to half
    many = ds.sample_balanced(4000, generator=g)
    assert set(many["episode_id"][~many["success"]].tolist()) == {1, 2, 4}
    assert not ds.sample(32, success=False, generator=g)["success"].any()
    only = RolloutDataset.from_episodes(*_toy_episodes([3, 4], [True, True]), SplitConfig(fractions=(1, 0, 0)))
    assert only.sample_balanced(8)["success"].all()


def test_loads_hil_style_run_folder_with_rollouts(reach_run, tmp_path):
    """A HIL-SERL run (written by EpisodeLog, no perturbation key) and collect_rollouts output."""
    hil = str(tmp_path / "hil_run")
    log = EpisodeLog(hil)
    reach_dim = int(reach_run[1][0]["observation"].shape[-1])
    eps, _ = _toy_episodes([6, 8, 5], [True, False, True], obs_dim=reach_dim)
    for i, ep in enumerate(eps):
        ep.set("intervener", torch.full((ep.shape[0], 1), HUMAN if i == 1 else 0))
        log.append(ep, {"episode": i, "seed": 9_000 + i, "task": "Reach", "instruction": "x",
                        "success": bool(ep["next", "success"].any())})
    ro_dir = reach_run[0]
    ds = RolloutDataset([hil, ro_dir])
    assert len(ds) == 13 and ds.tasks == ["Reach"]
    assert [m["run"] for m in ds.metas[:3]] == ["hil_run"] * 3
    assert [m["success"] for m in ds.metas[:3]] == [True, False, True]
    hil_eps = [ds._episodes[i] for i in range(3)]
    assert all(not e["perturbation"].any() and e["perturbation"].dtype == torch.int64 for e in hil_eps)
    assert torch.equal(ds._episodes[1]["intervener"], torch.full((8, 1), HUMAN))
    summary = ds.summary()
    assert sum(s["episodes"] for s in summary.values()) == 13
    assert sum(s["transitions"] for s in summary.values()) == 19 + sum(m["length"] for m in reach_run[2])
    flat = torch.cat([ds.split(s) for s in ("train", "val", "test") if summary[s]["episodes"]], 0)
    assert flat.shape[0] == sum(s["transitions"] for s in summary.values())
    assert ("next", "progress") in flat.keys(True) and "nttg" in flat.keys()
    with pytest.raises(FileNotFoundError):
        RolloutDataset(str(tmp_path / "missing"))


def test_tasks_with_different_state_sizes_are_refused():
    a, ma = _toy_episodes([3, 4], [True, False], obs_dim=3, task="A")
    b, mb = _toy_episodes([3], [True], obs_dim=5, task="B")
    for m in mb:
        m["seed"] += 10
    with pytest.raises(ValueError, match="one RolloutDataset per task"):
        RolloutDataset.from_episodes(a + b, ma + mb)
