"""habitat-lab in both directions: the built-in world as habitat-lab's simulator ``Clash-v0``
(:class:`ClashSim`) and clash's agents as a ``habitat.Agent`` (:class:`ClashAgent`).

With ``ClashSim`` habitat-lab's own ``VLN-v0`` task, ``R2RVLN-v1`` reader and measures
(``distance_to_goal``, ``success``, ``spl``, ...) run unmodified on clash's episode files;
:func:`vln_config` makes the config (``config/benchmark/nav/vln_r2r.yaml`` with the
simulator and the dataset pointed at clash). Cameras are read from the agent's
``sim_sensors``: ``HabitatSimRGBSensor`` / ``HabitatSimDepthSensor`` at any yaw
(``orientation[1]``, radians, counter-clockwise), square images; two clash sensor types add
what clash's hierarchical agent reads besides the cameras: ``ClashLidarSensor`` (the 360-ray
2-D scan), ``ClashPoseSensor`` (the agent's position and heading in the scene's frame, as
odometry gives them; habitat's own GPS/compass sensors give the same relative to the start)
and ``ClashCollisionSensor`` (whether the last action was blocked).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from . import _habitat_compat

_habitat_compat.install()  # habitat-lab 0.3 imports habitat-sim-only parts unconditionally

try:
    import habitat
    from gym import spaces
    from habitat.core.registry import registry
    from habitat.core.simulator import (
        AgentState,
        DepthSensor,
        Observations,
        RGBSensor,
        Sensor,
        SensorSuite,
        SensorTypes,
        Simulator,
    )
except ImportError as e:  # pragma: no cover - exercised only without habitat-lab
    raise ImportError(
        "clash.habitat needs habitat-lab (pip install 'habitat-lab>=0.3'; habitat-sim is not needed)"
    ) from e

from dataclasses import dataclass

from habitat.config.default_structured_configs import (
    HabitatSimDepthSensorConfig,
    HabitatSimRGBSensorConfig,
    SimulatorSensorConfig,
)

from . import _clash

__all__ = ["ClashAgent", "ClashBenchmark", "ClashSim", "panorama_sensors", "vln_config"]


@dataclass
class ClashRGBSensorConfig(HabitatSimRGBSensorConfig):
    """An RGB camera with its own uuid (several at different yaws make the panorama)."""

    uuid: str = "rgb"


@dataclass
class ClashDepthSensorConfig(HabitatSimDepthSensorConfig):
    uuid: str = "depth"


@dataclass
class ClashLidarSensorConfig(SimulatorSensorConfig):
    """clash's 360-ray 2-D LiDAR (0.15-12 m, 0.3 m above the floor)."""

    type: str = "ClashLidarSensor"
    uuid: str = "lidar"


@dataclass
class ClashPoseSensorConfig(SimulatorSensorConfig):
    """The agent's position and heading in the scene's frame, ``[x, y, z, heading]``."""

    type: str = "ClashPoseSensor"
    uuid: str = "clash_pose"


@dataclass
class ClashCollisionSensorConfig(SimulatorSensorConfig):
    """Whether the last action was blocked (habitat's ``previous_step_collided``), which
    clash's controllers react to."""

    type: str = "ClashCollisionSensor"
    uuid: str = "collided"


_CONFIGS = {
    "ClashCollisionSensor": ClashCollisionSensorConfig,
    "HabitatSimRGBSensor": ClashRGBSensorConfig,
    "HabitatSimDepthSensor": ClashDepthSensorConfig,
    "ClashLidarSensor": ClashLidarSensorConfig,
    "ClashPoseSensor": ClashPoseSensorConfig,
}

_RGB_TYPES = {"HabitatSimRGBSensor"}
_DEPTH_TYPES = {"HabitatSimDepthSensor"}


def _yaw_deg(cfg: Any) -> float:
    o = list(getattr(cfg, "orientation", [0.0, 0.0, 0.0]) or [0.0, 0.0, 0.0])
    if abs(o[0]) > 1e-9 or abs(o[2]) > 1e-9:
        raise ValueError(f"sensor {cfg.uuid}: clash renders level cameras only (orientation {o}: pitch and roll must be 0)")
    return math.degrees(o[1])


def _square(cfg: Any) -> int:
    if cfg.width != cfg.height:
        raise ValueError(f"sensor {cfg.uuid}: clash renders square images only ({cfg.width}x{cfg.height})")
    return int(cfg.width)


