"""habitat-lab's own reader, task, measures and Benchmark on clash's world and episodes."""

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

import clash
import clash.habitat as ch  # before habitat: it lets habitat-lab import without habitat-sim
import habitat  # noqa: E402
from conftest import clash_eval, same

N = 20


@pytest.fixture(scope="module")
def data():
    clash.VlnEnv(limit=1, rgb_px=0, depth_px=8)  # generates the built-in dataset once
    return Path(str(clash.builtin_dir()))


def test_r2rvln_reader_loads_every_builtin_split_unmodified(data):
    from habitat.config import read_write
    from habitat.datasets.vln.r2r_vln_dataset import VLNDatasetV1

    for split in ("train", "val_seen", "val_unseen", "test"):
        config = ch.vln_config(data, split).habitat.dataset
        ds = VLNDatasetV1(config)
        with gzip.open(data / split / f"{split}.json.gz", "rt") as f:
            raw = json.load(f)
        assert len(ds.episodes) == len(raw["episodes"]) > 0, split
        e, r = ds.episodes[0], raw["episodes"][0]
        assert e.instruction.instruction_text == r["instruction"]["instruction_text"]
        assert e.scene_id.endswith(r["scene_id"])
        assert len(ds.instruction_vocab.word_list) == len(raw["instruction_vocab"]["word_list"])


def test_benchmark_with_clash_sim_and_agent_scores_as_clash_eval(tmp_path, data):
    ref = clash_eval(tmp_path, "rsmp", N)
    config = ch.vln_config(data, "val_unseen")
    bench = ch.ClashBenchmark(config)
    agent = ch.ClashAgent(config, "rsmp")
    # habitat's own metrics of each finished episode, read off the Benchmark's env when its
    # loop resets it for the next episode (and after the last).
    per_episode = {}
    env = bench._env
    original_reset = env.reset

    def reset_and_keep():
        if env._episode_start_time is not None:
            per_episode[int(env.current_episode.episode_id)] = dict(env.get_metrics())
        return original_reset()

    env.reset = reset_and_keep
    means = bench.evaluate(agent, num_episodes=N)
    per_episode[int(env.current_episode.episode_id)] = dict(env.get_metrics())
    assert len(per_episode) == N
    for eid, m in per_episode.items():
        r = ref[eid]
        assert same(m["distance_to_goal"], r["ne"]), (eid, m, r["ne"])
        assert same(m["success"], r["sr"]), (eid, m, r["sr"])
        assert same(m["spl"], r["spl"]), (eid, m, r["spl"])
    assert abs(means["success"] - np.mean([r["sr"] for r in ref.values()])) <= 1e-6


def test_clash_sim_answers_habitats_simulator_queries(data):
    config = ch.vln_config(data, "val_unseen")
    env = habitat.Env(config=config)
    obs = env.reset()
    assert obs["rgb"].shape == (224, 224, 3) and obs["rgb_30"].shape == (224, 224, 3)
    assert obs["depth"].shape == (256, 256, 1) and obs["lidar"].shape == (360,)
    sim = env.sim
    p = sim.get_agent_state().position
    ep = env.current_episode
    np.testing.assert_allclose(p, ep.start_position, atol=1e-5)
    d = sim.geodesic_distance(p, [g.position for g in ep.goals])
    assert abs(d - ep.info["geodesic_distance"]) < 1e-6
    q = sim.sample_navigable_point()
    assert sim.is_navigable(q)
    assert not sim.is_navigable([1e4, 0.0, 1e4])
    obs = env.step(1)
    assert isinstance(sim.previous_step_collided, bool)
    env.close()
