"""The simulated dual-arm cell: two serial arms from URDF facing each other across a table.

Holds one PyBullet DIRECT client per `Cell` (create one cell per process). Offers forward
kinematics of the fingertip frame, top-down inverse kinematics verified by FK, and collision
queries of both arms, the table, and boxes held under the fingertips. Boxes resting on the table
are not part of the collision world: the oracle plans above them at `approach_height_m`.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass, field
from typing import Sequence

import numpy as np
import pybullet
import pybullet_data
import yaml

from dual_arm_sim.rules import SAFETY_DISTANCE_M

LEFT, RIGHT = 0, 1
ARM_PREFIXES = ("left_", "right_")
PYBULLET_DATA_SCHEME = "pybullet_data://"
DEFAULT_CONFIG_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                   "config", "cell.yaml")
_PARKED_Z_M = -50.0   # where unused held-box bodies wait, far outside every other AABB

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class ArmConfig:
    """One arm: its URDF, where it stands, its home, its fingertip frame and its limits.

    `tcp_offset_xyz` places the fingertip frame in `ee_link`'s frame (the URDF has no fingertip
    link). Limits left as None are read from the URDF; `acceleration_limits` must be given when
    the URDF has none (URDFs carry no acceleration limits).
    """

    name: str
    urdf: str
    base_xyz: Vec3
    base_yaw_rad: float
    joints: tuple[str, ...]
    home_q: tuple[float, ...]
    ee_link: str
    tcp_offset_xyz: Vec3 = (0.0, 0.0, 0.0)
    lower_limits: tuple[float, ...] | None = None
    upper_limits: tuple[float, ...] | None = None
    velocity_limits: tuple[float, ...] | None = None
    acceleration_limits: tuple[float, ...] | None = None
    ik_seeds: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True)
class TableConfig:
    """A box-shaped table; `top_z_m` is the height of its top surface."""

    centre_xy: tuple[float, float]
    size_xy: tuple[float, float]
    top_z_m: float
    thickness_m: float = 0.05


@dataclass(frozen=True)
class BoxRegion:
    """Axis-aligned rectangle on the table top where box centres are sampled."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float


@dataclass(frozen=True)
class CellConfig:
    """Everything that defines the cell; `config_hash` identifies it in scenario files."""

    arms: tuple[ArmConfig, ArmConfig]
    table: TableConfig
    box_region: BoxRegion
    box_size_m: Vec3 = (0.05, 0.05, 0.05)
    approach_height_m: float = 0.05
    safety_distance_m: float = SAFETY_DISTANCE_M
    collision_margin_m: float = 0.0
    ik_position_tol_m: float = 1e-3
    ik_orientation_tol_rad: float = math.radians(1.0)

    def config_hash(self) -> str:
        """Short stable hash of the configuration, so scenarios remember which cell they fit.

        URDFs enter by content, not by path, so the hash is the same wherever the files live.
        """
        data = asdict(self)
        for arm in data["arms"]:
            arm["urdf"] = _file_digest(arm["urdf"])
        text = json.dumps(data, sort_keys=True, default=list)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@functools.lru_cache(maxsize=64)
def _file_digest(urdf: str) -> str:
    path = _urdf_path(urdf)
    if not os.path.isfile(path):
        return urdf
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def _tuple_or_none(values) -> tuple[float, ...] | None:
    return None if values is None else tuple(float(v) for v in values)


def _arm_from_dict(d: dict) -> ArmConfig:
    known = {f for f in ArmConfig.__dataclass_fields__}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"cell config: arm {d.get('name', '?')!r} has unknown fields {sorted(unknown)}")
    return ArmConfig(
        name=str(d["name"]), urdf=str(d["urdf"]),
        base_xyz=tuple(float(v) for v in d["base_xyz"]), base_yaw_rad=float(d["base_yaw_rad"]),
        joints=tuple(str(j) for j in d["joints"]), home_q=tuple(float(v) for v in d["home_q"]),
        ee_link=str(d["ee_link"]),
        tcp_offset_xyz=tuple(float(v) for v in d.get("tcp_offset_xyz", (0.0, 0.0, 0.0))),
        lower_limits=_tuple_or_none(d.get("lower_limits")),
        upper_limits=_tuple_or_none(d.get("upper_limits")),
        velocity_limits=_tuple_or_none(d.get("velocity_limits")),
        acceleration_limits=_tuple_or_none(d.get("acceleration_limits")),
        ik_seeds=tuple(tuple(float(v) for v in s) for s in d.get("ik_seeds", ())),
    )