class _Camera(Sensor):
    def __init__(self, sim: "ClashSim", config: Any, kind: str) -> None:
        self._sim, self._kind = sim, kind
        self.yaw_deg = _yaw_deg(config)
        self.px = _square(config)
        self.hfov = float(config.hfov)
        if kind == "depth":
            self.min_depth = float(config.min_depth)
            self.max_depth = float(config.max_depth)
            self.normalize = bool(config.normalize_depth)
        super().__init__(config=config)

    def _get_uuid(self, *args: Any, **kwargs: Any) -> str:
        return getattr(self.config, "uuid", self._kind)

    def _get_sensor_type(self, *args: Any, **kwargs: Any) -> SensorTypes:
        return SensorTypes.COLOR if self._kind == "rgb" else SensorTypes.DEPTH

    def _get_observation_space(self, *args: Any, **kwargs: Any):
        if self._kind == "rgb":
            return spaces.Box(0, 255, (self.px, self.px, 3), np.uint8)
        high = 1.0 if self.normalize else self.max_depth
        return spaces.Box(0.0, high, (self.px, self.px, 1), np.float32)

    def request(self) -> tuple:
        """What to render: ``(yaw_deg, hfov_deg, rgb_px, depth_px)``."""
        if self._kind == "rgb":
            return (self.yaw_deg, self.hfov, self.px, 0)
        return (self.yaw_deg, self.hfov, 0, self.px)

    def get_observation(self, *args: Any, **kwargs: Any) -> np.ndarray:
        rgb, depth = self._sim.frame(self)
        if self._kind == "rgb":
            return rgb
        depth = np.clip(depth, self.min_depth, self.max_depth)
        if self.normalize:
            depth = (depth - self.min_depth) / (self.max_depth - self.min_depth)
        return depth


class _ClashSensor(Sensor):
    """One of clash's non-camera sensors: ``read(core)`` gives its observation."""

    def __init__(self, sim: "ClashSim", config: Any, sensor_type: SensorTypes, space: Any, read: Any) -> None:
        self._sim, self._type, self._space, self._read = sim, sensor_type, space, read
        super().__init__(config=config)

    def _get_uuid(self, *args: Any, **kwargs: Any) -> str:
        return self.config.uuid

    def _get_sensor_type(self, *args: Any, **kwargs: Any) -> SensorTypes:
        return self._type

    def _get_observation_space(self, *args: Any, **kwargs: Any):
        return self._space

    def get_observation(self, *args: Any, **kwargs: Any) -> Any:
        return self._read(self._sim.core)


def _pose(core: "_clash.SimCore") -> np.ndarray:
    position, _, heading = core.agent_state()
    return np.array([*position, heading], dtype=np.float64)


#: type -> (habitat sensor type, observation space, reading)
_CLASH_SENSORS = {
    "ClashLidarSensor": (SensorTypes.MEASUREMENT, spaces.Box(0.0, np.inf, (360,), np.float32),
                         lambda core: core.lidar()),
    "ClashPoseSensor": (SensorTypes.POSITION, spaces.Box(-np.inf, np.inf, (4,), np.float64), _pose),
    "ClashCollisionSensor": (SensorTypes.MEASUREMENT, spaces.Discrete(2),
                             lambda core: bool(core.previous_step_collided)),
}


def _scenes_dir(scene: str) -> str:
    """``D/scenes`` of a scene path ``D/scenes/clash/<name>/<name>.json`` (R2RVLN-v1 joins
    ``scenes_dir`` and the episode's ``scene_id``)."""
    p = Path(scene)
    if len(p.parts) >= 4 and p.parts[-3] == "clash":
        return str(p.parents[2])
    return str(Path(str(_clash.builtin_dir())) / "scenes")


