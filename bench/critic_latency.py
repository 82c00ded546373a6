"""Inference latency of the intervention module per env step (batch 1, CPU, state mode).

    python bench/critic_latency.py [--artifact runs/intervention/PickEggplant/full] [--value DIR]

Times, per env step at batch 1 on the CPU (``torch.no_grad``, one thread by default):

* ``bare_mlp``: the MLPs the module is made of called directly (backbone, future head,
  twin Q, value, history encoder, risk and trigger heads: ``InterventionNet.forward`` on
  tensors);
* ``module``: the full TensorDictModule (reads / writes the TensorDict keys);
* ``per_env_step``: what the online loop does each step: the proxy value ``V(o_t)``, the
  history update (roll the ``K + 1`` buffer, running min / max normalization, see
  ``TargetConfig.history_normalization``) and the module.

It prints the milliseconds and the ratio ``module / bare_mlp`` (and writes JSON with
``--out``). Without ``--artifact`` a freshly initialised module of the default size
(PickEggplant's state and action sizes: 44, 7) is timed: the latency does not depend on the weights.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from tensordict import TensorDict

from uniintervene_trl.data.labels import DEFAULT_MIN_RANGE
from uniintervene_trl.modules import (
    InterventionConfig,
    InterventionNet,
    ProxyValue,
    load_intervention,
    load_proxy_value,
    make_intervention_module,
)


def _time(fn, repeats: int, warmup: int) -> float:
    """Median over 5 rounds of the mean milliseconds of ``fn()``."""
    for _ in range(warmup):
        fn()
    rounds = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        rounds.append(1e3 * (time.perf_counter() - t0) / repeats)
    return statistics.median(rounds)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--artifact", default=None, help="intervention artifact (default: a fresh default-size module)")
    p.add_argument("--value", default=None, help="proxy-value artifact (default: a fresh default-size ProxyValue)")
    p.add_argument("--state-dim", type=int, default=44, help="state size of a fresh module (PickEggplant: 44)")
    p.add_argument("--action-dim", type=int, default=7)
    p.add_argument("--repeats", type=int, default=500)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="write the numbers as JSON here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)

    if args.artifact:
        net, _ = load_intervention(args.artifact)
    else:
        net = InterventionNet(InterventionConfig(state_dim=args.state_dim, action_dim=args.action_dim)).eval()
    cfg = net.config
    value = load_proxy_value(args.value)[0] if args.value else ProxyValue(cfg.state_dim, latent_dim=cfg.latent_dim)
    value.eval()
    module = make_intervention_module(net)
    obs, act = torch.randn(1, cfg.state_dim), torch.randn(1, cfg.action_dim)
    hist = torch.rand(1, cfg.history_len + 1)
    td = TensorDict({"observation": obs, "action": act, "value_history": hist}, [1])
    raw = hist.clone()
    lo, hi = raw.amin(), raw.amax()

    def step() -> None:
        # the online loop: V(o_t), roll the raw buffer, running min / max, normalize, module
        nonlocal raw, lo, hi
        v = value.value(obs)
        raw = torch.cat([raw[:, 1:], v], -1)
        lo, hi = torch.minimum(lo, v[0, 0]), torch.maximum(hi, v[0, 0])
        td.set("value_history", (raw - lo) / (hi - lo).clamp_min(DEFAULT_MIN_RANGE))
        module(td)

    with torch.no_grad():
        bare = _time(lambda: net(obs, act, hist), args.repeats, 50)
        full = _time(lambda: module(td), args.repeats, 50)
        env_step = _time(step, args.repeats, 50)
    res = {"bare_mlp_ms": bare, "module_ms": full, "per_env_step_ms": env_step, "ratio_module_to_bare": full / bare,
           "threads": args.threads, "params": sum(p.numel() for p in net.parameters()),
           "config": cfg.to_dict()}
    print(f"bare MLP forward      {bare:.3f} ms")
    print(f"TensorDictModule      {full:.3f} ms   (ratio to bare: {full / bare:.2f}x)")
    print(f"per env step (V + history + module) {env_step:.3f} ms   (target <= 2 ms)")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
