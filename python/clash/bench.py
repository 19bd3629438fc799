"""``python -m clash.bench``: ``VlnEnv.step`` and ``VectorVlnEnv.step`` against the Rust
environment's own step loop (the same actions, the same episodes, in the same process and
run). Prints a table; ``--json`` prints the rows as JSON."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import clash


def _actions(n: int) -> list:
    # Forward-heavy walks with turns and a stop every 40 actions, as agents act.
    pattern = [1, 1, 1, 2, 1, 1, 3, 1] * 5
    pattern[-1] = 0
    return [pattern[i % len(pattern)] for i in range(n)]


def _python_single(actions, **kw) -> float:
    env = clash.VlnEnv(**kw)
    env.reset()
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return len(actions) / (time.perf_counter() - t0)


def _python_vector(actions, n: int, **kw) -> float:
    env = clash.VectorVlnEnv(n, **kw)
    env.reset()
    t0 = time.perf_counter()
    for a in actions:
        env.step(np.full(n, a, dtype=np.int64))
    return len(actions) * n / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--num-envs", type=int, default=2)
    p.add_argument("--limit", type=int, default=20)
    p.add_argument("--rgb-px", type=int, default=224)
    p.add_argument("--depth-px", type=int, default=256)
    p.add_argument("--repeats", type=int, default=5, help="alternating Rust/Python runs; medians are reported")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    acts = _actions(a.steps)
    kw = dict(limit=a.limit, rgb_px=a.rgb_px, depth_px=a.depth_px)
    rows = []
    for name, n in (("VlnEnv.step", 1), ("VectorVlnEnv.step", a.num_envs)):
        # Alternate the two so that a change in the machine's load hits both alike.
        rusts, pys = [], []
        for _ in range(a.repeats):
            rusts.append(clash.rust_steps_per_second(acts, None, "val_unseen", a.limit, 12, a.rgb_px, a.depth_px, True, n))
            pys.append(_python_single(acts, **kw) if n == 1 else _python_vector(acts, n, **kw))
        rust, py = float(np.median(rusts)), float(np.median(pys))
        rows.append({"row": name, "num_envs": n, "python_steps_per_s": py, "rust_steps_per_s": rust,
                     "python_ms_per_step": 1e3 / py, "rust_ms_per_step": 1e3 / rust, "ratio": rust / py,
                     "repeats": a.repeats, "steps": a.steps})
    if a.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"medians of {a.repeats} alternating runs of {a.steps} steps, 12 views, RGB {a.rgb_px} px, depth {a.depth_px} px, LiDAR; ratio = Python step time / Rust step time")
    print("| row | envs | Python steps/s | Rust steps/s | Python ms/step | Rust ms/step | ratio |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['row']} | {r['num_envs']} | {r['python_steps_per_s']:.1f} | {r['rust_steps_per_s']:.1f} | "
              f"{r['python_ms_per_step']:.2f} | {r['rust_ms_per_step']:.2f} | {r['ratio']:.3f} |")


if __name__ == "__main__":
    main()
