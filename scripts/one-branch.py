#!/usr/bin/env python3
"""Copy an RSMP checkpoint folder whose fusion uses one branch only.

The fusion knock-out of docs/rsmp.md (Ablations): RSMP fuses its branches as
B_f = w·F_l + (1 − w)·F_g with w = sigmoid(fuse([g_cls; l_cls])) (paper Eq. 7–8,
crates/clash-rsmp/src/model.rs). This writes `fuse.weight` = 0 and `fuse.bias` = −30
(`global`: w = 1e-13, the global branch decides) or +30 (`local`: w = 1 − 1e-13, the local
branch decides; a ghost not seen from the current node then gets logit 0, as the model gives
it no local term). Every other weight is unchanged, so this measures what the trained model
takes from each branch, not what a model trained without one would do (`clash train rsmp
--no-local`). Standard library only.

    scripts/one-branch.py models/rsmp-tiny /tmp/global global
    clash eval --split val_unseen --agent rsmp --checkpoint /tmp/global --limit 200
"""
import os
import struct
import sys

import checkpoint_copy

BIAS = {"global": -30.0, "local": 30.0}


def main() -> int:
    if len(sys.argv) != 4 or sys.argv[3] not in BIAS:
        print(__doc__, file=sys.stderr)
        return 2
    src, dst, branch = sys.argv[1], sys.argv[2], sys.argv[3]
    path = os.path.join(src, "rsmp.safetensors")
    read = checkpoint_copy.read(path)
    if read is None:
        return 1
    data, n, header = read
    spans = {}
    for name in ("fuse.weight", "fuse.bias"):
        if name not in header:
            print(f"{path}: no tensor {name!r} (a model trained with --no-local has one branch already)", file=sys.stderr)
            return 1
        if header[name].get("dtype") != "F32":
            print(f"{path}: {name} is {header[name].get('dtype')}, expected F32", file=sys.stderr)
            return 1
        spans[name] = checkpoint_copy.tensor_span(path, data, n, header, name)
        if spans[name] is None:
            return 1
    start, end = spans["fuse.weight"]
    data[start:end] = bytes(end - start)
    start, end = spans["fuse.bias"]
    if end - start != 4:
        print(f"{path}: fuse.bias holds {(end - start) // 4} values, expected 1", file=sys.stderr)
        return 1
    data[start:end] = struct.pack("<f", BIAS[branch])
    if not checkpoint_copy.write(src, dst, "rsmp.safetensors", data):
        return 1
    print(f"{dst}: {src} with the fusion fixed to the {branch} branch")
    return 0


if __name__ == "__main__":
    sys.exit(main())
