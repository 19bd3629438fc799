#!/usr/bin/env python3
"""Copy an RSMP checkpoint folder with some confounder dictionaries set to zero.

The knock-out of docs/rsmp.md (Ablations): with a dictionary zeroed, the attention of its
back-door or front-door module averages one constant, so the module adds a fixed vector
instead of what it looked up; the weights are unchanged. Standard library only.

    scripts/zero-dictionaries.py models/rsmp-tiny /tmp/knock all
    clash eval --split val_unseen --agent rsmp --checkpoint /tmp/knock --limit 200

NAMES: `all`, or a comma-separated list of text_backdoor, visual_backdoor, text_frontdoor,
view_frontdoor, node_frontdoor.
"""
import json
import os
import struct
import sys

ALL = ["text_backdoor", "visual_backdoor", "text_frontdoor", "view_frontdoor", "node_frontdoor"]


def main() -> int:
    if len(sys.argv) != 4:
        print(__doc__, file=sys.stderr)
        return 2
    src, dst, names = sys.argv[1], sys.argv[2], sys.argv[3]
    names = ALL if names == "all" else names.split(",")
    path = os.path.join(src, "dictionaries.safetensors")
    with open(path, "rb") as f:
        data = bytearray(f.read())
    if len(data) < 8:
        print(f"{path}: too short for a safetensors file", file=sys.stderr)
        return 1
    n = struct.unpack("<Q", data[:8])[0]
    try:
        header = json.loads(data[8 : 8 + n])
    except ValueError as e:
        print(f"{path}: unreadable safetensors header: {e}", file=sys.stderr)
        return 1
    for name in names:
        if name not in header or name == "__metadata__":
            known = ", ".join(k for k in header if k != "__metadata__")
            print(f"{path}: no dictionary {name!r} (it has {known})", file=sys.stderr)
            return 1
        start, end = header[name]["data_offsets"]
        if 8 + n + end > len(data):
            print(f"{path}: {name} runs past the end of the file (truncated?)", file=sys.stderr)
            return 1
        data[8 + n + start : 8 + n + end] = bytes(end - start)
    os.makedirs(dst, exist_ok=True)
    if os.path.samefile(src, dst):
        print(f"{dst}: the output folder is the checkpoint itself; give another", file=sys.stderr)
        return 1
    for entry in os.listdir(src):
        if entry != "dictionaries.safetensors" and not os.path.exists(os.path.join(dst, entry)):
            os.symlink(os.path.abspath(os.path.join(src, entry)), os.path.join(dst, entry))
    out = os.path.join(dst, "dictionaries.safetensors")
    # A link left there (say, to the checkpoint's own file) must not be written through.
    if os.path.lexists(out):
        os.unlink(out)
    with open(out, "wb") as f:
        f.write(bytes(data))
    print(f"{dst}: {src} with {', '.join(names)} zeroed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