@registry.register_simulator(name="Clash-v0")
class ClashSim(Simulator):
    """habitat-lab's ``Simulator`` on clash's built-in world (``simulator.type: Clash-v0``)."""

    def __init__(self, config: Any) -> None:
        self.habitat_config = config
        agent = config.agents[config.agents_order[0]] if getattr(config, "agents_order", None) else next(iter(config.agents.values()))
        self._agent_config = agent
        self.core: Optional[_clash.SimCore] = None
        self._scenes: Optional[str] = None
        sensors: List[Sensor] = []
        for cfg in agent.sim_sensors.values():
            if not getattr(cfg, "uuid", None) and cfg.type not in _RGB_TYPES | _DEPTH_TYPES:
                raise ValueError(f"sensor of type {cfg.type} has no uuid")
            if cfg.type in _RGB_TYPES:
                sensors.append(_Camera(self, cfg, "rgb"))
            elif cfg.type in _DEPTH_TYPES:
                sensors.append(_Camera(self, cfg, "depth"))
            elif cfg.type in _CLASH_SENSORS:
                sensors.append(_ClashSensor(self, cfg, *_CLASH_SENSORS[cfg.type]))
            else:
                raise ValueError(f"sensor {cfg.uuid}: type {cfg.type} is not one ClashSim renders "
                                 "(HabitatSimRGBSensor, HabitatSimDepthSensor, ClashLidarSensor, ClashPoseSensor, ClashCollisionSensor)")
        self._sensor_suite = SensorSuite(sensors)
        self._cameras = [c for c in sensors if isinstance(c, _Camera)]
        self._frames: Dict[int, tuple] = {}
        self._camera_height = next((float(c.position[1]) for c in agent.sim_sensors.values()
                                    if c.type in _RGB_TYPES | _DEPTH_TYPES), 1.25)
        self._seed = 0

    @property
    def sensor_suite(self) -> SensorSuite:
        return self._sensor_suite

    @property
    def action_space(self):
        return spaces.Discrete(4)

    def _core_for(self, scene: str) -> _clash.SimCore:
        scenes = _scenes_dir(scene)
        if self.core is None or scenes != self._scenes:
            depth = [c for c in self._agent_config.sim_sensors.values() if c.type in _DEPTH_TYPES]
            self.core = _clash.SimCore(
                scenes,
                float(self.habitat_config.forward_step_size),
                float(self.habitat_config.turn_angle),
                self._camera_height,
                float(depth[0].min_depth) if depth else 0.0,
                float(depth[0].max_depth) if depth else 10.0,
            )
            self._scenes = scenes
        return self.core

    def reconfigure(self, config: Any, ep_info: Optional[Any] = None, should_close_on_new_scene: bool = True) -> None:
        self.habitat_config = config
        agent = config.agents[config.agents_order[0]] if getattr(config, "agents_order", None) else next(iter(config.agents.values()))
        self._agent_config = agent
        core = self._core_for(config.scene)
        position = [float(v) for v in agent.start_position]
        rotation = [float(v) for v in agent.start_rotation]
        core.place(config.scene, position, rotation)

    def frame(self, camera: "_Camera") -> tuple:
        return self._frames[id(camera)]

    def _observe(self) -> Observations:
        """Every camera rendered at once (in parallel, in Rust), then habitat's sensor suite
        reads them."""
        images = self._need().render_cameras([c.request() for c in self._cameras])
        self._frames = {id(c): im for c, im in zip(self._cameras, images)}
        return self._sensor_suite.get_observations()

    def reset(self) -> Observations:
        if self.core is None:
            raise _clash.ClashError("ClashSim.reset before reconfigure: habitat.Env reconfigures with an episode first")
        return self._observe()

    def step(self, action: Any, *args: Any, **kwargs: Any) -> Observations:
        if action is None:
            # habitat's task asks for the observations after an action that does not move the
            # agent (STOP) this way.
            return self._observe()
        if isinstance(action, str):
            action = {"stop": 0, "move_forward": 1, "turn_left": 2, "turn_right": 3}[action.lower()]
        self._need().step(int(action))
        return self._observe()

    def _need(self) -> _clash.SimCore:
        if self.core is None:
            raise _clash.ClashError("no scene loaded: reconfigure the simulator with an episode first")
        return self.core

    def step_physics(self, dt: float) -> None:
        """habitat's task calls this after every action; the built-in world has no physics
        (the agent's moves are resolved in ``step``)."""

    def seed(self, seed: int) -> None:
        self._seed = int(seed)

    def geodesic_distance(self, position_a: Sequence[float], position_b: Any, episode: Optional[Any] = None) -> float:
        b = np.asarray(position_b, dtype=np.float64)
        targets = [b.tolist()] if b.ndim == 1 else b.tolist()
        return self._need().geodesic_distance([float(v) for v in position_a], targets)

    def get_agent_state(self, agent_id: int = 0) -> AgentState:
        position, rotation, _ = self._need().agent_state()
        # The rotation as [x, y, z, w] (habitat-sim gives a numpy-quaternion).
        return AgentState(np.array(position, dtype=np.float32), np.array(rotation, dtype=np.float64))

    def get_observations_at(self, position=None, rotation=None, keep_agent_at_new_pose: bool = False):
        core = self._need()
        if position is None:
            return self._observe()
        old_p, old_r, _ = core.agent_state()
        core.place(core.scene, [float(v) for v in position], [float(v) for v in rotation])
        obs = self._observe()
        if not keep_agent_at_new_pose:
            core.place(core.scene, old_p, old_r)
        return obs

    def sample_navigable_point(self) -> List[float]:
        self._seed += 1
        return list(self._need().sample_navigable_point(self._seed))

    def is_navigable(self, point: Sequence[float]) -> bool:
        return self._need().is_navigable([float(v) for v in point])

    @property
    def previous_step_collided(self) -> bool:
        return self._need().previous_step_collided

    @property
    def up_vector(self) -> np.ndarray:
        return np.array([0.0, 1.0, 0.0])

    @property
    def forward_vector(self) -> np.ndarray:
        return np.array([0.0, 0.0, -1.0])

    def close(self, destroy: bool = True) -> None:
        self.core = None


