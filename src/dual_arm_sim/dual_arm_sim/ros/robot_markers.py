"""The arms in RViz with no TF and no robot model: primitive markers posed by forward kinematics.

Each arm is drawn as a stick model from `Cell.link_chain` (base, every joint's link frame, the
end-effector link, the fingertip): a SPHERE at each point (namespace `<arm>_joints`, id = index
along the chain) and a CYLINDER along each segment between consecutive points (`<arm>_links`, id = index of the
segment's first point; none for coincident points),
all in frame `world`. The simulator publishes them on `robot/markers` from its joint states.
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Pose
from visualization_msgs.msg import Marker, MarkerArray

JOINT_DIAMETER_M = 0.07
LINK_DIAMETER_M = 0.05
ARM_COLOURS = ((0.25, 0.45, 0.85, 1.0), (0.85, 0.35, 0.25, 1.0))   # left, right
JOINT_COLOUR = (0.2, 0.2, 0.2, 1.0)
MIN_LINK_M = 1e-3    # coincident frames (a link frame at its joint's) get no cylinder


def segment_pose(a: np.ndarray, b: np.ndarray) -> Pose:
    """A cylinder's pose from a to b: centred between them, its z axis along b - a."""
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in 0.5 * (a + b))
    quat = _quat_z_to(b - a)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(v) for v in quat)
    return pose


def _quat_z_to(direction: np.ndarray) -> np.ndarray:
    """The shortest rotation (xyzw) taking the z axis onto `direction`."""
    length = float(np.linalg.norm(direction))
    if length < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    d = direction / length
    z = np.array([0.0, 0.0, 1.0])
    if d[2] < -1.0 + 1e-9:                       # opposite: half a turn about x
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = np.cross(z, d)
    quat = np.array([axis[0], axis[1], axis[2], 1.0 + float(d[2])])
    return quat / np.linalg.norm(quat)


def _marker(kind: int, ns: str, index: int, rgba, stamp) -> Marker:
    marker = Marker(ns=ns, id=index, type=kind, action=Marker.ADD)
    marker.header.frame_id, marker.header.stamp = 'world', stamp
    marker.color.r, marker.color.g, marker.color.b, marker.color.a = (float(c) for c in rgba)
    return marker


def robot_marker_array(chains: list[np.ndarray], arm_names: tuple[str, ...], stamp) -> MarkerArray:
    """Spheres at each chain point and cylinders along each segment, for every arm."""
    markers = []
    for arm, (chain, name) in enumerate(zip(chains, arm_names)):
        for k, point in enumerate(chain):
            joint = _marker(Marker.SPHERE, f'{name}_joints', k, JOINT_COLOUR, stamp)
            joint.pose.position.x, joint.pose.position.y, joint.pose.position.z = (float(v) for v in point)
            joint.pose.orientation.w = 1.0
            joint.scale.x = joint.scale.y = joint.scale.z = JOINT_DIAMETER_M
            markers.append(joint)
        for k, (a, b) in enumerate(zip(chain[:-1], chain[1:])):
            if np.linalg.norm(b - a) < MIN_LINK_M:
                continue
            link = _marker(Marker.CYLINDER, f'{name}_links', k, ARM_COLOURS[arm % 2], stamp)
            link.pose = segment_pose(a, b)
            link.scale.x = link.scale.y = LINK_DIAMETER_M
            link.scale.z = float(np.linalg.norm(b - a))
            markers.append(link)
    return MarkerArray(markers=markers)
