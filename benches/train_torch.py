#!/usr/bin/env python3
"""Time RSMP's training step in PyTorch, the baseline of `clash bench train`.

The network is `duet_torch.Rsmp` (clash's `Rsmp` written again in PyTorch, layer for layer)
with autograd; the losses are clash's (`Rsmp::losses`: the weighted cross entropies of the
fused, the masked global and the local-token logits, summed); the update is torch's AdamW
with candle-nn's defaults (betas 0.9/0.999, eps 1e-8, decoupled weight decay). One step is
what clash's trainer does: forward and backward of the two half-batches, their gradients
averaged, one AdamW update. Dropout is off on both sides (their masks cannot be the same),
so the first step's losses can be compared.

Usage: train_torch.py DIR, where DIR holds `weights.safetensors` (clash's parameter names),
`half0.safetensors` and `half1.safetensors` (each half-batch's collated fields, its targets
prefixed `target.`, and the dictionaries prefixed `dict.`) and `spec.json`
({"config": RsmpConfig, "steps": N, "warmup": W, "lr": ..., "weight_decay": ...,
"threads": T}). Prints one JSON object: the first step's losses (fused, global, local, the
mean of the halves) and the median and p99 step time over `steps` steps after `warmup`.

Needs torch, safetensors and numpy.
"""
import json
import os
import sys
import time

import torch
import torch.nn.functional as F
from safetensors.torch import load_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from duet_torch import NEG, Rsmp  # noqa: E402


def masked_cross_entropy(logits, labels, weight):
    """clash's `masked_cross_entropy`: the weighted mean of −log softmax at the label."""
    total = float(weight.sum())
    if total <= 0.0:
        return logits.sum() * 0.0
    picked = F.log_softmax(logits, -1).gather(1, labels.long().unsqueeze(1)).squeeze(1)
    return -(picked * weight).sum() / total


def losses(model, half):
    batch, dicts, t = half
    out = model.step_outputs(batch, dicts, model.text_memory(batch, dicts, True, False), True)
    fused = masked_cross_entropy(out["fused"], t["slot"], t["weight"])
    masked = out["global"] + (batch["nav_mask"] - 1.0) * -NEG
    glob = masked_cross_entropy(masked, t["slot"], t["weight"])
    local = masked_cross_entropy(out["local_tokens"], t["local"], t["weight"] * t["local_valid"])
    return fused + glob + local, (float(fused), float(glob), float(local))


def read_half(path):
    raw = load_file(path)
    dicts = {k[5:]: v for k, v in raw.items() if k.startswith("dict.")}
    targets = {k[7:]: v for k, v in raw.items() if k.startswith("target.")}
    batch = {k: v for k, v in raw.items() if "." not in k}
    return batch, dicts, targets


def main() -> None:
    d = sys.argv[1]
    spec = json.load(open(os.path.join(d, "spec.json")))
    torch.set_num_threads(spec["threads"])
    cfg = spec["config"]
    if cfg.get("candidate_logits", "mean") != "mean" or cfg.get("reverted") or cfg["causal"].get("gated"):
        raise SystemExit("train_torch.py mirrors the shipped network only (mean candidate logits, ungated, nothing reverted)")
    params = {k: v.clone().requires_grad_(True) for k, v in load_file(os.path.join(d, "weights.safetensors")).items()}
    halves = [read_half(os.path.join(d, f"half{i}.safetensors")) for i in (0, 1)]
    model = Rsmp(params, cfg)
    opt = torch.optim.AdamW(
        list(params.values()), lr=spec["lr"], betas=(0.9, 0.999), eps=1e-8, weight_decay=spec["weight_decay"]
    )

    def step():
        opt.zero_grad(set_to_none=True)
        got = []
        for h in halves:
            total, parts = losses(model, h)
            # The mean of the halves' gradients, as clash averages its two GradStores.
            (total / len(halves)).backward()
            got.append(parts)
        opt.step()
        return [sum(p[i] for p in got) / len(got) for i in range(3)]

    first = step()
    for _ in range(spec["warmup"]):
        step()
    times = []
    for _ in range(spec["steps"]):
        s = time.perf_counter()
        step()
        times.append((time.perf_counter() - s) * 1e3)
    times.sort()
    pick = lambda q: times[min(len(times) - 1, int(q * len(times)))]
    print(json.dumps({
        "torch_version": torch.__version__,
        "threads": torch.get_num_threads(),
        "first_losses": first,
        "median_ms": pick(0.5),
        "p99_ms": pick(0.99),
        "step_ms": times,
    }))


if __name__ == "__main__":
    main()
