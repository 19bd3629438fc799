#!/usr/bin/env python3
"""Time the instruction encoder in PyTorch, the baseline of `clash bench rsmp`.

Loads the same text encoder folder clash loads (BERT `config.json`, `tokenizer.json`,
`model.safetensors`; the shipped planner's is all-MiniLM-L6-v2 pruned to the data's word
pieces) with Hugging Face `transformers` and `tokenizers`, encodes the same instruction
(tokenise + forward, as clash's row does) and prints one JSON object:
{"torch_version", "threads", "median_ms", "p99_ms", "tokens", "states": [[...], ...]}; clash
checks the token states against its own before it reports the ratio.

Usage: minilm_torch.py SPEC.json with {"dir", "text", "iters", "threads", "max_len"}.
Needs torch, transformers, tokenizers (`pip install torch transformers`).
"""
import json
import sys
import time

import torch
from tokenizers import Tokenizer
from transformers import BertModel


def main() -> None:
    spec = json.load(open(sys.argv[1]))
    torch.set_num_threads(spec["threads"])
    tok = Tokenizer.from_file(spec["dir"] + "/tokenizer.json")
    tok.no_padding()
    tok.enable_truncation(spec["max_len"])
    model = BertModel.from_pretrained(spec["dir"], torch_dtype=torch.float32, add_pooling_layer=False).eval()

    def encode():
        ids = tok.encode(spec["text"]).ids
        x = torch.tensor([ids])
        return model(input_ids=x, attention_mask=torch.ones_like(x), token_type_ids=torch.zeros_like(x)).last_hidden_state[0]

    times = []
    with torch.inference_mode():
        states = encode()
        for _ in range(spec["iters"]):
            t = time.perf_counter()
            encode()
            times.append((time.perf_counter() - t) * 1e3)
    times.sort()
    pick = lambda q: times[min(len(times) - 1, int(q * len(times)))]
    print(json.dumps({
        "torch_version": torch.__version__,
        "threads": torch.get_num_threads(),
        "median_ms": pick(0.5),
        "p99_ms": pick(0.99),
        "tokens": states.shape[0],
        "states": states.tolist(),
    }))


if __name__ == "__main__":
    main()
