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
import os
import sys

import checkpoint_copy

ALL = ["text_backdoor", "visual_backdoor", "text_frontdoor", "view_frontdoor", "node_frontdoor"]


def main() -> int:
    if len(sys.argv) != 4:
        print(__doc__, file=sys.stderr)
        return 2
    src, dst, names = sys.argv[1], sys.argv[2], sys.argv[3]
    names = ALL if names == "all" else names.split(",")
    path = os.path.join(src, "dictionaries.safetensors")
    read = checkpoint_copy.read(path)
    if read is None:
        return 1
    data, n, header = read
    for name in names:
        if name not in header or name == "__metadata__":
            known = ", ".join(k for k in header if k != "__metadata__")
            print(f"{path}: no dictionary {name!r} (it has {known})", file=sys.stderr)
            return 1
        span = checkpoint_copy.tensor_span(path, data, n, header, name)
        if span is None:
            return 1
        data[span[0] : span[1]] = bytes(span[1] - span[0])
    if not checkpoint_copy.write(src, dst, "dictionaries.safetensors", data):
        return 1
    print(f"{dst}: {src} with {', '.join(names)} zeroed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
