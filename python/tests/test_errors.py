"""Bad input from Python raises a Python exception naming the problem; no panic crosses."""

import gzip

import numpy as np
import pytest

import clash


@pytest.fixture(scope="module")
def env():
    return clash.VlnEnv(limit=3, rgb_px=0, depth_px=16, pose=True)


def test_an_action_id_out_of_range_is_a_value_error(env):
    env.reset()
    with pytest.raises(ValueError, match="action 7 is not one of habitat's action ids"):
        env.step(7)
    with pytest.raises(ValueError, match="not an integer action id"):
        env.step(1.5)


def test_a_step_after_the_end_raises_episode_over(env):
    env.reset()
    env.step(clash.STOP)
    with pytest.raises(clash.EpisodeOverError, match="after the episode ended"):
        env.step(clash.MOVE_FORWARD)
    assert issubclass(clash.EpisodeOverError, RuntimeError)


def test_a_step_before_reset_is_an_error():
    fresh = clash.VlnEnv(limit=1, rgb_px=0, depth_px=16)
    with pytest.raises(clash.ClashError, match="step before reset"):
        fresh.step(1)


def test_an_episode_file_that_does_not_parse_names_the_file(tmp_path):
    d = tmp_path / "val_unseen"
    d.mkdir()
    (tmp_path / "scenes").mkdir()
    with gzip.open(d / "val_unseen.json.gz", "wt") as f:
        f.write('{"episodes": [{"episode_id": "one"')
    with pytest.raises(clash.DatasetError, match="val_unseen.json.gz"):
        clash.VlnEnv(tmp_path, "val_unseen")


def test_wrong_shapes_are_value_errors(env):
    vec = clash.VectorVlnEnv(2, limit=2, rgb_px=0, depth_px=16)
    vec.reset()
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        vec.step(np.zeros((2, 1), dtype=np.int64))
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        vec.step([1, 1, 1])
    agent = clash.Agent("handcrafted")
    obs, _ = env.reset()
    bad = dict(obs, depth=np.zeros((12, 16, 16), dtype=np.float32))
    with pytest.raises(ValueError, match="depth"):
        agent.act(bad)
    bad = dict(obs, position=np.zeros(2))
    with pytest.raises(ValueError, match="position"):
        agent.act(bad)
    bad = dict(obs, depth=np.full((12, 16, 16, 1), np.nan, dtype=np.float32))
    with pytest.raises(ValueError, match="NaN"):
        agent.act(bad)


def test_unknown_choices_name_the_valid_ones():
    with pytest.raises(ValueError, match="handcrafted"):
        clash.Agent("nonsense")
    with pytest.raises(ValueError, match="num_envs 0"):
        clash.VectorVlnEnv(0, limit=2)
    with pytest.raises(clash.ClashError, match="out of range"):
        clash.VlnEnv(limit=2, rgb_px=0, depth_px=16).reset(options={"episode_index": 99})
