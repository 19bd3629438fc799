"""VlnEnv / VectorVlnEnv / Agent against `clash eval` on the same episodes."""

import math

import numpy as np
import pytest

import clash
from conftest import clash_eval, same

N = 20


def run_episode(env, agent, index):
    obs, _ = env.reset(options={"episode_index": index})
    agent.reset()
    while True:
        obs, reward, terminated, truncated, info = env.step(agent.act(obs))
        if terminated or truncated:
            return info


def test_observations_have_the_documented_layout():
    env = clash.VlnEnv(limit=2, pose=True)
    obs, info = env.reset()
    assert obs["rgb"].shape == (12, 224, 224, 3) and obs["rgb"].dtype == np.uint8
    assert obs["depth"].shape == (12, 256, 256, 1) and obs["depth"].dtype == np.float32
    assert obs["lidar"].shape == (360,) and obs["lidar"].dtype == np.float32
    assert obs["position"].shape == (3,) and isinstance(obs["heading"], float)
    assert isinstance(obs["instruction"]["text"], str) and len(obs["instruction"]["text"]) > 10
    assert info["episode_id"] == env.episode_ids[0]
    assert env.observation_space["rgb"].contains(obs["rgb"])
    # The views differ: view i looks 30° further clockwise.
    assert not np.array_equal(obs["depth"][0], obs["depth"][3])
    # A turn left by 15° twice is view 11 (30° counter-clockwise) becoming view 0.
    env.step(clash.TURN_LEFT)
    obs2, *_ = env.step(clash.TURN_LEFT)
    np.testing.assert_allclose(obs2["depth"][0], obs["depth"][11], atol=1e-4)


@pytest.mark.parametrize("agent", ["handcrafted", "random"])
def test_a_baseline_driven_from_python_scores_as_clash_eval(tmp_path, agent):
    ref = clash_eval(tmp_path, agent, N)
    env = clash.VlnEnv(limit=N, pose=True, rgb_px=0)
    a = clash.Agent(agent)
    for i in range(N):
        info = run_episode(env, a, i)
        r = ref[info["episode_id"]]
        for k in ("ne", "sr", "spl", "tl", "ndtw", "steps"):
            assert same(info[k], r[k]), (agent, info["episode_id"], k, info[k], r[k])


def test_the_planner_driven_from_python_scores_as_clash_eval(tmp_path):
    ref = clash_eval(tmp_path, "rsmp", 10)
    env = clash.VlnEnv(limit=10, pose=True)
    a = clash.Agent("rsmp")
    for i in range(10):
        info = run_episode(env, a, i)
        r = ref[info["episode_id"]]
        for k in ("ne", "sr", "spl", "steps"):
            assert same(info[k], r[k]), (info["episode_id"], k, info[k], r[k])


def test_vector_env_steps_each_environment_as_a_single_one():
    # A fixed policy: forward 6, turn left 3, forward 4, stop.
    policy = [1] * 6 + [2] * 3 + [1] * 4 + [0]
    single = clash.VlnEnv(limit=8, rgb_px=0, depth_px=32)
    expected = {}
    for i in range(8):
        single.reset(options={"episode_index": i})
        for a in policy:
            _, _, term, trunc, info = single.step(a)
        expected[info["episode_id"]] = info
    vec = clash.VectorVlnEnv(4, limit=8, rgb_px=0, depth_px=32)
    obs = vec.reset()
    assert obs["depth"].shape == (4, 12, 32, 32, 1)
    seen = {}
    for _ in range(2):
        for a in policy:
            obs, rewards, term, trunc, infos = vec.step(np.full(4, a))
        assert term.all()
        for info in infos:
            seen[info["episode_id"]] = info
    assert set(seen) == set(expected)
    for k, info in seen.items():
        for m in ("ne", "spl", "tl", "sr"):
            assert info[m] == expected[k][m] or not (math.isfinite(info[m]) or math.isfinite(expected[k][m]))
