#!/usr/bin/env python3
"""Time RSMP's decision step in PyTorch, the baseline of `clash bench rsmp`.

The network is clash's `Rsmp` (crates/clash-rsmp/src/model.rs) written again in PyTorch,
layer for layer: DUET's post-LN transformer layers (https://github.com/cshizhe/VLN-DUET,
`map_nav_src/models/vilmodel.py`) plus CLASH's back-door and front-door modules. It reads
the weights, dictionaries and one collated decision step that clash wrote, so both sides
compute the same numbers on the same inputs: the fused logits are printed and clash checks
them against its own before it reports any ratio.

Usage: duet_torch.py DIR, where DIR holds `weights.safetensors` (clash's parameter names),
`inputs.safetensors` (the batch's fields and the five dictionaries, prefixed `dict.`) and
`spec.json` ({"config": RsmpConfig, "iters": N}). Prints one JSON object.

Timed rows (median and p99 over `iters` steps, after one warm-up):
- `duet`: as DUET runs an episode: the instruction branch (projection, back-door,
  front-door) once per episode, outside the timer; per step the panorama encoder, the local
  and the global branch, whose cross-attention layers project the instruction's keys and
  values again at every step (DUET's `GraphLXRTXLayer`).
- `duet_kv_cached`: the same, with each cross-attention layer's instruction keys and values,
  and the keys and values of the confounder dictionaries the step attends to, computed once
  per episode too (what clash does).
- `duet_no_causal`: `duet` without the back-door and front-door modules (DUET itself).

Needs torch, safetensors and numpy (`pip install torch safetensors`).
"""
import json
import math
import os
import sys
import time

import torch
import torch.nn.functional as F
from safetensors.torch import load_file

NEG = -1e9


