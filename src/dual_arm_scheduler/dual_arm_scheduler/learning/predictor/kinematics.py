"""Forward kinematics of both arms in torch, as a fixed (not learned) feature layer of the predictor.

Whether a two-arm motion collides, or needs the planner, depends on how close the arms come in
Cartesian space; an MLP on joint angles alone must first learn forward kinematics to see that.
This module computes it exactly from the URDF's serial chain (joint origins and axes, the arm's
base pose, the fingertip offset), batched, so the network gets inter-arm point distances along
the straight segment as inputs. The chain's parameters are buffers: a checkpoint stays
self-contained, and its input stays the joint configurations.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

PYBULLET_DATA_SCHEME = "pybullet_data://"
PATH_SAMPLES = (0.0, 0.25, 0.5, 0.75, 1.0)  # fractions of the straight segment where arms are compared


@dataclass(frozen=True)
class ArmChain:
    """One arm's serial chain: fixed transform before each revolute joint, its axis, base, fingertip."""

    joint_origins: np.ndarray  # [J, 4, 4] parent -> joint frame at q = 0
    joint_axes: np.ndarray  # [J, 3] unit axes in the joint frame
    base: np.ndarray  # [4, 4] world -> arm base
    tcp_offset_xyz: np.ndarray  # [3] fingertip in the last link's frame


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = (float(v) for v in rpy)
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx  # URDF: fixed-axis roll, pitch, yaw


def _transform(xyz, rpy) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = _rpy_matrix(rpy)
    t[:3, 3] = [float(v) for v in xyz]
    return t


def urdf_path(urdf: str) -> str:
    if urdf.startswith(PYBULLET_DATA_SCHEME):
        import pybullet_data

        return os.path.join(pybullet_data.getDataPath(), urdf[len(PYBULLET_DATA_SCHEME):])
    return urdf


def chain_from_urdf(path: str, joint_names: tuple[str, ...], base_xyz, base_yaw_rad: float, tcp_offset_xyz) -> ArmChain:
    """The chain through `joint_names` (in order, revolute, each the child of the previous)."""
    root = ET.parse(urdf_path(path)).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    origins, axes = [], []
    previous_child = None
    for name in joint_names:
        if name not in joints:
            raise ValueError(f"URDF {path} has no joint {name!r}")
        j = joints[name]
        if j.get("type") not in ("revolute", "continuous"):
            raise ValueError(f"joint {name!r} is {j.get('type')}, only revolute chains are supported")
        parent = j.find("parent").get("link")
        if previous_child is not None and parent != previous_child:
            raise ValueError(f"joint {name!r} does not follow the previous joint's child link {previous_child!r}")
        origin = j.find("origin")
        xyz = origin.get("xyz", "0 0 0").split() if origin is not None else [0, 0, 0]
        rpy = origin.get("rpy", "0 0 0").split() if origin is not None else [0, 0, 0]
        axis = np.array([float(v) for v in (j.find("axis").get("xyz").split() if j.find("axis") is not None else "1 0 0".split())])
        origins.append(_transform(xyz, rpy))
        axes.append(axis / np.linalg.norm(axis))
        previous_child = j.find("child").get("link")
    base = _transform(base_xyz, (0.0, 0.0, base_yaw_rad))
    return ArmChain(np.stack(origins), np.stack(axes), base, np.asarray(tcp_offset_xyz, float))


def chains_from_cell_config(config) -> tuple[ArmChain, ArmChain]:
    """Both arms' chains from a `dual_arm_sim.cell.CellConfig` (its URDFs, bases and fingertips)."""
    return tuple(
        chain_from_urdf(a.urdf, tuple(a.joints), a.base_xyz, a.base_yaw_rad, a.tcp_offset_xyz) for a in config.arms
    )


class TwoArmFK(nn.Module):
    """Batched FK: joint configurations [B, 2J] -> points [B, 2, J+1, 3] (each joint frame's origin
    after the first, and the fingertip), world frame."""

    def __init__(self, origins: torch.Tensor, axes: torch.Tensor, bases: torch.Tensor, tcp: torch.Tensor) -> None:
        super().__init__()
        if origins.ndim != 4 or origins.shape[0] != 2 or origins.shape[2:] != (4, 4):
            raise ValueError(f"joint origins must be [2, J, 4, 4], got {tuple(origins.shape)}")
        self.register_buffer("origins", origins.float())
        self.register_buffer("axes", axes.float())
        self.register_buffer("bases", bases.float())
        self.register_buffer("tcp", tcp.float())

    @classmethod
    def from_chains(cls, chains: tuple[ArmChain, ArmChain]) -> "TwoArmFK":
        return cls(
            torch.as_tensor(np.stack([c.joint_origins for c in chains])),
            torch.as_tensor(np.stack([c.joint_axes for c in chains])),
            torch.as_tensor(np.stack([c.base for c in chains])),
            torch.as_tensor(np.stack([c.tcp_offset_xyz for c in chains])),
        )

    @property
    def n_joints(self) -> int:
        return int(self.origins.shape[1])

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        b, j = q.shape[0], self.n_joints
        q = q.reshape(b, 2, j)
        return torch.stack([self.arm_points(arm, q[:, arm]) for arm in (0, 1)], dim=1)

    def arm_points(self, arm: int, q: torch.Tensor) -> torch.Tensor:
        """One arm's points [M, J, 3] for its configurations q [M, J]."""
        m, j = q.shape[0], self.n_joints
        rot = self.bases[arm, :3, :3].expand(m, 3, 3)
        pos = self.bases[arm, :3, 3].expand(m, 3)
        points = []
        for k in range(j):
            fixed = self.origins[arm, k]
            pos = pos + rot @ fixed[:3, 3]
            rot = rot @ fixed[:3, :3] @ _axis_angle(self.axes[arm, k], q[:, k])
            if k > 0:
                points.append(pos)
        points.append(pos + rot @ self.tcp[arm])
        return torch.stack(points, dim=1)