def panorama_sensors(num_views: int = 12, rgb_px: int = 224, depth_px: int = 256, hfov: int = 90,
                     camera_height: float = 1.25, lidar: bool = True, pose: bool = True) -> Dict[str, dict]:
    """ETPNav's panorama as habitat ``sim_sensors``: ``rgb``/``depth`` ahead and
    ``rgb_{a}``/``depth_{a}`` at yaw ``a`` = 30, 60, ... degrees (counter-clockwise), plus
    clash's ``lidar`` and ``clash_pose``."""
    out: Dict[str, dict] = {}
    step = 360 // num_views
    for k in range(num_views):
        a = k * step
        suffix = "" if a == 0 else f"_{a}"
        orient = [0.0, math.radians(a), 0.0]
        out[f"rgb_sensor{suffix}"] = dict(type="HabitatSimRGBSensor", uuid=f"rgb{suffix}", width=rgb_px,
                                          height=rgb_px, hfov=int(hfov), position=[0.0, camera_height, 0.0], orientation=orient)
        out[f"depth_sensor{suffix}"] = dict(type="HabitatSimDepthSensor", uuid=f"depth{suffix}", width=depth_px,
                                            height=depth_px, hfov=int(hfov), min_depth=0.0, max_depth=10.0,
                                            normalize_depth=False, position=[0.0, camera_height, 0.0], orientation=orient)
    if lidar:
        out["lidar_sensor"] = dict(type="ClashLidarSensor", uuid="lidar")
    if pose:
        out["clash_pose_sensor"] = dict(type="ClashPoseSensor", uuid="clash_pose")
        out["clash_collision_sensor"] = dict(type="ClashCollisionSensor", uuid="collided")
    return out


def vln_config(data: Optional[os.PathLike] = None, split: str = "val_unseen", sensors: Optional[Dict[str, dict]] = None,
               max_episode_steps: int = 500, success_distance: float = 3.0):
    """habitat-lab's ``benchmark/nav/vln_r2r.yaml`` on clash: simulator ``Clash-v0``, the
    dataset (``R2RVLN-v1``) at ``data`` (the built-in default when ``None``), the cameras
    of :func:`panorama_sensors` unless ``sensors`` is given, the episodes in file order, and
    VLN-CE's 3 m success radius (the yaml leaves habitat's PointNav default, 0.2 m)."""
    from habitat.config import read_write

    d = Path(str(data)) if data is not None else Path(str(_clash.builtin_dir()))
    if not (d / split / f"{split}.json.gz").is_file():
        raise _clash.DatasetError(f"{d / split / (split + '.json.gz')} does not exist (generate it with `clash gen --out {d}`, or create clash.VlnEnv() once for the built-in one)")
    config = habitat.get_config("benchmark/nav/vln_r2r.yaml")
    with read_write(config):
        h = config.habitat
        h.simulator.type = "Clash-v0"
        # VLN-CE's success radius: vln_r2r.yaml leaves habitat's default, PointNav's 0.2 m.
        h.task.measurements.success.success_distance = success_distance
        # Episodes in file order, as `clash eval` runs them (habitat shuffles by default).
        h.environment.iterator_options.shuffle = False
        h.environment.iterator_options.group_by_scene = False
        h.environment.max_episode_steps = max_episode_steps
        h.dataset.split = split
        h.dataset.data_path = str(d / "{split}" / "{split}.json.gz")
        h.dataset.scenes_dir = str(d / "scenes")
        agent = h.simulator.agents.main_agent
        agent.sim_sensors.clear()
        for name, s in (sensors or panorama_sensors()).items():
            kind = _CONFIGS.get(s.get("type", ""))
            if kind is None:
                raise ValueError(f"sensor {name}: type {s.get('type')!r} is not one of {sorted(_CONFIGS)}")
            unknown = set(s) - set(kind.__dataclass_fields__)
            if unknown:
                raise ValueError(f"sensor {name}: unknown fields {sorted(unknown)}")
            agent.sim_sensors[name] = kind(**s)
    return config