def cell_config_from_dict(d: dict) -> CellConfig:
    """Build a `CellConfig` from the YAML's mapping; unknown keys are an error, not ignored."""
    known = {f for f in CellConfig.__dataclass_fields__}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"cell config: unknown fields {sorted(unknown)}")
    arms = tuple(_arm_from_dict(a) for a in d["arms"])
    if len(arms) != 2:
        raise ValueError(f"cell config: expected 2 arms (left, right), got {len(arms)}")
    t = d["table"]
    r = d["box_region"]
    for name, given, allowed in (("table", t, TableConfig.__dataclass_fields__),
                                 ("box_region", r, BoxRegion.__dataclass_fields__)):
        unknown = set(given) - set(allowed)
        if unknown:
            raise ValueError(f"cell config: {name} has unknown fields {sorted(unknown)}")
    extra = {k: d[k] for k in ("approach_height_m", "safety_distance_m", "collision_margin_m",
                               "ik_position_tol_m", "ik_orientation_tol_rad") if k in d}
    return CellConfig(
        arms=arms,
        table=TableConfig(centre_xy=tuple(t["centre_xy"]), size_xy=tuple(t["size_xy"]),
                          top_z_m=float(t["top_z_m"]), thickness_m=float(t.get("thickness_m", 0.05))),
        box_region=BoxRegion(**{k: float(v) for k, v in r.items()}),
        box_size_m=tuple(float(v) for v in d.get("box_size_m", (0.05, 0.05, 0.05))),
        **{k: float(v) for k, v in extra.items()},
    )


def load_cell_config(path: str | None = None) -> CellConfig:
    """Read a cell YAML (default: the package's `config/cell.yaml`)."""
    path = path or DEFAULT_CONFIG_PATH
    with open(path, encoding="utf-8") as f:
        data = yaml.safe_load(f)
    config = cell_config_from_dict(data)
    base_dir = os.path.dirname(os.path.abspath(path))
    return dataclasses.replace(config, arms=tuple(_resolve_urdf(a, base_dir) for a in config.arms))


def _resolve_urdf(arm: ArmConfig, base_dir: str) -> ArmConfig:
    """Keep `pybullet_data://` and absolute URDF paths; make relative ones relative to the YAML."""
    if arm.urdf.startswith(PYBULLET_DATA_SCHEME) or os.path.isabs(arm.urdf):
        return arm
    return dataclasses.replace(arm, urdf=os.path.join(base_dir, arm.urdf))


def _urdf_path(urdf: str) -> str:
    if urdf.startswith(PYBULLET_DATA_SCHEME):
        return os.path.join(pybullet_data.getDataPath(), urdf[len(PYBULLET_DATA_SCHEME):])
    return urdf


def top_down_quat(yaw_rad: float) -> np.ndarray:
    """Orientation xyzw of a frame whose z axis points down and whose x axis has heading `yaw_rad`."""
    half = 0.5 * yaw_rad
    # Rz(yaw) * Rx(pi) as a quaternion: (cos(y/2) i + sin(y/2) j) -> xyzw
    return np.array([math.cos(half), math.sin(half), 0.0, 0.0])


def quat_angle_rad(qa: Sequence[float], qb: Sequence[float]) -> float:
    """Rotation angle between two unit quaternions xyzw."""
    dot = abs(float(np.dot(qa, qb)))
    return 2.0 * math.acos(min(1.0, dot))


def _quat_rotate(q: Sequence[float], v: Sequence[float]) -> np.ndarray:
    """Rotate vector v by unit quaternion q (xyzw); plain floats, it runs in the inner loop."""
    x, y, z, w = q
    vx, vy, vz = float(v[0]), float(v[1]), float(v[2])
    # t = 2 * (u x v); v' = v + w t + u x t
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return np.array([vx + w * tx + (y * tz - z * ty),
                     vy + w * ty + (z * tx - x * tz),
                     vz + w * tz + (x * ty - y * tx)])


