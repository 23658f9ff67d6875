"""Rearrangement instances: n boxes, each with a pick pose and a place pose on the table.

Sampling is deterministic by seed. The 2n footprints (rotated rectangles in the table plane) are
pairwise non-overlapping, and every task is reachable by at least one arm: that arm has verified
top-down IK solutions for both its pre-grasp and its pre-place configuration. Scenarios are saved
as versioned JSON; loading validates the structure and the geometry and rejects bad input with
one message that names the offending task.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from dual_arm_sim.cell import LEFT, RIGHT, Cell

SCHEMA_VERSION = 1
FOOTPRINT_CLEARANCE_M = 0.005    # gap kept between sampled footprints, for the gripper's fingers
_MAX_TRIES_PER_POSE = 2000
_Z_TOLERANCE_M = 1e-3


@dataclass(frozen=True)
class BoxPose:
    """Pose of a box centre: position (m) and yaw about the vertical (rad); the box sits flat."""

    x: float
    y: float
    z: float
    yaw_rad: float

    def xyz(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z])


@dataclass(frozen=True)
class Task:
    """Move box `id` of size `size_m` (x, y, z in its own frame) from `pick` to `place`."""

    id: int
    pick: BoxPose
    place: BoxPose
    size_m: tuple[float, float, float]


@dataclass(frozen=True)
class Scenario:
    """An instance: tasks in index order, the seed that made it (None: hand-made), the cell hash."""

    tasks: tuple[Task, ...]
    seed: int | None
    cell_hash: str

    @property
    def n(self) -> int:
        return len(self.tasks)


class ScenarioError(ValueError):
    """A scenario is malformed or does not fit the cell; the message names the offending task."""


# ---------------------------------------------------------------------- geometry
def footprint_corners(pose: BoxPose, size_m) -> np.ndarray:
    """Corners [4, 2] of a box's footprint in the table plane."""
    hx, hy = 0.5 * float(size_m[0]), 0.5 * float(size_m[1])
    c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    return local @ np.array([[c, s], [-s, c]]) + np.array([pose.x, pose.y])


def footprints_overlap(a: BoxPose, size_a, b: BoxPose, size_b, clearance_m: float = 0.0) -> bool:
    """Separating-axis test of two rotated rectangles, each grown by clearance_m / 2 per side."""
    ca, cb = footprint_corners(a, size_a), footprint_corners(b, size_b)
    for yaw in (a.yaw_rad, b.yaw_rad):
        for axis in (np.array([math.cos(yaw), math.sin(yaw)]),
                     np.array([-math.sin(yaw), math.cos(yaw)])):
            pa, pb = ca @ axis, cb @ axis
            if pa.max() + clearance_m <= pb.min() or pb.max() + clearance_m <= pa.min():
                return False
    return True


def _pose_name(index: int, task: Task, which: str) -> str:
    return f"task {index} (id {task.id}) {which}"


# ---------------------------------------------------------------------- reachability
def arms_reaching(cell: Cell, task: Task) -> list[int]:
    """Arms with verified pre-grasp and pre-place configurations for the task."""
    arms = []
    for arm in (LEFT, RIGHT):
        q_pick, _ = cell.approach_q(arm, task.pick.xyz(), task.pick.yaw_rad, task.size_m, False)
        if q_pick is None:
            continue
        q_place, _ = cell.approach_q(arm, task.place.xyz(), task.place.yaw_rad, task.size_m, True)
        if q_place is not None:
            arms.append(arm)
    return arms


# ---------------------------------------------------------------------- sampling
def _sample_pose(cell: Cell, rng: np.random.Generator, size_m, placed: list[BoxPose]) -> BoxPose:
    r = cell.config.box_region
    z = cell.config.table.top_z_m + 0.5 * float(size_m[2])
    for _ in range(_MAX_TRIES_PER_POSE):
        pose = BoxPose(float(rng.uniform(r.x_min, r.x_max)), float(rng.uniform(r.y_min, r.y_max)),
                       z, float(rng.uniform(-math.pi, math.pi)))
        if not any(footprints_overlap(pose, size_m, p, size_m, FOOTPRINT_CLEARANCE_M) for p in placed):
            return pose
    raise _RegionFull(f"could not place box {len(placed)} without overlap in the box region after "
                        f"{_MAX_TRIES_PER_POSE} tries: too many boxes for the region")