class ClashBenchmark(habitat.Benchmark):
    """habitat-lab's ``Benchmark`` (its ``evaluate`` loop, unmodified) on a config object
    rather than a config file path."""

    def __init__(self, config: Any) -> None:
        self._eval_remote = False
        self._env = habitat.Env(config=config)


class ClashAgent(habitat.Agent):
    """clash's agent (``rsmp`` by default: waypoints, map, controller, planner) as a
    ``habitat.Agent``, one low-level action per :meth:`act`. ``config`` is the habitat config
    the environment runs (its cameras tell which observation is which view, and whether
    depth is normalised); it needs a full ring of level cameras (RGB and depth), a
    ``ClashLidarSensor`` and a ``ClashPoseSensor`` (``vln_config`` gives them)."""

    def __init__(self, config: Any, agent: str = "rsmp", **kwargs: Any) -> None:
        h = config.habitat if "habitat" in config else config
        sensors = h.simulator.agents.main_agent.sim_sensors
        self._rgb = self._ring(sensors, _RGB_TYPES)
        self._depth = self._ring(sensors, _DEPTH_TYPES)
        if self._rgb and self._depth and len(self._rgb) != len(self._depth):
            raise ValueError(f"{len(self._rgb)} RGB cameras and {len(self._depth)} depth cameras: clash's panorama needs the same ring of each")
        self._lidar = next((c.uuid for c in sensors.values() if c.type == "ClashLidarSensor"), None)
        self._pose = next((c.uuid for c in sensors.values() if c.type == "ClashPoseSensor"), None)
        self._collided = next((c.uuid for c in sensors.values() if c.type == "ClashCollisionSensor"), None)
        if self._pose is None:
            raise ValueError("ClashAgent needs a ClashPoseSensor in the agent's sim_sensors (vln_config adds one)")
        rgb_px = int(_sensor_cfg(sensors, self._rgb[0]).width) if self._rgb else 0
        depth_px = int(_sensor_cfg(sensors, self._depth[0]).width) if self._depth else 0
        self._core = _clash.Agent(agent, rgb_px=rgb_px, depth_px=depth_px, **kwargs)

    @staticmethod
    def _ring(sensors: Any, types: set) -> List[tuple]:
        """``(uuid, normalised depth range)`` of the cameras in clash's view order: view ``i``
        looks ``i · 360°/n`` clockwise of the heading."""
        cams = [c for c in sensors.values() if c.type in types]
        n = len(cams)
        if n == 0:
            return []
        by_view: Dict[int, Any] = {}
        for c in cams:
            clockwise = (-_yaw_deg(c)) % 360.0
            i = round(clockwise * n / 360.0) % n
            if abs(i * 360.0 / n - clockwise) > 1e-3 and abs(i * 360.0 / n - clockwise) < 359.999:
                raise ValueError(f"camera {c.uuid} at yaw {_yaw_deg(c)}° is not on a ring of {n} evenly spaced views")
            by_view[i] = c
        if len(by_view) != n:
            raise ValueError(f"the {n} cameras {[c.uuid for c in cams]} do not cover {n} distinct views")
        out = []
        for i in range(n):
            c = by_view[i]
            norm = (float(c.min_depth), float(c.max_depth)) if getattr(c, "normalize_depth", False) and c.type in _DEPTH_TYPES else None
            out.append((c.uuid, norm))
        return out

    def reset(self) -> None:
        self._core.reset()

    def act(self, observations: Dict[str, Any]) -> Dict[str, int]:
        o: Dict[str, Any] = {}
        if self._rgb:
            o["rgb"] = np.ascontiguousarray(np.stack([observations[u] for u, _ in self._rgb]), dtype=np.uint8)
        if self._depth:
            views = []
            for u, norm in self._depth:
                d = np.asarray(observations[u], dtype=np.float32)
                views.append(d * (norm[1] - norm[0]) + norm[0] if norm else d)
            o["depth"] = np.ascontiguousarray(np.stack(views), dtype=np.float32)
        if self._lidar:
            o["lidar"] = np.ascontiguousarray(observations[self._lidar], dtype=np.float32)
        pose = np.asarray(observations[self._pose], dtype=np.float64)
        o["position"] = np.ascontiguousarray(pose[:3])
        o["heading"] = float(pose[3])
        o["instruction"] = observations["instruction"]
        if self._collided:
            o["collided"] = bool(observations[self._collided])
        return {"action": self._core.act(o)}


def _sensor_cfg(sensors: Any, ring_entry: tuple) -> Any:
    uuid = ring_entry[0]
    return next(c for c in sensors.values() if c.uuid == uuid)
