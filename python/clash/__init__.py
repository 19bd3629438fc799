"""clash: CLASH for vision-and-language navigation in continuous environments, from Python.

- :class:`VlnEnv` / :class:`VectorVlnEnv`: the built-in world (no habitat-sim, no scene
  downloads) as a gymnasium environment, with habitat's action ids (0 STOP, 1 MOVE_FORWARD,
  2 TURN_LEFT, 3 TURN_RIGHT) and the VLN-CE metrics of ``clash eval`` in ``info`` when an
  episode ends.
- :class:`Agent`: any agent of ``clash eval --agent`` that acts from its sensors (``rsmp``:
  waypoints, topological map, controller and the small planner; ``random``;
  ``handcrafted``), one action per :meth:`Agent.act`.
- :mod:`clash.habitat`: the built-in world as habitat-lab's simulator ``Clash-v0`` and the
  agent as a ``habitat.Agent``.

Example::

    import clash
    env = clash.VlnEnv(split="val_unseen", limit=20, pose=True)
    agent = clash.Agent("rsmp")
    obs, info = env.reset()
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(agent.act(obs))
        done = terminated or truncated
    print(info["sr"], info["spl"], info["ne"])
"""

from __future__ import annotations

import operator
from os import PathLike
from typing import Any, Dict, Optional, Sequence, Tuple, Union

import gymnasium as gym
import numpy as np

from . import _clash
from ._clash import (
    ACTION_NAMES,
    Agent,
    ClashError,
    DatasetError,
    EpisodeOverError,
    builtin_dir,
    rust_steps_per_second,
)

__all__ = [
    "ACTION_NAMES",
    "Agent",
    "ClashError",
    "DatasetError",
    "EpisodeOverError",
    "MOVE_FORWARD",
    "STOP",
    "TURN_LEFT",
    "TURN_RIGHT",
    "VectorVlnEnv",
    "VlnEnv",
    "builtin_dir",
    "rust_steps_per_second",
]

STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2, 3

Path = Union[str, PathLike]


def _spaces(num_views: int, rgb_px: int, depth_px: int, lidar: bool, pose: bool) -> gym.spaces.Dict:
    parts: Dict[str, gym.spaces.Space] = {}
    if rgb_px:
        parts["rgb"] = gym.spaces.Box(0, 255, (num_views, rgb_px, rgb_px, 3), np.uint8)
    if depth_px:
        parts["depth"] = gym.spaces.Box(0.0, 10.0, (num_views, depth_px, depth_px, 1), np.float32)
    if lidar:
        parts["lidar"] = gym.spaces.Box(0.0, np.inf, (360,), np.float32)
    if pose:
        parts["position"] = gym.spaces.Box(-np.inf, np.inf, (3,), np.float64)
        parts["heading"] = gym.spaces.Box(-np.pi, np.pi, (), np.float64)
    return gym.spaces.Dict(parts)


def _action(a: Any) -> int:
    try:
        return operator.index(a)
    except TypeError:
        raise ValueError(f"action {a!r} is not an integer action id (0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT)") from None


class VlnEnv(gym.Env):
    """Episodes of a dataset of the built-in world, one low-level action per :meth:`step`.

    ``data`` is a dataset folder in the R2R-CE layout with the built-in world's ``scenes/``
    (``clash gen --out D``); the built-in default dataset when ``None`` (generated on first
    use, about 40 s). Observations: ``rgb`` uint8 ``(V, H, W, 3)``, ``depth`` float32
    ``(V, H, W, 1)`` in metres, ``lidar`` float32 ``(360,)``, ``instruction`` (``text``,
    ``tokens``, ``trajectory_id``), ``episode_id``, and with ``pose=True`` ``position`` and
    ``heading``. View ``i`` looks ``i · 360°/V`` clockwise of the heading (VLN-CE's order).
    The reward is the metres of geodesic distance to the goal the step gained. When the
    episode ends (STOP: ``terminated``; the step limit: ``truncated``) ``info`` holds the
    measures ``clash eval`` writes for it (``tl``, ``ne``, ``osr``, ``sr``, ``spl``,
    ``ndtw``, ``sdtw``, ``steps``, ``collisions``, ``d0``, ``episode_id``, ...).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        data: Optional[Path] = None,
        split: str = "val_unseen",
        *,
        limit: Optional[int] = None,
        num_views: int = 12,
        rgb_px: int = 224,
        depth_px: int = 256,
        hfov_deg: float = 90.0,
        lidar: bool = True,
        pose: bool = False,
        max_steps: int = 500,
        success_distance: float = 3.0,
        sliding: bool = True,
    ) -> None:
        self._core = _clash.VlnEnv(
            None if data is None else str(data), split, limit, num_views, rgb_px, depth_px,
            hfov_deg, lidar, pose, max_steps, success_distance, sliding,
        )
        self.action_space = gym.spaces.Discrete(4)
        self.observation_space = _spaces(num_views, rgb_px, depth_px, lidar, pose)

    @property
    def num_episodes(self) -> int:
        return self._core.num_episodes

    @property
    def episode_ids(self) -> list:
        return self._core.episode_ids

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None) -> Tuple[dict, dict]:
        """Start the next episode of the split (in file order, then round again), or the one
        at ``options["episode_index"]``."""
        super().reset(seed=seed)
        index = (options or {}).get("episode_index")
        obs = self._core.reset(None if index is None else operator.index(index))
        return obs, {"episode_id": obs.get("episode_id")}

    def step(self, action: Any) -> Tuple[dict, float, bool, bool, dict]:
        return self._core.step(_action(action))


class VectorVlnEnv:
    """``num_envs`` environments of :class:`VlnEnv`'s kind stepped together on Rust threads,
    the GIL released. Environment ``i`` walks episodes ``i, i + n, ...``; one that ends is
    reset in the same :meth:`step` (its ``infos[i]`` holds the finished episode's measures,
    its observation is the next episode's first). Arrays gain a leading ``(num_envs,)``
    axis; ``instruction`` and ``episode_id`` are lists."""

    def __init__(self, num_envs: int, data: Optional[Path] = None, split: str = "val_unseen", **kwargs: Any) -> None:
        args = dict(limit=None, num_views=12, rgb_px=224, depth_px=256, hfov_deg=90.0, lidar=True,
                    pose=False, max_steps=500, success_distance=3.0, sliding=True)
        unknown = set(kwargs) - set(args)
        if unknown:
            raise TypeError(f"VectorVlnEnv got unknown arguments {sorted(unknown)}")
        args.update(kwargs)
        self._core = _clash.VectorVlnEnv(operator.index(num_envs), None if data is None else str(data), split, *args.values())
        self.num_envs = self._core.num_envs
        self.single_action_space = gym.spaces.Discrete(4)

    def reset(self) -> dict:
        return self._core.reset()

    def step(self, actions: Union[Sequence[int], np.ndarray]) -> Tuple[dict, np.ndarray, np.ndarray, np.ndarray, list]:
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(
                f"actions must be an integer array of shape ({self.num_envs},), got {a.dtype} {a.shape}"
            )
        return self._core.step(a.astype(np.int64).tolist())
