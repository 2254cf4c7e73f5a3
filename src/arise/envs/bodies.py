"""The report's walking metrics (§1.3), read from each simulator's own state.

Per episode: centre-of-mass height above the floor (mean, min), forward distance and speed, the heading
deviation (angle between the body's displacement and the +x axis it should follow), whether it fell,
the reward components the env reports (the humanoid's five of §2.1.3), and for a body with a torso its tilt
from vertical (the angle between the torso's up axis and the world's, mean and max over the episode): a
walk folded at the waist scores as well as an upright one, so posture is measured beside the return.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

BULLET_REWARD_NAMES = ("alive", "progress", "electricity_cost", "joints_at_limit_cost", "feet_collision_cost")


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    com_height: float  # centre of mass above the floor
    torso_up: float | None = None  # the z component of the torso's up axis (cos of its tilt); None: no torso


class BodyProbe(Protocol):
    dt: float  # simulated seconds per env step
    component_names: tuple[str, ...]
    has_torso: bool  # whether poses carry torso_up

    def pose(self) -> Pose: ...

    def components(self, info: dict[str, Any]) -> tuple[float, ...]: ...


class MujocoProbe:
    """MuJoCo: the world body's subtree centre of mass is the whole robot's (the floor is massless)."""

    def __init__(self, env: gym.Env, component_names: tuple[str, ...]) -> None:
        import mujoco

        self.data = env.unwrapped.data
        self.dt = float(env.unwrapped.dt)
        self.component_names = component_names
        torso = mujoco.mj_name2id(env.unwrapped.model, mujoco.mjtObj.mjOBJ_BODY, "torso")
        self.torso, self.has_torso = torso, torso >= 0

    def pose(self) -> Pose:
        x, y, z = self.data.subtree_com[0]
        up = float(self.data.xmat[self.torso, 8]) if self.has_torso else None  # row-major: R[2, 2]
        return Pose(float(x), float(y), float(z), up)

    def components(self, info: dict[str, Any]) -> tuple[float, ...]:
        return tuple(float(info.get(f"reward_{name}", 0.0)) for name in self.component_names)


class BulletProbe:
    """PyBullet: mass-weighted mean of the base's and every link's centre of mass."""

    component_names = BULLET_REWARD_NAMES
    has_torso = True  # the humanoid's torso is its base (pybullet_envs' parts["torso"])

    @property
    def dt(self) -> float:
        return float(self.env.scene.dt)  # the scene exists from the first reset on

    def __init__(self, env: gym.Env) -> None:
        self.env = env.unwrapped
        self._masses: np.ndarray | None = None

    def _robot(self) -> tuple[Any, int, list[int]]:
        body = self.env.robot.robot_body
        client, robot = self.env._p, body.bodies[body.bodyIndex]
        return client, robot, list(range(client.getNumJoints(robot)))

    def pose(self) -> Pose:
        client, robot, links = self._robot()
        if self._masses is None:  # masses never change; the robot exists only after the first reset
            self._masses = np.array([client.getDynamicsInfo(robot, i)[0] for i in [-1, *links]])
        positions = [client.getBasePositionAndOrientation(robot)[0]]
        positions += [state[0] for state in client.getLinkStates(robot, links, computeForwardKinematics=1)]
        com = self._masses @ np.asarray(positions) / self._masses.sum()
        qx, qy, _, _ = client.getBasePositionAndOrientation(robot)[1]
        return Pose(float(com[0]), float(com[1]), float(com[2]), 1.0 - 2.0 * (qx * qx + qy * qy))

    def components(self, info: dict[str, Any]) -> tuple[float, ...]:
        return tuple(float(r) for r in self.env.rewards)


class Box2DWalkerProbe:
    """BipedalWalker: the hull's position; its height is measured above the terrain under it."""

    component_names: tuple[str, ...] = ()
    has_torso = False

    def __init__(self, env: gym.Env) -> None:
        self.env = env.unwrapped
        self.dt = 1.0 / 50  # the env's FPS

    def pose(self) -> Pose:
        x, y = self.env.hull.position
        ground = float(np.interp(x, self.env.terrain_x, self.env.terrain_y))
        return Pose(float(x), 0.0, float(y) - ground)

    def components(self, info: dict[str, Any]) -> tuple[float, ...]:
        return ()


MUJOCO_COMPONENTS = {
    "Humanoid": ("survive", "forward", "ctrl", "contact"),
    "Walker2d": ("survive", "forward", "ctrl"),
    "InvertedPendulum": (),
}


