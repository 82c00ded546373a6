"""Train the intervention module (future head, twin Q, TVR risk, trigger) on scored rollouts.

    python recipes/train_intervention.py --rollouts runs/rollouts/PickEggplant \\
        --value runs/value/PickEggplant --out runs/intervention/PickEggplant [--ablation future|value|tvr|all]

The frozen proxy value (``--value``, written by ``recipes/train_value.py``) scores every
step: ``V(o_t)``, ``q* = V(o_{t+1})``, the ``K = 8`` history, ``R_t`` of Eq. (5) and the mined
trigger labels; its encoder is the frozen target of the future head. The module trains with
AdamW on the train split (episode-level 80/10/10 of ``RolloutDataset``), keeps the best
validation loss, and is evaluated on the validation split with both online scores
(``sigmoid(R_hat)`` and the trigger probability); the better F1 becomes the saved
``score``. Each variant goes to ``<out>/<variant>/`` (``weights.pt``, ``config.json`` with the
training config, normalization stats in the state dict, metrics) and ``<out>/metrics.json``
collects every variant's validation and test metrics.

The future head's frozen target encoder is chosen by name (``--target-encoder``,
:func:`~uniintervene_trl.modules.backbones.make_target_encoder`): ``proxy_value`` (default,
the proxy value's own encoder, as before) or ``vjepa2`` (a frozen V-JEPA2 over the cameras:
pixel rollouts only; ``--target-encoder-kwargs '{"pretrained_path": "/models/vjepa2-vitl-fpc64-256"}'``,
a local folder: nothing is downloaded). ``latent_dim`` of the module is the target's
``out_features``; the name, arguments and width are recorded under ``"target_encoder"`` in
``metrics.json`` and in each variant's ``config.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

from uniintervene_trl.data import (  # noqa: E402
    MiningConfig,
    RolloutDataset,
    TargetConfig,
    add_instruction_embedding,
    prepare_intervention_data,
)
from uniintervene_trl.metrics import trigger_label_report  # noqa: E402
from uniintervene_trl.modules import (  # noqa: E402
    InstructionEmbedding,
    InterventionConfig,
    InterventionNet,
    load_proxy_value,
    save_intervention,
    value_in_keys,
)
from uniintervene_trl.modules.backbones import (  # noqa: E402
    TARGET_ENCODERS,
    encoder_kwargs_to_json,
    make_target_encoder,
)
from uniintervene_trl.trainers.intervention import (  # noqa: E402
    InterventionTrainConfig,
    evaluate_intervention,
    train_intervention,
)

VARIANTS = {"full": {}, "future": {"future": False}, "value": {"value": False}, "tvr": {"tvr": False}}


def _json_safe(x):
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and x != x:
        return None
    return x


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rollouts", nargs="+", required=True, help="run folder(s) holding episodes/")
    p.add_argument("--value", required=True, help="proxy-value artifact folder (recipes/train_value.py)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--ablation", default="none", choices=["none", "future", "value", "tvr", "all"],
                   help="train one ablation (Table 2), or 'all': the full module and every ablation")
    p.add_argument("--label-scope", default="running", choices=["running", "episode"],
                   help="min-max range the trigger labels are mined on: causal running range (default) or the "
                        "whole episode (the paper's offline labels)")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--target-encoder", default="proxy_value", choices=sorted(TARGET_ENCODERS),
                   help="frozen target of the future head: the proxy value's encoder (default) or V-JEPA2 "
                        "(pixel rollouts)")
    p.add_argument("--target-encoder-kwargs", default="{}", type=json.loads,
                   help='JSON arguments of the target encoder, e.g. \'{"pretrained_path": "/models/vjepa2"}\' '
                        "(local folders only; nothing is downloaded)")
    args = p.parse_args()
    if not isinstance(args.target_encoder_kwargs, dict):
        p.error("--target-encoder-kwargs must be a JSON object")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    torch.set_num_threads(args.threads)

    value_net, value_cfg = load_proxy_value(args.value)
    value_net.eval().requires_grad_(False)
    hp = value_net.hparams
    obs_mode = hp["obs_mode"]
    instruction = bool(hp.get("instruction_dim", 0))
    obs_keys = value_in_keys(obs_mode, instruction)
    target_kwargs = dict(args.target_encoder_kwargs)
    if args.target_encoder == "proxy_value":
        if target_kwargs:
            p.error("--target-encoder proxy_value takes no --target-encoder-kwargs (it is the --value encoder)")
        target = make_target_encoder("proxy_value", value=value_net)
    else:
        target = make_target_encoder(args.target_encoder, **target_kwargs)
    target_info = {"name": args.target_encoder, "kwargs": encoder_kwargs_to_json(target_kwargs),
                   "in_keys": [list(k) if isinstance(k, tuple) else k for k in target.in_keys],
                   "out_features": int(target.out_features)}
    logging.info("future target encoder: %s", target_info)
    ds = RolloutDataset(args.rollouts)
    logging.info("dataset: %s", ds.summary())
    t0 = time.perf_counter()
    targets = TargetConfig(mining=MiningConfig(scope=args.label_scope))
    data = {}
    for split in ("train", "val", "test"):
        eps = ds.episodes(split)
        if not eps:
            continue
        eps = [e.to_tensordict() for e in eps]
        if instruction:
            embedding = InstructionEmbedding(hp["instruction_dim"])
            eps = [add_instruction_embedding(e, ds, embedding) for e in eps]
        data[split] = prepare_intervention_data(eps, value_net, target, obs_keys=obs_keys, config=targets)
        width = int(data[split]["target_latent"].shape[-1])
        if width != target_info["out_features"]:
            raise SystemExit(f"target_latent is {width} wide, but the {args.target_encoder} target declares "
                             f"out_features={target_info['out_features']}")
    prep_s = time.perf_counter() - t0
    logging.info("targets prepared in %.1f s; positive rate (train) %.3f", prep_s,
                 float(data["train"]["trigger_label"].mean()))

    variants = list(VARIANTS) if args.ablation == "all" else ["full" if args.ablation == "none" else args.ablation]
    train_cfg = InterventionTrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed)
    summary = {"rollouts": args.rollouts, "value": args.value, "target_encoder": target_info,
               "train": train_cfg.to_dict(),
               "targets": {k: (dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v)
                           for k, v in dataclasses.asdict(targets).items()},
               "prep_seconds": prep_s, "labels": {k: trigger_label_report(v) for k, v in data.items()}, "variants": {}}
    logging.info("labels (val): %s", summary["labels"].get("val"))
    state_dim = int(data["train"]["observation"].shape[-1])
    action_dim = int(data["train"]["action"].shape[-1])
    for name in variants:
        cfg = InterventionConfig(state_dim=state_dim, action_dim=action_dim, obs_mode=obs_mode,
                                 latent_dim=target_info["out_features"],  # the future head predicts the target
                                 instruction_dim=hp.get("instruction_dim", 0),
                                 image_size=hp.get("image_size", 128), **VARIANTS[name])
        torch.manual_seed(args.seed)
        net = InterventionNet(cfg)
        t1 = time.perf_counter()
        history = train_intervention(net, data["train"], data.get("val"), train_cfg)
        train_s = time.perf_counter() - t1
        val = evaluate_intervention(net, data["val"]) if "val" in data else None
        chosen = val["chosen_score"] if val else cfg.score
        trained, net = net, InterventionNet(dataclasses.replace(cfg, score=chosen)).eval()
        net.load_state_dict(trained.state_dict())  # the score choice changes no weights
        test = evaluate_intervention(net, data["test"]) if "test" in data else None
        rec = {"train_seconds": train_s, "chosen_score": chosen, "val": val, "test": test,
               "f1_by_score": {k: v["f1"] for k, v in (val or {"scores": {}})["scores"].items()},
               "history": history}
        save_intervention(net, os.path.join(args.out, name), _json_safe(
            {"train": train_cfg.to_dict(), "value_artifact": os.path.abspath(args.value), "target_encoder": target_info,
             "value_config": value_cfg, "rollouts": args.rollouts, "metrics": {"val": val, "test": test}}))
        summary["variants"][name] = rec
        if val:
            logging.info("%s: q_loss %.5f | F1 risk %.3f trigger %.3f -> %s | AUROC %.3f", name, val["q_loss"],
                         val["scores"]["risk"]["f1"], val["scores"]["trigger"]["f1"], chosen,
                         val["scores"][chosen]["auroc"])
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "metrics.json"), "w") as f:
        json.dump(_json_safe(summary), f, indent=2)


if __name__ == "__main__":
    main()