def _axis_angle(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [M, 3, 3] about a unit axis [3] by angles [M] (Rodrigues)."""
    x, y, z = axis[0], axis[1], axis[2]
    zero = torch.zeros((), dtype=axis.dtype)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero]).reshape(3, 3)
    s = torch.sin(angle)[:, None, None]
    c = torch.cos(angle)[:, None, None]
    return torch.eye(3, dtype=angle.dtype) + s * k + (1.0 - c) * (k @ k)


def _unique_rows(rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(unique rows, inverse) like torch.unique(dim=0), faster: rows are keyed by a random
    projection in float64, and the result is checked exactly (falling back to torch.unique)."""
    weights = torch.linspace(1.0, 2.0, rows.shape[1], dtype=torch.float64) ** 3  # fixed, distinct per column
    keys = rows.double() @ weights
    _, first, inverse = _unique_1d(keys)
    unique = rows[first]
    if not torch.equal(unique[inverse], rows):  # two different rows shared a key
        return torch.unique(rows, dim=0, return_inverse=True)
    return unique, inverse


def _unique_1d(keys: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(unique keys, index of a row holding each, inverse) of a 1-D tensor."""
    unique, inverse = torch.unique(keys, return_inverse=True)
    first = torch.empty(unique.shape[0], dtype=torch.long)
    first.scatter_(0, inverse, torch.arange(keys.shape[0]))
    return unique, first, inverse


def _arm_path_points(fk: TwoArmFK, arm: int, q_start: torch.Tensor, q_goal: torch.Tensor) -> torch.Tensor:
    """Points [B, S, P, 3] of one arm along its straight segment, FK run once per distinct motion:
    a cost matrix's (n+1)^2 cells hold only n+1 distinct motions per arm."""
    motions = torch.cat([q_start, q_goal], dim=1)  # [B, 2J]
    unique, inverse = _unique_rows(motions)
    j = q_start.shape[1]
    s = torch.tensor(PATH_SAMPLES, dtype=q_start.dtype)
    qa, qb = unique[:, :j], unique[:, j:]
    q = qa[:, None, :] + s[None, :, None] * (qb - qa)[:, None, :]  # [U, S, J]
    pts = fk.arm_points(arm, q.reshape(-1, j)).reshape(unique.shape[0], len(PATH_SAMPLES), -1, 3)
    return pts[inverse]


FK_POINT_SETS = ("joints", "dense")
HANGING_POINT_M = 0.05  # "dense": a point this far below the fingertip, where a held box hangs


def _dense_points(pts: torch.Tensor) -> torch.Tensor:
    """[..., P, 3] joint points -> [..., 2P, 3]: plus the midpoint of each link and a point under the
    fingertip, so that point distances see links (and a held box), not only their ends."""
    mid = 0.5 * (pts[..., 1:, :] + pts[..., :-1, :])
    below = pts[..., -1:, :].clone()
    below[..., 2] -= HANGING_POINT_M
    return torch.cat([pts, mid, below], dim=-2)


def geometric_features(fk: TwoArmFK, q_start: torch.Tensor, q_goal: torch.Tensor, points: str = "joints") -> torch.Tensor:
    """[B, F] distances that decide collisions: every left-right point pair at the start and the goal,
    its minimum over the straight segment (PATH_SAMPLES), and the lowest height of each arm's points
    (the table) along the segment. `points`: 'joints' (joint frames and fingertip) or 'dense'."""
    if points not in FK_POINT_SETS:
        raise ValueError(f"points must be one of {FK_POINT_SETS}, got {points!r}")
    j = fk.n_joints
    left = _arm_path_points(fk, 0, q_start[:, :j], q_goal[:, :j])  # [B, S, P, 3]
    right = _arm_path_points(fk, 1, q_start[:, j:], q_goal[:, j:])
    if points == "dense":
        left, right = _dense_points(left), _dense_points(right)
    pts = torch.stack([left, right], dim=2)  # [B, S, 2, P, 3]
    dist = torch.cdist(pts[:, :, 0], pts[:, :, 1])  # [B, S, P, P]
    flat = dist.flatten(2)  # [B, S, P*P]
    lowest = pts[..., 2].amin(dim=1).flatten(1)  # [B, 2*P]
    return torch.cat([flat[:, 0], flat[:, -1], flat.amin(dim=1), lowest], dim=1)


def n_geometric_features(n_joints: int, points: str = "joints") -> int:
    p = n_joints if points == "joints" else 2 * n_joints  # J-1 joint frames + the fingertip (+ J-1 mids + 1)
    return 3 * p * p + 2 * p