@dataclass
class _ArmModel:
    """PyBullet handles of one arm."""

    body: int
    joint_indices: list[int]
    ee_index: int
    movable_indices: list[int]         # every non-fixed joint, the order PyBullet's IK uses
    arm_in_movable: list[int]          # positions of `joint_indices` inside `movable_indices`
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    tcp_offset: np.ndarray
    home: np.ndarray
    ik_seeds: list[np.ndarray] = field(default_factory=list)
    reach_m: float | None = None


class Cell:
    """Two arms, a table and held boxes in one PyBullet DIRECT world; see the module docstring."""

    def __init__(self, config: CellConfig | None = None) -> None:
        self.config: CellConfig = config or load_cell_config()
        self._client = pybullet.connect(pybullet.DIRECT)
        self._arms: list[_ArmModel] = [self._load_arm(a) for a in self.config.arms]
        self.n_joints: int = len(self._arms[0].joint_indices)
        if len(self._arms[1].joint_indices) != self.n_joints:
            raise ValueError("cell config: both arms must have the same number of joints")
        self._table = self._create_table()
        self._box_bodies: dict[tuple[int, Vec3], int] = {}
        self._active_box: list[int | None] = [None, None]
        self._setup_collision_filters()
        self.all_joint_names: list[str] = self.joint_names(LEFT) + self.joint_names(RIGHT)
        self.lower_limits = np.concatenate([a.lower for a in self._arms])
        self.upper_limits = np.concatenate([a.upper for a in self._arms])
        self.velocity_limits = np.concatenate([a.velocity for a in self._arms])
        self.acceleration_limits = np.concatenate([self._acceleration(a) for a in self.config.arms])
        self._arm_q: list[list[float] | None] = [None, None]   # what each arm is set to
        self._box_stale = [True, True]    # the arm moved since its held box was placed
        for arm in (LEFT, RIGHT):
            self._check_home(arm)

    def __reduce__(self):
        """A cell pickles as its config: unpickling connects a new PyBullet world with the same
        arms and table. The world itself (a client id of this process) cannot travel, and a cost
        model saved with its cell (a training pool with lazy tables) must still check collisions
        when it is loaded again."""
        return (Cell, (self.config,))

    def __setstate__(self, state: dict) -> None:
        """A cell pickled as its attributes (before ``__reduce__`` existed) reconnects the same way."""
        self.__init__(state["config"])

    # ------------------------------------------------------------------ construction
    def _load_arm(self, cfg: ArmConfig) -> _ArmModel:
        c = self._client
        quat = pybullet.getQuaternionFromEuler([0.0, 0.0, cfg.base_yaw_rad])
        body = pybullet.loadURDF(_urdf_path(cfg.urdf), cfg.base_xyz, quat, useFixedBase=True,
                                 flags=pybullet.URDF_USE_SELF_COLLISION
                                 | pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS,
                                 physicsClientId=c)
        names = {}
        movable = []
        for i in range(pybullet.getNumJoints(body, physicsClientId=c)):
            info = pybullet.getJointInfo(body, i, physicsClientId=c)
            names[info[1].decode()] = info
            names["link:" + info[12].decode()] = info
            if info[2] != pybullet.JOINT_FIXED:
                movable.append(i)
        missing = [j for j in cfg.joints if j not in names]
        if missing:
            raise ValueError(f"cell config: arm {cfg.name!r}: joints {missing} not in {cfg.urdf}")
        if "link:" + cfg.ee_link not in names:
            raise ValueError(f"cell config: arm {cfg.name!r}: ee_link {cfg.ee_link!r} not in {cfg.urdf}")
        infos = [names[j] for j in cfg.joints]
        idx = [int(i[0]) for i in infos]
        lower = np.array(cfg.lower_limits or [i[8] for i in infos], dtype=float)
        upper = np.array(cfg.upper_limits or [i[9] for i in infos], dtype=float)
        vel = np.array(cfg.velocity_limits or [i[11] for i in infos], dtype=float)
        if np.any(vel <= 0):
            raise ValueError(f"cell config: arm {cfg.name!r}: velocity limits must be > 0 "
                             f"(URDF gives {vel.tolist()}); set velocity_limits in the YAML")
        for n in (len(lower), len(upper), len(vel), len(cfg.home_q)):
            if n != len(idx):
                raise ValueError(f"cell config: arm {cfg.name!r}: limit/home lengths must equal "
                                 f"the {len(idx)} joints")
        seeds = [np.asarray(cfg.home_q, dtype=float)] + [np.asarray(s, dtype=float) for s in cfg.ik_seeds]
        return _ArmModel(body=body, joint_indices=idx, ee_index=int(names["link:" + cfg.ee_link][0]),
                         movable_indices=movable, arm_in_movable=[movable.index(i) for i in idx],
                         lower=lower, upper=upper, velocity=vel,
                         tcp_offset=np.asarray(cfg.tcp_offset_xyz, dtype=float),
                         home=np.asarray(cfg.home_q, dtype=float), ik_seeds=seeds)

    def _acceleration(self, cfg: ArmConfig) -> np.ndarray:
        if cfg.acceleration_limits is None:
            raise ValueError(f"cell config: arm {cfg.name!r}: URDFs carry no acceleration limits; "
                             "set acceleration_limits in the cell YAML")
        acc = np.asarray(cfg.acceleration_limits, dtype=float)
        if acc.shape != (self.n_joints,) or np.any(acc <= 0):
            raise ValueError(f"cell config: arm {cfg.name!r}: acceleration_limits must be "
                             f"{self.n_joints} positive values")
        return acc

    def _create_table(self) -> int:
        t = self.config.table
        half = [0.5 * t.size_xy[0], 0.5 * t.size_xy[1], 0.5 * t.thickness_m]
        shape = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half,
                                              physicsClientId=self._client)
        centre = [t.centre_xy[0], t.centre_xy[1], t.top_z_m - 0.5 * t.thickness_m]
        return pybullet.createMultiBody(0.0, shape, -1, centre, physicsClientId=self._client)

    def _setup_collision_filters(self) -> None:
        """Disable the pairs that touch by construction; keep every pair that can really collide.

        The bases stand on the table; inside an arm, links of the wrist and gripper touch each
        other (the gripper's closed linkage), so self-collision is kept only between the wrist
        group and the links at least two joints away (upper arm, shoulder, base).
        """
        c = self._client
        for arm in self._arms:
            n_links = pybullet.getNumJoints(arm.body, physicsClientId=c)
            for link in range(-1, arm.joint_indices[0]):   # the base and what is fixed to it
                pybullet.setCollisionFilterPair(arm.body, self._table, link, -1, 0, physicsClientId=c)
            # links are numbered like the joints that carry them; -1 is the base
            shoulder_end = arm.joint_indices[min(2, len(arm.joint_indices) - 1)]
            wrist_start = arm.joint_indices[-2]
            links = list(range(-1, n_links))
            for a in links:
                for b in links:
                    if a >= b:
                        continue
                    if not (a < shoulder_end and b >= wrist_start):
                        pybullet.setCollisionFilterPair(arm.body, arm.body, a, b, 0, physicsClientId=c)

    def _box_body(self, arm: int, size: Vec3) -> int:
        """A held-box body for (arm, size), made once and reused; parked far away when unused."""
        key = (arm, tuple(float(s) for s in size))
        body = self._box_bodies.get(key)
        if body is None:
            c = self._client
            shape = pybullet.createCollisionShape(pybullet.GEOM_BOX,
                                                  halfExtents=[0.5 * s for s in key[1]],
                                                  physicsClientId=c)
            # mass > 0: Bullet never tests two static bodies against each other (box vs table)
            body = pybullet.createMultiBody(1.0, shape, -1, self._parking(arm), physicsClientId=c)
            model = self._arms[arm]
            # the box hangs under the fingertip: it touches its own gripper and flange by design
            for link in range(model.ee_index, pybullet.getNumJoints(model.body, physicsClientId=c)):
                pybullet.setCollisionFilterPair(body, model.body, -1, link, 0, physicsClientId=c)
            for (other_arm, _), other in self._box_bodies.items():
                if other_arm == arm:   # parked together; only one is ever held
                    pybullet.setCollisionFilterPair(body, other, -1, -1, 0, physicsClientId=c)
            self._box_bodies[key] = body
        return body

    @staticmethod
    def _parking(arm: int) -> list[float]:
        """Where an arm's unused held-box bodies wait: far below, apart from the other arm's."""
        return [0.0, 0.0, _PARKED_Z_M * (1 + arm)]

    def _check_home(self, arm: int) -> None:
        m = self._arms[arm]
        if np.any(m.home < m.lower) or np.any(m.home > m.upper):
            raise ValueError(f"cell config: arm {self.config.arms[arm].name!r}: home_q outside the "
                             "joint limits")

    # ------------------------------------------------------------------ basic queries
    def joint_names(self, arm: int) -> list[str]:
        """Joint names of one arm, prefixed 'left_' / 'right_' as on the ROS interfaces."""
        return [ARM_PREFIXES[arm] + j for j in self.config.arms[arm].joints]

    def home(self, arm: int) -> np.ndarray:
        """Home configuration of one arm [n_joints]."""
        return self._arms[arm].home.copy()

    def home_q(self) -> np.ndarray:
        """Home configurations of both arms [2*n_joints]."""
        return np.concatenate([self._arms[LEFT].home, self._arms[RIGHT].home])

    def within_limits(self, arm: int, q_arm) -> bool:
        """True when an arm configuration lies inside its joint limits."""
        m = self._arms[arm]
        q_arm = np.asarray(q_arm, dtype=float)
        return bool(np.all(q_arm >= m.lower - 1e-9) and np.all(q_arm <= m.upper + 1e-9))

    def _set_arm(self, arm: int, q_arm) -> bool:
        """Put one arm at q_arm; returns False (and does nothing) when it is already there."""
        values = q_arm.tolist() if isinstance(q_arm, np.ndarray) else [float(v) for v in q_arm]
        if values == self._arm_q[arm]:
            return False
        m = self._arms[arm]
        pybullet.resetJointStatesMultiDof(m.body, m.joint_indices, [[v] for v in values],
                                          physicsClientId=self._client)
        self._arm_q[arm] = values
        self._box_stale[arm] = True
        return True

    def _set_q(self, q: np.ndarray) -> None:
        n = self.n_joints
        self._set_arm(LEFT, q[:n])
        self._set_arm(RIGHT, q[n:])

    def _ee_pose_current(self, arm: int) -> tuple[np.ndarray, np.ndarray]:
        m = self._arms[arm]
        state = pybullet.getLinkState(m.body, m.ee_index, computeForwardKinematics=True,
                                      physicsClientId=self._client)
        pos = np.asarray(state[4]) + _quat_rotate(state[5], m.tcp_offset)
        return pos, np.asarray(state[5])

    def fk(self, arm: int, q) -> tuple[np.ndarray, np.ndarray]:
        """Fingertip position [3] (m, world frame) and orientation quaternion xyzw [4]."""
        q_arm = np.asarray(q, dtype=float)
        if q_arm.shape != (self.n_joints,):
            raise ValueError(f"fk: expected {self.n_joints} joint values for one arm, got {q_arm.shape}")
        self._set_arm(arm, q_arm)
        return self._ee_pose_current(arm)

    def link_chain(self, arm: int, q) -> np.ndarray:
        """[k, 3] world positions along one arm at q (m): its base, each arm joint's link frame,
        the end-effector link and the fingertip; what an RViz stick model of the arm is drawn from."""
        q_arm = np.asarray(q, dtype=float)
        if q_arm.shape != (self.n_joints,):
            raise ValueError(f"link_chain: expected {self.n_joints} joint values, got {q_arm.shape}")
        self._set_arm(arm, q_arm)
        m, c = self._arms[arm], self._client
        points = [np.asarray(pybullet.getBasePositionAndOrientation(m.body, physicsClientId=c)[0])]
        for link in m.joint_indices + ([m.ee_index] if m.ee_index not in m.joint_indices else []):
            points.append(np.asarray(pybullet.getLinkState(m.body, link, computeForwardKinematics=True,
                                                           physicsClientId=c)[4]))
        points.append(self._ee_pose_current(arm)[0])
        return np.array(points)

    # ------------------------------------------------------------------ inverse kinematics
    def ik_top_down(self, arm: int, position, yaw_rad: float) -> np.ndarray | None:
        """Arm configuration putting the fingertip at `position`, pointing down, heading `yaw_rad`.

        Tries each IK seed (home first) and accepts a solution only when FK confirms it within
        the position/orientation tolerances and the joint limits. Among accepted solutions the one
        closest to home wins, so every grasp of an arm lies on the same elbow branch. Returns None
        when no seed converges. Yaw is taken as given: symmetry is the caller's business
        (see `ik_top_down_symmetric`).
        """
        target = np.asarray(position, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)) or not math.isfinite(yaw_rad):
            raise ValueError(f"ik_top_down: position must be 3 finite values, got {position!r}")
        m = self._arms[arm]
        quat = top_down_quat(yaw_rad)
        flange_target = target - _quat_rotate(quat, m.tcp_offset)
        best, best_dist = None, math.inf
        for seed in m.ik_seeds:
            q = self._ik_from_seed(arm, seed, flange_target, quat)
            if q is None:
                continue
            q = self._wrap_into_limits(arm, q)
            if q is None or not self._fk_confirms(arm, q, target, quat):
                continue
            dist = float(np.linalg.norm(q - m.home))
            if dist < best_dist:
                best, best_dist = q, dist
        return best

    def ik_top_down_symmetric(self, arm: int, position, yaw_rad: float,
                              symmetry_rad: float = 0.5 * math.pi) -> np.ndarray | None:
        """`ik_top_down` over yaw + k*symmetry_rad; returns the solution closest to home.

        When the last joint turns the fingertip about its own (vertical) axis, as on the xArm6,
        the other yaws are the first solution with the last joint turned by k*symmetry_rad: each
        such candidate is confirmed by FK like any IK solution, and a full IK per yaw runs only
        for the yaws that shortcut does not give.
        """
        n_yaws = max(1, int(round(2.0 * math.pi / symmetry_rad)))
        yaws = [yaw_rad + k * symmetry_rad for k in range(n_yaws)]
        target = np.asarray(position, dtype=float)
        found: dict[int, np.ndarray] = {}
        for k, yaw in enumerate(yaws):
            if k in found:
                continue
            q = self.ik_top_down(arm, target, yaw)
            if q is None:
                continue
            found[k] = q
            for other, other_yaw in enumerate(yaws):
                if other not in found:
                    turned = self._turn_last_joint(arm, q, other_yaw - yaw, target, other_yaw)
                    if turned is not None:
                        found[other] = turned
        home = self._arms[arm].home
        return min(found.values(), key=lambda q: float(np.linalg.norm(q - home)), default=None)

    def _turn_last_joint(self, arm: int, q: np.ndarray, delta_rad: float, target: np.ndarray,
                         yaw_rad: float) -> np.ndarray | None:
        """q with the last joint turned by -/+delta_rad (wrapped toward home), if FK confirms it.

        Both signs are tried: with the joint axis pointing down the fingertip's yaw turns by
        -delta, with it pointing up by +delta.
        """
        quat = top_down_quat(yaw_rad)
        for sign in (-1.0, 1.0):
            out = q.copy()
            out[-1] += sign * delta_rad
            out = self._wrap_into_limits(arm, out)
            if out is not None and self._fk_confirms(arm, out, target, quat):
                return out
        return None

    def max_reach_m(self, arm: int) -> float:
        """Upper bound of the fingertip's distance from the first joint's link frame (m).

        The distances between consecutive link frames are fixed, so their sum plus the fingertip
        offset bounds the reach: a cheap test that rejects far targets before any IK runs.
        """
        m = self._arms[arm]
        if m.reach_m is None:
            c = self._client
            points = []
            for j in m.joint_indices + ([m.ee_index] if m.ee_index not in m.joint_indices else []):
                points.append(np.asarray(pybullet.getLinkState(
                    m.body, j, computeForwardKinematics=True, physicsClientId=c)[4]))
            m.reach_m = float(np.linalg.norm(m.tcp_offset)) + float(
                sum(np.linalg.norm(b - a) for a, b in zip(points[:-1], points[1:])))
        return m.reach_m

    def _shoulder_position(self, arm: int) -> np.ndarray:
        m = self._arms[arm]
        state = pybullet.getLinkState(m.body, m.joint_indices[0], computeForwardKinematics=True,
                                      physicsClientId=self._client)
        return np.asarray(state[4])

    def approach_q(self, arm: int, box_xyz, box_yaw_rad: float, box_size_m: Vec3,
                   holding: bool) -> tuple[np.ndarray | None, str]:
        """Pre-grasp (holding=False) or pre-place (holding=True) configuration above a box pose.

        The fingertip goes `approach_height_m` above the box top, pointing down, yaw = box yaw
        modulo the box's symmetry (pi/2 for a square top, else pi). Returns (q, '') or
        (None, reason) with reason 'unreachable' (beyond the arm's reach bound), 'ik_failed' (no
        verified IK solution) or 'goal_in_collision' (the arm, or its box, hits table or itself).
        """
        xyz = np.asarray(box_xyz, dtype=float)
        target = xyz + np.array([0.0, 0.0, 0.5 * float(box_size_m[2]) + self.config.approach_height_m])
        if np.linalg.norm(target - self._shoulder_position(arm)) > self.max_reach_m(arm):
            return None, "unreachable"
        square = abs(float(box_size_m[0]) - float(box_size_m[1])) < 1e-9
        q = self.ik_top_down_symmetric(arm, target, box_yaw_rad, 0.5 * math.pi if square else math.pi)
        if q is None:
            return None, "ik_failed"
        if self.arm_in_collision(arm, q, tuple(box_size_m) if holding else None):
            return None, "goal_in_collision"
        return q, ""

    def _ik_from_seed(self, arm: int, seed: np.ndarray, flange_target: np.ndarray,
                      quat: np.ndarray, rounds: int = 4) -> np.ndarray | None:
        """Damped-least-squares IK started at `seed`, restarted from its own result a few times.

        PyBullet's solver starts from the body's current joint state, so the seed selects the
        branch; its null-space variant stops millimetres short, so the plain one is used.
        """
        m = self._arms[arm]
        c = self._client
        q = np.asarray(seed, dtype=float)
        target, orn = flange_target.tolist(), quat.tolist()
        for _ in range(rounds):
            self._set_arm(arm, q)
            sol = pybullet.calculateInverseKinematics(m.body, m.ee_index, target, orn,
                                                      maxNumIterations=100, residualThreshold=1e-9,
                                                      physicsClientId=c)
            q = np.array([sol[p] for p in m.arm_in_movable], dtype=float)
            if not np.all(np.isfinite(q)):
                return None
            self._set_arm(arm, q)
            state = pybullet.getLinkState(m.body, m.ee_index, computeForwardKinematics=True,
                                          physicsClientId=c)
            if np.linalg.norm(np.asarray(state[4]) - flange_target) < 1e-5 \
                    and quat_angle_rad(state[5], quat) < 1e-4:
                break
        return q

    def _wrap_into_limits(self, arm: int, q: np.ndarray) -> np.ndarray | None:
        """Shift each joint by a multiple of 2*pi to the value within limits closest to home."""
        m = self._arms[arm]
        out = q.copy()
        for k in range(len(out)):
            cands = [out[k] + s * 2.0 * math.pi for s in (-2, -1, 0, 1, 2)]
            cands = [v for v in cands if m.lower[k] - 1e-9 <= v <= m.upper[k] + 1e-9]
            if not cands:
                return None
            out[k] = min(cands, key=lambda v: abs(v - m.home[k]))
        return out

    def _fk_confirms(self, arm: int, q: np.ndarray, target: np.ndarray, quat: np.ndarray) -> bool:
        pos, orn = self.fk(arm, q)
        return (float(np.linalg.norm(pos - target)) <= self.config.ik_position_tol_m
                and quat_angle_rad(orn, quat) <= self.config.ik_orientation_tol_rad)

    # ------------------------------------------------------------------ collisions
    def _place_held(self, held: Sequence[Vec3 | None]) -> None:
        """Hang each held box under its fingertip; park the boxes no longer held."""
        c = self._client
        for arm in (LEFT, RIGHT):
            size = held[arm]
            body = None if size is None else self._box_body(arm, size)
            prev = self._active_box[arm]
            if prev == body and not self._box_stale[arm]:
                continue
            self._box_stale[arm] = False
            if prev is not None and prev != body:
                pybullet.resetBasePositionAndOrientation(prev, self._parking(arm), [0, 0, 0, 1],
                                                         physicsClientId=c)
            self._active_box[arm] = body
            if body is not None:
                m = self._arms[arm]
                state = pybullet.getLinkState(m.body, m.ee_index, computeForwardKinematics=True,
                                              physicsClientId=c)
                offset = (m.tcp_offset[0], m.tcp_offset[1], m.tcp_offset[2] + 0.5 * float(size[2]))
                centre, _ = pybullet.multiplyTransforms(state[4], state[5], offset, (0, 0, 0, 1))
                pybullet.resetBasePositionAndOrientation(body, centre, state[5], physicsClientId=c)

    def in_collision(self, q: np.ndarray, held=(None, None)) -> bool:
        """True when the two-arm configuration q [2*n_joints] collides.

        Checked: arm-arm, arm-table, wrist-vs-shoulder self-collision, and each held box (size
        (x, y, z) or None, hanging under its fingertip) against the other arm, the other box and
        the table. Penetration deeper than -collision_margin_m counts (margin 0: touching is free).
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (2 * self.n_joints,):
            raise ValueError(f"in_collision: expected q of {2 * self.n_joints} values, got {q.shape}")
        return self.check_collision(q, held)

    def check_collision(self, q: np.ndarray, held=(None, None)) -> bool:
        """`in_collision` without input validation, for the planners' inner loops.

        q must be a float ndarray [2*n_joints]; held a pair of size tuples or None.
        """
        self._set_q(q)
        if held[0] is not None or held[1] is not None or self._active_box != [None, None]:
            self._place_held(held)
        c = self._client
        pybullet.performCollisionDetection(physicsClientId=c)
        limit = self.config.collision_margin_m
        for contact in pybullet.getContactPoints(physicsClientId=c):
            if contact[8] < limit:
                return True
        return False

    def arm_in_collision(self, arm: int, q_arm, held: Vec3 | None = None) -> bool:
        """True when one arm alone (the other ignored) hits the table or itself, or its box does."""
        m_other = self._arms[1 - arm].body
        q_arm = np.asarray(q_arm, dtype=float)
        self._set_arm(arm, q_arm)
        pair = [None, None]
        pair[arm] = held
        self._place_held(pair)
        c = self._client
        pybullet.performCollisionDetection(physicsClientId=c)
        limit = self.config.collision_margin_m
        for contact in pybullet.getContactPoints(physicsClientId=c):
            if contact[8] < limit and contact[1] != m_other and contact[2] != m_other:
                return True
        return False

    def colliding_pairs(self, q: np.ndarray, held=(None, None)) -> list[tuple[str, str]]:
        """Names of the colliding (body/link, body/link) pairs at q; for tests and diagnostics."""
        if not self.in_collision(q, held):
            return []
        names = {a.body: ARM_PREFIXES[i] for i, a in enumerate(self._arms)}
        names[self._table] = "table"
        for (arm, _), body in self._box_bodies.items():
            names[body] = ARM_PREFIXES[arm] + "box"
        out = []
        for contact in pybullet.getContactPoints(physicsClientId=self._client):
            if contact[8] < self.config.collision_margin_m:
                out.append((f"{names.get(contact[1], '?')}{contact[3]}",
                            f"{names.get(contact[2], '?')}{contact[4]}"))
        return out

    def close(self) -> None:
        """Disconnect the physics client (also done when the process ends)."""
        if self._client >= 0 and pybullet.isConnected(self._client):
            pybullet.disconnect(self._client)
        self._client = -1