def make_probe(env: gym.Env) -> BodyProbe | None:
    """The probe for this env's body, or None for bodies without one (Pendulum). Decided from the
    env's class, since PyBullet and Box2D build their bodies only at the first reset."""
    unwrapped = env.unwrapped
    cls = type(unwrapped)
    if cls.__module__.startswith("pybullet_envs") and hasattr(unwrapped, "robot"):
        return BulletProbe(env)
    if hasattr(unwrapped, "data") and hasattr(unwrapped.data, "subtree_com"):
        prefix = next((k for k in MUJOCO_COMPONENTS if cls.__name__.startswith(k)), None)
        return MujocoProbe(env, MUJOCO_COMPONENTS[prefix] if prefix else ())
    if cls.__name__.startswith("BipedalWalker"):
        return Box2DWalkerProbe(env)
    return None


def component_names(probe: BodyProbe | None) -> tuple[str, ...]:
    """The reward components the body reports (none without a probe)."""
    return () if probe is None else probe.component_names


UPRIGHT = "upright"  # kept beside the env's components for a body with a torso: cos(tilt) - 1


def stored_component_names(probe: BodyProbe | None) -> tuple[str, ...]:
    """What the replay memory keeps of each step beside its reward, so that a resume may reweigh it: the env's
    reward components, and for a body with a torso its uprightness (upright_weight's term)."""
    return (*component_names(probe), UPRIGHT) if probe is not None and probe.has_torso else component_names(probe)


def metric_names(probe: BodyProbe | None) -> list[str]:
    if probe is None:
        return []
    return ["com_height_mean", "com_height_min", "distance", "speed", "heading_deviation_deg",
            *(TILT_METRICS if probe.has_torso else ()), *(f"reward_{name}" for name in probe.component_names)]


TILT_METRICS = ("torso_tilt_mean_deg", "torso_tilt_max_deg")


def tilt_deg(torso_up: float) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, torso_up))))


class EpisodeTracker:
    """Accumulates one episode's body metrics; `start` after every reset, `step` after every step."""

    def __init__(self, probe: BodyProbe | None) -> None:
        self.probe = probe
        self.start_pose: Pose | None = None

    def start(self) -> None:
        if self.probe is None:
            return
        self.start_pose = self.last_pose = self.probe.pose()
        self.steps, self.height_sum, self.height_min = 0, 0.0, math.inf
        self.tilt_sum, self.tilt_max = 0.0, 0.0
        self.component_sums = np.zeros(len(self.probe.component_names))

    def step(self, info: dict[str, Any]) -> tuple[float, ...]:
        """Returns the step's reward components (none for a body without a probe)."""
        if self.probe is None:
            return ()
        pose = self.last_pose = self.probe.pose()
        self.steps += 1
        self.height_sum += pose.com_height
        self.height_min = min(self.height_min, pose.com_height)
        if pose.torso_up is not None:
            tilt = tilt_deg(pose.torso_up)
            self.tilt_sum, self.tilt_max = self.tilt_sum + tilt, max(self.tilt_max, tilt)
        components = self.probe.components(info)
        self.component_sums += components
        return components

    def stored(self, components: tuple[float, ...]) -> tuple[float, ...]:
        """The step's components as the replay memory keeps them (stored_component_names), after step()."""
        if self.probe is None or not self.probe.has_torso:
            return components
        return (*components, self.last_pose.torso_up - 1.0)

    def finish(self) -> dict[str, float]:
        if self.probe is None or self.start_pose is None or self.steps == 0:
            return {}
        dx, dy = self.last_pose.x - self.start_pose.x, self.last_pose.y - self.start_pose.y
        # a magnitude: episodes veering left and right must not average to a straight walk
        heading = abs(math.degrees(math.atan2(dy, dx))) if math.hypot(dx, dy) > 1e-6 else 0.0
        metrics = {"com_height_mean": self.height_sum / self.steps, "com_height_min": self.height_min,
                   "distance": dx, "speed": dx / (self.steps * self.probe.dt), "heading_deviation_deg": heading}
        if self.probe.has_torso:
            metrics.update(torso_tilt_mean_deg=self.tilt_sum / self.steps, torso_tilt_max_deg=self.tilt_max)
        metrics.update({f"reward_{n}": float(v) for n, v in zip(self.probe.component_names, self.component_sums,
                                                                 strict=True)})
        return metrics