GRID_YAW_JITTER_RAD = math.radians(7.0)   # dense layout: yaw within this of a multiple of 90 deg
GRID_POSITION_JITTER_M = 0.0025           # dense layout: centre within this of its grid cell's centre


def _grid_poses(cell: Cell, rng: np.random.Generator, size_m) -> list[BoxPose]:
    """Every cell of a jittered grid over the box region, in random order: the dense layout.

    Random sequential sampling jams near half coverage, so a crowded table (n = 60 on the default
    region: 120 footprints) needs a lattice. The pitch leaves the clearance between neighbours for
    any yaw within GRID_YAW_JITTER_RAD of the axes and any centre within GRID_POSITION_JITTER_M of
    its cell's centre."""
    r = cell.config.box_region
    sx, sy = float(size_m[0]), float(size_m[1])
    c, s = math.cos(GRID_YAW_JITTER_RAD), math.sin(GRID_YAW_JITTER_RAD)
    extent = max(sx * c + sy * s, sx * s + sy * c)  # widest axis-aligned extent over the yaw range
    pitch = extent + FOOTPRINT_CLEARANCE_M + 2.0 * GRID_POSITION_JITTER_M
    nx, ny = int((r.x_max - r.x_min) // pitch), int((r.y_max - r.y_min) // pitch)
    x0 = r.x_min + 0.5 * (r.x_max - r.x_min - nx * pitch) + 0.5 * pitch
    y0 = r.y_min + 0.5 * (r.y_max - r.y_min - ny * pitch) + 0.5 * pitch
    z = cell.config.table.top_z_m + 0.5 * float(size_m[2])
    poses = []
    for k in rng.permutation(nx * ny):
        jx, jy = rng.uniform(-GRID_POSITION_JITTER_M, GRID_POSITION_JITTER_M, 2)
        yaw = int(rng.integers(4)) * 0.5 * math.pi + float(rng.uniform(-GRID_YAW_JITTER_RAD, GRID_YAW_JITTER_RAD))
        yaw = math.remainder(yaw, 2.0 * math.pi)
        poses.append(BoxPose(float(x0 + (k // ny) * pitch + jx), float(y0 + (k % ny) * pitch + jy), z, yaw))
    return poses


def _dense_tasks(cell: Cell, n: int, seed: int, size) -> list[Task]:
    """n tasks on the dense layout (pick and place in consecutive grid cells), deterministic by seed."""
    poses = _grid_poses(cell, np.random.default_rng([seed, 1]), size)
    tasks: list[Task] = []
    for k in range(0, len(poses) - 1, 2):
        task = Task(id=len(tasks), pick=poses[k], place=poses[k + 1], size_m=size)
        if arms_reaching(cell, task):
            tasks.append(task)
            if len(tasks) == n:
                return tasks
    raise ScenarioError(f"could not place {n} tasks in the box region: {len(poses)} grid cells give "
                        f"{len(tasks)} reachable tasks (too many boxes for the region)")


def sample_scenario(cell: Cell, n: int, seed: int) -> Scenario:
    """Sample n tasks, deterministic by seed; see the module docstring for the guarantees.

    Footprints are sampled uniformly one after another; where the region is too crowded for that
    (it fails to place a box), the tasks come from the dense jittered-grid layout instead."""
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ScenarioError(f"a scenario needs n >= 1 tasks, got n = {n!r}")
    size = tuple(float(s) for s in cell.config.box_size_m)
    try:
        tasks = _random_tasks(cell, n, seed, size)
    except _RegionFull:
        tasks = _dense_tasks(cell, n, seed, size)
    scenario = Scenario(tasks=tuple(tasks), seed=int(seed), cell_hash=cell.config.config_hash())
    _check_overlaps(scenario.tasks)
    return scenario


class _RegionFull(ScenarioError):
    """Uniform sampling found no free spot for a footprint."""


def _random_tasks(cell: Cell, n: int, seed: int, size) -> list[Task]:
    rng = np.random.default_rng(seed)
    placed: list[BoxPose] = []
    tasks: list[Task] = []
    max_task_tries = 50 * n + 200
    tries = 0
    while len(tasks) < n:
        tries += 1
        if tries > max_task_tries:
            raise ScenarioError(f"could not sample task {len(tasks)} reachable by an arm after "
                                f"{max_task_tries} tries (seed {seed})")
        pick = _sample_pose(cell, rng, size, placed)
        place = _sample_pose(cell, rng, size, placed + [pick])
        task = Task(id=len(tasks), pick=pick, place=place, size_m=size)
        if arms_reaching(cell, task):
            tasks.append(task)
            placed += [pick, place]
    return tasks


# ---------------------------------------------------------------------- validation
def _check_finite(index: int, task: Task) -> None:
    for which in ("pick", "place"):
        pose = getattr(task, which)
        for field_name in ("x", "y", "z", "yaw_rad"):
            value = getattr(pose, field_name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ScenarioError(f"{_pose_name(index, task, which)}.{field_name} is not a finite "
                                    f"number: {value!r}")
    if len(task.size_m) != 3 or not all(isinstance(s, (int, float)) and math.isfinite(s) and s > 0
                                        for s in task.size_m):
        raise ScenarioError(f"task {index} (id {task.id}) size_m must be 3 positive finite numbers, "
                            f"got {task.size_m!r}")


def _check_overlaps(tasks: tuple[Task, ...]) -> None:
    poses = [(i, t, w, getattr(t, w)) for i, t in enumerate(tasks) for w in ("pick", "place")]
    for a in range(len(poses)):
        ia, ta, wa, pa = poses[a]
        for b in range(a + 1, len(poses)):
            ib, tb, wb, pb = poses[b]
            reach = 0.5 * (math.hypot(*ta.size_m[:2]) + math.hypot(*tb.size_m[:2]))
            if math.hypot(pa.x - pb.x, pa.y - pb.y) >= reach:
                continue
            if footprints_overlap(pa, ta.size_m, pb, tb.size_m):
                raise ScenarioError(f"{_pose_name(ia, ta, wa)} overlaps {_pose_name(ib, tb, wb)}")


def check_on_table(tasks: tuple[Task, ...], table, footprint: bool = True) -> None:
    """ScenarioError naming the first box centre off the table top (footprint, when asked) or not
    resting on it (z = top + half its height); `table` is the cell's TableConfig."""
    half_x, half_y = 0.5 * table.size_xy[0], 0.5 * table.size_xy[1]
    for i, task in enumerate(tasks):
        for which in ("pick", "place"):
            pose = getattr(task, which)
            if footprint and (abs(pose.x - table.centre_xy[0]) > half_x
                    or abs(pose.y - table.centre_xy[1]) > half_y):
                raise ScenarioError(f"{_pose_name(i, task, which)} ({pose.x:.3f}, {pose.y:.3f}) is "
                                    "outside the table")
            rest_z = table.top_z_m + 0.5 * task.size_m[2]
            if abs(pose.z - rest_z) > _Z_TOLERANCE_M:
                raise ScenarioError(f"{_pose_name(i, task, which)} does not rest on the table "
                                    f"(z = {pose.z:.3f} m, expected {rest_z:.3f} m)")


def _check_against_cell(tasks: tuple[Task, ...], cell: Cell) -> None:
    check_on_table(tasks, cell.config.table, footprint=False)   # off the table = unreachable
    for i, task in enumerate(tasks):
        if not arms_reaching(cell, task):
            raise ScenarioError(f"task {i} (id {task.id}) is unreachable: no arm has pre-grasp and "
                                f"pre-place IK solutions")


def validate_scenario(scenario: Scenario, cell: Cell | None = None) -> None:
    """Raise ScenarioError naming the first offending task; with a cell, check reachability too."""
    if not scenario.tasks:
        raise ScenarioError("scenario has no tasks (n = 0)")
    ids = set()
    for i, task in enumerate(scenario.tasks):
        if task.id in ids:
            raise ScenarioError(f"task {i} (id {task.id}) repeats an id used by an earlier task")
        ids.add(task.id)
        _check_finite(i, task)
    _check_overlaps(scenario.tasks)
    if cell is not None:
        _check_against_cell(scenario.tasks, cell)


# ---------------------------------------------------------------------- JSON
_POSE_FIELDS = ("x", "y", "z", "yaw_rad")
_TASK_FIELDS = ("id", "pick", "place", "size_m")
_TOP_FIELDS = ("schema_version", "seed", "cell_hash", "tasks")


def _pose_to_dict(p: BoxPose) -> dict:
    return {"x": p.x, "y": p.y, "z": p.z, "yaw_rad": p.yaw_rad}


def scenario_to_dict(s: Scenario) -> dict:
    """Plain JSON-ready mapping with `schema_version`."""
    return {
        "schema_version": SCHEMA_VERSION,
        "seed": s.seed,
        "cell_hash": s.cell_hash,
        "tasks": [{"id": t.id, "pick": _pose_to_dict(t.pick), "place": _pose_to_dict(t.place),
                   "size_m": list(t.size_m)} for t in s.tasks],
    }


def _require_fields(d: Any, allowed: tuple[str, ...], where: str) -> None:
    if not isinstance(d, dict):
        raise ScenarioError(f"{where} must be a JSON object, got {type(d).__name__}")
    unknown = sorted(set(d) - set(allowed))
    if unknown:
        raise ScenarioError(f"{where} has unknown fields {unknown}")
    missing = [k for k in allowed if k not in d]
    if missing:
        raise ScenarioError(f"{where} is missing fields {missing}")


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where} must be a number, got {value!r}")
    return float(value)


def _pose_from_dict(d: Any, where: str) -> BoxPose:
    _require_fields(d, _POSE_FIELDS, where)
    return BoxPose(*(_number(d[k], f"{where}.{k}") for k in _POSE_FIELDS))


def scenario_from_dict(d: dict) -> Scenario:
    """Parse and validate the structure (not the reachability: that needs a cell)."""
    _require_fields(d, _TOP_FIELDS, "scenario")
    if d["schema_version"] != SCHEMA_VERSION:
        raise ScenarioError(f"scenario schema_version {d['schema_version']!r} is not supported "
                            f"(expected {SCHEMA_VERSION})")
    if not isinstance(d["tasks"], list):
        raise ScenarioError("scenario tasks must be a list")
    tasks = []
    for i, td in enumerate(d["tasks"]):
        where = f"task {i}"
        _require_fields(td, _TASK_FIELDS, where)
        if isinstance(td["id"], bool) or not isinstance(td["id"], int):
            raise ScenarioError(f"{where} id must be an integer, got {td['id']!r}")
        where = f"task {i} (id {td['id']})"
        if not isinstance(td["size_m"], list) or len(td["size_m"]) != 3:
            raise ScenarioError(f"{where} size_m must be a list of 3 numbers")
        tasks.append(Task(id=td["id"], pick=_pose_from_dict(td["pick"], f"{where} pick"),
                          place=_pose_from_dict(td["place"], f"{where} place"),
                          size_m=tuple(_number(v, f"{where} size_m") for v in td["size_m"])))
    seed = d["seed"]
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise ScenarioError(f"scenario seed must be an integer or null, got {seed!r}")
    scenario = Scenario(tasks=tuple(tasks), seed=seed, cell_hash=str(d["cell_hash"]))
    validate_scenario(scenario)
    return scenario


def save_scenario(s: Scenario, path: str) -> None:
    """Write the scenario as indented JSON."""
    with open(path, "w", encoding="utf-8") as f:
        json.dump(scenario_to_dict(s), f, indent=1)
        f.write("\n")


def load_scenario(path: str) -> Scenario:
    """Read and structurally validate a scenario JSON file (NaN literals fail validation).

    Bad bytes (not UTF-8) and bad JSON are a ScenarioError like any other malformed scenario.
    """
    with open(path, encoding="utf-8") as f:
        try:
            data = json.load(f)
        except UnicodeDecodeError as e:
            raise ScenarioError(f"{path}: not UTF-8 text (byte {e.start}: {e.reason})") from e
        except json.JSONDecodeError as e:
            raise ScenarioError(f"{path}: not valid JSON: {e}") from e
    return scenario_from_dict(data)
