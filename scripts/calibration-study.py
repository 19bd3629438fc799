#!/usr/bin/env python3
"""What limits UCM's singleton sets: a study of `clash calibrate` records.

Reads the calibration records (`--records`) and the held-out records (`--heldout-records`)
of one `clash calibrate` run and prints, on the held-out steps:

1. The split conformal rule of clash-ucm (score 1 − p(true), τ the ⌈(n+1)(1−ε)⌉-th smallest
   calibration score, C = {y : 1 − p(y) ≤ τ}) after a temperature T on RSMP's softmax, for a
   few T (T = 1 is what `clash calibrate` reports): coverage, mean set size, singletons. A
   temperature is not in the paper; it is here to show whether sharpening or softening the
   planner's probabilities could buy singletons (it cannot, much).
2. The singleton ceiling (`clash_ucm::singleton_ceiling`): the largest share of steps a
   threshold on the top probability can make singletons while the steps stay covered at
   1 − ε, other steps getting covering sets. Under the teacher's label and under a tolerant
   one that also counts as right a ghost at most 0.5 m farther from the goal than the
   teacher's and a stop inside the 3 m success radius (only to size how much the label's
   strictness matters; UCM and the acceptance use the teacher's label).
3. Where RSMP's top choice and the teacher's differ, from the records' `goal_distances_m`.

Standard library only.

    clash calibrate --epsilon 0.1 --records /tmp/cal.jsonl --heldout-records /tmp/held.jsonl
    scripts/calibration-study.py /tmp/cal.jsonl /tmp/held.jsonl
"""
import json
import math
import sys

EPSILON = 0.1
SUCCESS_M = 3.0
NEAR_TIE_M = 0.5
TEMPERATURES = [0.5, 1.0, 1.5, 2.0, 4.0, 8.0]


def load(path):
    rows = []
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                r = json.loads(line)
                probs = [float(p) for p in r["probs"]]
                t = int(r["true_index"])
            except (ValueError, KeyError, TypeError) as e:
                raise SystemExit(f"{path}:{n}: not a calibration record ({e})")
            if not probs or not 0 <= t < len(probs):
                raise SystemExit(f"{path}:{n}: true_index {t} outside {len(probs)} candidates")
            rows.append((probs, t, r.get("goal_distances_m") or []))
    if not rows:
        raise SystemExit(f"{path}: no records")
    return rows


def tempered(probs, temperature):
    logs = [math.log(max(p, 1e-30)) / temperature for p in probs]
    top = max(logs)
    e = [math.exp(x - top) for x in logs]
    s = sum(e)
    return [x / s for x in e]


def argmax(p):
    return max(range(len(p)), key=lambda i: (p[i], -i))


def ceiling(steps, epsilon):
    """steps: (top probability, right) pairs; see clash_ucm::singleton_ceiling."""
    steps = sorted(steps, key=lambda s: -s[0])
    budget = epsilon * len(steps)
    misses = taken = i = 0
    while i < len(steps):
        j, group = i, 0
        while j < len(steps) and steps[j][0] == steps[i][0]:
            group += not steps[j][1]
            j += 1
        if misses + group > budget + 1e-9:
            break
        misses, taken, i = misses + group, j, j
    return taken / len(steps)


def tolerant_right(probs, t, dist):
    a = argmax(probs)
    if a == t:
        return True
    if len(dist) != len(probs):
        return False
    if a == 0:
        return dist[0] is not None and dist[0] < SUCCESS_M
    return t > 0 and dist[a] is not None and dist[t] is not None and dist[a] - dist[t] <= NEAR_TIE_M


def main() -> int:
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    cal, held = load(sys.argv[1]), load(sys.argv[2])
    n = len(cal)
    rank = math.ceil((n + 1) * (1 - EPSILON))
    print(f"{n} calibration steps, {len(held)} held-out steps, ε = {EPSILON}")
    print("\n| T | τ | coverage | mean set size | singletons |\n|---:|---:|---:|---:|---:|")
    for temp in TEMPERATURES:
        scores = sorted(1 - tempered(p, temp)[t] for p, t, _ in cal)
        tau = 1.0 if rank > n else scores[rank - 1]
        cov = size = single = 0
        for p, t, _ in held:
            q = tempered(p, temp)
            c = [i for i, x in enumerate(q) if 1 - x <= tau]
            cov += t in c
            size += len(c)
            single += len(c) == 1
        m = len(held)
        print(f"| {temp} | {tau:.5f} | {cov / m:.3f} | {size / m:.2f} | {100 * single / m:.1f} % |")
    strict = [(max(p), argmax(p) == t) for p, t, _ in held]
    tolerant = [(max(p), tolerant_right(p, t, d)) for p, t, d in held]
    for name, steps in [("teacher's label", strict), ("tolerant label", tolerant)]:
        top1 = sum(r for _, r in steps) / len(steps)
        print(f"\n{name}: top-1 {100 * top1:.1f} %, singleton ceiling {100 * ceiling(steps, EPSILON):.1f} %")
    if any(len(d) != len(p) for p, _, d in held):
        print("\n(records without goal_distances_m: no disagreement breakdown)")
        return 0
    kinds, regrets = {}, []
    for p, t, d in held:
        a = argmax(p)
        if a == t:
            k = "agrees with the teacher"
        elif a == 0:
            inside = d[0] is not None and d[0] < SUCCESS_M
            k = f"stops {'inside' if inside else 'outside'} {SUCCESS_M:g} m, the teacher walks on"
        elif t == 0:
            k = "walks on, the teacher stops"
        elif d[a] is None:
            k = "picks a ghost with no path to the goal"
        else:
            g = d[a] - d[t]
            regrets.append(g)
            k = (
                f"picks a ghost ≤ {NEAR_TIE_M:g} m farther from the goal"
                if g <= NEAR_TIE_M
                else "picks a ghost 0.5–1 m farther" if g <= 1.0 else "picks a ghost > 1 m farther"
            )
        kinds[k] = kinds.get(k, 0) + 1
    print("\n| RSMP's top choice | steps | share |\n|---|---:|---:|")
    for k, v in sorted(kinds.items(), key=lambda kv: -kv[1]):
        print(f"| {k} | {v} | {100 * v / len(held):.1f} % |")
    if regrets:
        regrets.sort()
        print(f"\nghost for ghost: median {regrets[len(regrets) // 2]:.2f} m farther from the goal than the teacher's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
