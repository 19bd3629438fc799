"""What scripts/zero-dictionaries.py and scripts/one-branch.py share: read one safetensors file
of a checkpoint folder, and write a copy of the folder with that file replaced (the other
entries linked). Standard library only."""
import json
import os
import struct
import sys


def read(path):
    """(bytes, header length, header) of a safetensors file, or None after printing why."""
    try:
        with open(path, "rb") as f:
            data = bytearray(f.read())
    except OSError as e:
        print(f"{path}: {e}", file=sys.stderr)
        return None
    if len(data) < 8:
        print(f"{path}: too short for a safetensors file", file=sys.stderr)
        return None
    n = struct.unpack("<Q", data[:8])[0]
    try:
        header = json.loads(data[8 : 8 + n])
    except ValueError as e:
        print(f"{path}: unreadable safetensors header: {e}", file=sys.stderr)
        return None
    return data, n, header


def tensor_span(path, data, n, header, name):
    """The byte range of tensor `name` in `data`, or None after printing why."""
    start, end = header[name]["data_offsets"]
    if 8 + n + end > len(data):
        print(f"{path}: {name} runs past the end of the file (truncated?)", file=sys.stderr)
        return None
    return 8 + n + start, 8 + n + end


def write(src, dst, file, data):
    """Make `dst` a copy of checkpoint folder `src` whose `file` holds `data`; False after
    printing why not."""
    os.makedirs(dst, exist_ok=True)
    if os.path.samefile(src, dst):
        print(f"{dst}: the output folder is the checkpoint itself; give another", file=sys.stderr)
        return False
    for entry in os.listdir(src):
        if entry != file and not os.path.exists(os.path.join(dst, entry)):
            os.symlink(os.path.abspath(os.path.join(src, entry)), os.path.join(dst, entry))
    out = os.path.join(dst, file)
    # A link left there (say, to the checkpoint's own file) must not be written through.
    if os.path.lexists(out):
        os.unlink(out)
    with open(out, "wb") as f:
        f.write(bytes(data))
    return True
