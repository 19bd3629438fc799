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
import json
import os
import struct
import sys

BIAS = {"global": -30.0, "local": 30.0}


def main() -> int:
    if len(sys.argv) != 4 or sys.argv[3] not in BIAS:
        print(__doc__, file=sys.stderr)
        return 2
    src, dst, branch = sys.argv[1], sys.argv[2], sys.argv[3]
    path = os.path.join(src, "rsmp.safetensors")
    try:
        with open(path, "rb") as f:
            data = bytearray(f.read())
    except OSError as e:
        print(f"{path}: {e}", file=sys.stderr)
        return 1
    if len(data) < 8:
        print(f"{path}: too short for a safetensors file", file=sys.stderr)
        return 1
    n = struct.unpack("<Q", data[:8])[0]
    try:
        header = json.loads(data[8 : 8 + n])
    except ValueError as e:
        print(f"{path}: unreadable safetensors header: {e}", file=sys.stderr)
        return 1
    for name in ("fuse.weight", "fuse.bias"):
        if name not in header:
            print(f"{path}: no tensor {name!r} (a model trained with --no-local has one branch already)", file=sys.stderr)
            return 1
        if header[name].get("dtype") != "F32":
            print(f"{path}: {name} is {header[name].get('dtype')}, expected F32", file=sys.stderr)
            return 1
        start, end = header[name]["data_offsets"]
        if 8 + n + end > len(data):
            print(f"{path}: {name} runs past the end of the file (truncated?)", file=sys.stderr)
            return 1
    start, end = header["fuse.weight"]["data_offsets"]
    data[8 + n + start : 8 + n + end] = bytes(end - start)
    start, end = header["fuse.bias"]["data_offsets"]
    if end - start != 4:
        print(f"{path}: fuse.bias holds {(end - start) // 4} values, expected 1", file=sys.stderr)
        return 1
    data[8 + n + start : 8 + n + end] = struct.pack("<f", BIAS[branch])
    os.makedirs(dst, exist_ok=True)
    if os.path.samefile(src, dst):
        print(f"{dst}: the output folder is the checkpoint itself; give another", file=sys.stderr)
        return 1
    for entry in os.listdir(src):
        if entry != "rsmp.safetensors" and not os.path.exists(os.path.join(dst, entry)):
            os.symlink(os.path.abspath(os.path.join(src, entry)), os.path.join(dst, entry))
    out = os.path.join(dst, "rsmp.safetensors")
    # A link left there (say, to the checkpoint's own file) must not be written through.
    if os.path.lexists(out):
        os.unlink(out)
    with open(out, "wb") as f:
        f.write(bytes(data))
    print(f"{dst}: {src} with the fusion fixed to the {branch} branch")
    return 0


if __name__ == "__main__":
    sys.exit(main())
