"""habitat-lab's own Benchmark, VLN-v0 task, R2RVLN-v1 reader and measures on clash's built-in
world (simulator Clash-v0) with clash's hierarchical agent (RSMP) as a habitat.Agent.

    pip install './python[habitat]' && CLASH_MODELS_DIR=$PWD/models python examples/python/habitat_benchmark.py
"""

import clash
import clash.habitat as ch

clash.VlnEnv(limit=1, rgb_px=0, depth_px=8)  # generates the built-in dataset on first use
config = ch.vln_config(split="val_unseen")  # vln_r2r.yaml, simulator Clash-v0, ETPNav's 12 cameras
agent = ch.ClashAgent(config, "rsmp")
metrics = ch.ClashBenchmark(config).evaluate(agent, num_episodes=20)
print({k: round(v, 3) for k, v in metrics.items()})