class Rsmp:
    """clash's `Rsmp`, functional over a dict of parameters named as clash names them."""

    def __init__(self, params, config):
        self.p = params
        self.c = config
        self.h = config["hidden"]
        self.heads = config["heads"]

    def lin(self, name, x):
        return F.linear(x, self.p[name + ".weight"], self.p.get(name + ".bias"))

    def ln(self, name, x):
        return F.layer_norm(x, (self.h,), self.p[name + ".weight"], self.p[name + ".bias"], 1e-12)

    def split(self, t):
        b, l, _ = t.shape
        return t.view(b, l, self.heads, self.h // self.heads).transpose(1, 2)

    def kv(self, name, kv):
        return self.split(self.lin(name + ".k", kv)), self.split(self.lin(name + ".v", kv))

    def attn(self, name, x, kv, bias, cached=None):
        b, lq, h = x.shape
        q = self.split(self.lin(name + ".q", x))
        k, v = cached if cached is not None else self.kv(name, kv)
        att = q @ k.transpose(-1, -2) * (1.0 / math.sqrt(h // self.heads))
        if bias is not None:
            att = att + bias
        out = torch.softmax(att, -1) @ v
        return self.lin(name + ".o", out.transpose(1, 2).reshape(b, lq, h))

    def self_layer(self, name, x, bias):
        x = self.ln(name + ".ln1", x + self.attn(name + ".attn", x, x, bias))
        f = self.lin(name + ".ffn.down", F.gelu(self.lin(name + ".ffn.up", x), approximate="tanh"))
        return self.ln(name + ".ln2", x + f)

    def cross_layer(self, name, x, text, text_bias, self_bias, cached=None):
        c = self.attn(name + ".cross", x, text, text_bias, cached)
        x = self.ln(name + ".ln_c", x + c)
        return self.self_layer(name + ".self", x, self_bias)

    def dict_kv(self, name, attn, d, bsz):
        """Keys and values of a confounder dictionary (constants of the network)."""
        z = self.lin(name + ".fz", d).unsqueeze(0).expand(bsz, -1, -1)
        return self.kv(name + "." + attn, z)

    def backdoor(self, name, x, d, cached=None):
        hx = self.lin(name + ".fx", x)
        kv = cached if cached is not None else self.dict_kv(name, "attn", d, x.shape[0])
        ez = self.attn(name + ".attn", hx, None, None, kv)
        return self.ln(name + ".ln", x + self.lin(name + ".psi", hx + ez))

    def frontdoor(self, name, x, d, bias, cached=None):
        kv = cached if cached is not None else self.dict_kv(name, "cross", d, x.shape[0])
        ex = self.attn(name + ".cross", x, None, None, kv)
        em = self.attn(name + ".self", x, x, bias)
        return self.ln(name + ".ln", x + ex + em)

    def head(self, name, x):
        hid = self.ln(name + ".ln", torch.relu(self.lin(name + ".a", x)))
        return self.lin(name + ".b", hid).squeeze(-1)

    @staticmethod
    def key_bias(mask):
        return ((mask - 1.0) * 1e9)[:, None, None, :]

    def text_memory(self, b, d, causal, cache_kv):
        """The instruction branch, once per episode (and the cross layers' keys/values)."""
        text_bias = self.key_bias(b["text_mask"])
        t = self.ln("text_ln", self.lin("text_proj", b["text"]))
        for i in range(self.c["text_layers"]):
            t = self.self_layer(f"text_layers.{i}", t, text_bias)
        if causal and self.c["causal"]["text_backdoor"]:
            t = self.backdoor("text_backdoor", t, d["text_backdoor"])
        if causal and self.c["causal"]["frontdoor"]:
            t = self.frontdoor("frontdoor_text", t, d["text_frontdoor"], text_bias)
        kv = {}
        if cache_kv:
            for branch in ("local_layers", "global_layers"):
                for i in range(self.c["cross_layers"]):
                    name = f"{branch}.{i}.cross"
                    kv[name] = self.kv(name, t)
            # The dictionaries the step attends to are constants too (clash keeps them with
            # the instruction's memory).
            bsz = t.shape[0]
            kv["visual_backdoor"] = self.dict_kv("visual_backdoor", "attn", d["visual_backdoor"], bsz)
            kv["frontdoor_view"] = self.dict_kv("frontdoor_view", "cross", d["view_frontdoor"], bsz)
            kv["frontdoor_node"] = self.dict_kv("frontdoor_node", "cross", d["node_frontdoor"], bsz)
        return t, text_bias, kv

    def step(self, b, d, memory, causal):
        """One decision step given the instruction memory: fused logits `[B, 1+N]`."""
        return self.step_outputs(b, d, memory, causal)["fused"]

    def step_outputs(self, b, d, memory, causal):
        """The step's fused, global and local-token logits (clash's `RsmpOutput`)."""
        t, text_bias, kv = memory
        c, h = self.c, self.h
        bsz = b["views"].shape[0]
        cz = c["causal"]
        v = self.ln("view_ln", self.lin("view_proj", b["views"]) + self.lin("dir_proj", b["view_dir"]))
        for i in range(c["pano_layers"]):
            v = self.self_layer(f"pano_layers.{i}", v, None)
        if causal and cz["visual_backdoor"]:
            v = self.backdoor("visual_backdoor", v, d["visual_backdoor"], kv.get("visual_backdoor"))
        nv, nc = v.shape[1], b["cand_mask"].shape[1]
        # Local branch.
        types = self.p["nav_type.weight"]
        view_t = v + types[0]
        cand_t = b["cand_interp"] @ v + self.lin("cand_pos", b["cand_pos"]) + types[b["cand_type"].long()]
        cls = (self.p["local_cls"] + types[3]).view(1, 1, h).expand(bsz, 1, h) + self.lin("start_pos", b["start_pos"]).unsqueeze(1)
        x = torch.cat([cls, view_t, cand_t], 1)
        mask = torch.cat([torch.ones(bsz, 1 + nv), b["cand_mask"]], 1)
        bias = self.key_bias(mask)
        if causal and cz["frontdoor"]:
            x = self.frontdoor("frontdoor_view", x, d["view_frontdoor"], bias, kv.get("frontdoor_view"))
        for i in range(c["cross_layers"]):
            name = f"local_layers.{i}"
            x = self.cross_layer(name, x, t, text_bias, bias, kv.get(name + ".cross"))
        logits = self.head("local_head", x)
        local_stop, cand_logits, local_cls = logits[:, :1], logits[:, 1 + nv:], x[:, 0]
        # Global branch.
        steps = b["node_step"].long().clamp(0, max(c["max_steps"], 1) - 1)
        temb = self.p["type_emb.weight"]
        nodes = self.lin("node_proj", b["node_feat"]) + self.lin("node_pos", b["node_pos"]) + self.p["step_emb.weight"][steps] + temb[b["node_type"].long()]
        nodes = self.ln("node_ln", nodes)
        g = torch.cat([temb[0].view(1, 1, h).expand(bsz, 1, h), nodes], 1)
        kb = self.key_bias(torch.cat([torch.ones(bsz, 1), b["node_mask"]], 1))
        if causal and cz["frontdoor"]:
            g = self.frontdoor("frontdoor_node", g, d["node_frontdoor"], kb, kv.get("frontdoor_node"))
        gb = self.lin("graph_bias", b["pair_dist"].unsqueeze(-1)).squeeze(-1).unsqueeze(1)
        gbias = gb + kb
        for i in range(c["cross_layers"]):
            name = f"global_layers.{i}"
            g = self.cross_layer(name, g, t, text_bias, gbias, kv.get(name + ".cross"))
        glog = self.head("global_head", g)
        # Fusion.
        cl = cand_logits * b["cand_mask"]
        s = (cl.unsqueeze(1) @ b["cand_to_node"]).squeeze(1)
        count = b["cand_to_node"].sum(1).clamp(min=1.0)
        local_slots = torch.cat([local_stop, s / count], 1)
        w = torch.sigmoid(self.lin("fuse", torch.cat([g[:, 0], local_cls], 1)))
        fused = local_slots * w + glog * (1 - w)
        local_tokens = torch.cat([local_stop, cand_logits + (b["cand_mask"] - 1.0) * -NEG], 1)
        return {
            "fused": fused + (b["nav_mask"] - 1.0) * -NEG,
            "global": glog,
            "local_tokens": local_tokens,
        }


def timed(iters, f):
    f()
    t = []
    for _ in range(iters):
        s = time.perf_counter()
        f()
        t.append((time.perf_counter() - s) * 1e3)
    t.sort()
    pick = lambda q: t[min(len(t) - 1, int(q * len(t)))]
    return pick(0.5), pick(0.99)


def main() -> None:
    d = sys.argv[1]
    spec = json.load(open(os.path.join(d, "spec.json")))
    torch.set_num_threads(spec.get("threads", torch.get_num_threads()))
    params = load_file(os.path.join(d, "weights.safetensors"))
    inputs = load_file(os.path.join(d, "inputs.safetensors"))
    dicts = {k[5:]: v for k, v in inputs.items() if k.startswith("dict.")}
    batch = {k: v for k, v in inputs.items() if not k.startswith("dict.")}
    model = Rsmp(params, spec["config"])
    iters = spec["iters"]
    rows = []
    with torch.inference_mode():
        full = model.step(batch, dicts, model.text_memory(batch, dicts, True, False), True)
        for what, causal, cache_kv in [("duet", True, False), ("duet_kv_cached", True, True), ("duet_no_causal", False, False)]:
            memory = model.text_memory(batch, dicts, causal, cache_kv)
            med, p99 = timed(iters, lambda: torch.softmax(model.step(batch, dicts, memory, causal), -1).tolist())
            rows.append({"what": what, "median_ms": med, "p99_ms": p99})
        med, p99 = timed(max(iters // 4, 5), lambda: model.text_memory(batch, dicts, True, True))
        rows.append({"what": "instruction_memory", "median_ms": med, "p99_ms": p99})
    print(json.dumps({
        "torch_version": torch.__version__,
        "threads": torch.get_num_threads(),
        "rows": rows,
        "fused_logits": full.flatten().tolist(),
    }))


if __name__ == "__main__":
    main()
