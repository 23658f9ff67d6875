"""simulator: the simulated dual-arm cell on ROS 2, as a pair of real arm drivers would present it.

Publishes `joint_states` (all 12 joints, positions + velocities, `publish_rate_hz`),
`workspace/state` (latched, republished on every change: tasks, holding, location, fingertip poses),
`workspace/markers` (boxes and place targets for RViz), `robot/markers` (both arms as stick models
posed by forward kinematics, `ros/robot_markers.py`) and `/clock` (the cell's clock, at
`clock_rate_hz`). Follows
`arm_controller/joint_trajectory` as a joint_trajectory_controller would, at `time_scale` x real time, and reports each trajectory on
`arm_controller/status`. A trajectory with no points means "stop and hold" (ROS 1 JTC's topic
convention): every joint brakes from the state it has reached at its acceleration limit. Every stamp it publishes (joint_states, workspace/state, markers) is on the
cell's clock, the time /clock publishes, and a trajectory's non-zero header stamp is read on it too.
The simulator owns that clock (made from the steady wall clock at `time_scale`) and runs on it
under `use_sim_time` too, as every node of the suite does. Serves `gripper/{left,right}/command` (std_srvs/SetBool),
`simulator/load_scenario` and `simulator/reset`. The logic lives in ROS-free cores:
`trajectory` (validation), `trajectory_follower` (interpolation), `world` (boxes), `cell` (FK), `scenario`.
Topic names are relative (see docs/ros_api.md); all callbacks run on one thread, in order.
"""
from __future__ import annotations

import math
import os
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock as RosClock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.time import Time as RosTime
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from dual_arm_sim.ros.guards import guards_of
from dual_arm_sim.ros.health import Health
from dual_arm_sim.ros.main import run_node
from dual_arm_sim.ros.qos import latched_qos
from dual_arm_sim.ros.robot_markers import robot_marker_array
from dual_arm_sim.ros.params import ParamSpec, declare, purpose_of
from dual_arm_msgs.msg import ArmState, ObjectTask, WorkspaceState
from dual_arm_msgs.srv import LoadScenario
from dual_arm_sim.cell import LEFT, RIGHT, Cell, load_cell_config
from dual_arm_sim.scenario import BoxPose, Scenario, ScenarioError, load_scenario, sample_scenario, \
    validate_scenario
from dual_arm_sim.trajectory import (JointLimits, Tolerances, TrajectoryPoint, TrajectoryRejected,
                                     validate_trajectory)
from dual_arm_sim.trajectory_follower import TrajectoryFollower
from dual_arm_sim.world import ACTIVE, DONE, GripperRefused, World, WorldConfig, box_quat

ARM_NAMES = ('left', 'right')
HOME_TOLERANCE_RAD = 0.01
MARKER_PERIOD_S = 0.1          # held boxes move: markers at most this often meanwhile
_COLOURS = {0: (0.85, 0.45, 0.1, 1.0), ACTIVE: (0.95, 0.85, 0.1, 1.0), DONE: (0.2, 0.7, 0.25, 1.0)}

SPECS = (
    ParamSpec('scenario_file', '', "scenario JSON (dual_arm_sim.scenario schema); '' = sample n_tasks "
              'with seed', read_only=True),
    ParamSpec('n_tasks', 10, 'boxes to sample when scenario_file is empty', minimum=1, read_only=True),
    ParamSpec('seed', 0, 'sampling seed when scenario_file is empty', minimum=0, read_only=True),
    ParamSpec('cell_config', '', "cell YAML; '' = the package's config/cell.yaml", read_only=True),
    ParamSpec('publish_rate_hz', 100.0, 'joint_states rate [Hz]', minimum=0.0, above_minimum=True,
              maximum=1000.0, read_only=True),
    ParamSpec('clock_rate_hz', 50.0, "/clock rate [Hz]: every node's time under use_sim_time advances in "
              "steps of time_scale / clock_rate_hz cell s (each /clock costs every node a wake-up)",
              minimum=0.0, above_minimum=True, maximum=1000.0, read_only=True),
    ParamSpec('time_scale', 1.0, 'cell seconds per real second', minimum=0.0, above_minimum=True,
              maximum=100.0),
    ParamSpec('grasp_reach_m', 0.07, "largest fingertip height above a box top that still grasps it "
              "[m]; must exceed the cell's approach_height_m", minimum=0.0, above_minimum=True),
    ParamSpec('place_tolerance_m', 0.01, 'a box released this close to its place pose is DONE [m]',
              minimum=0.0, above_minimum=True),
    ParamSpec('start_tolerance_rad', 0.05, "largest distance of a trajectory's first point (wherever it "
              'lies in time) from the current state [rad]', minimum=0.0, above_minimum=True),
    ParamSpec('gui', False, 'show the cell in a PyBullet GUI window (needs a display)', read_only=True),
    ParamSpec('paused', False, "stop the cell's clock (/clock holds, motions freeze where they are) until "
              'set false again'),
    ParamSpec('check_collisions', True, 'log a warning when a followed trajectory makes the arms (or a '
              'held box) collide; the motion goes on, as commanded'),
)


def _pose_msg(xyz, quat) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in xyz)
    (pose.orientation.x, pose.orientation.y, pose.orientation.z,
     pose.orientation.w) = (float(v) for v in quat)
    return pose


def _box_pose_msg(box: BoxPose) -> Pose:
    return _pose_msg(box.xyz(), box_quat(box))


JOINT_STATES_DEPTH = 100   # joint_states kept for reliable subscribers: 1 s at 100 Hz


def cell_stamp(cell_s: float):
    """A time on the cell's clock (what /clock publishes) as a message stamp."""
    return RosTime(nanoseconds=int(round(max(0.0, cell_s) * 1e9))).to_msg()


def _span_values(span_s: tuple[float, float] | None) -> list[KeyValue]:
    if span_s is None:
        return []
    return [KeyValue(key='start_s', value=f'{span_s[0]:.9f}'), KeyValue(key='end_s', value=f'{span_s[1]:.9f}')]


def workspace_state_msg(world: World, cell: Cell, q: np.ndarray, tips, stamp) -> WorkspaceState:
    """The latched state: every task (current pick pose, status), both arms (q, fingertip, holding)."""
    msg = WorkspaceState()
    msg.header.stamp = stamp
    msg.header.frame_id = 'world'
    for k, task in enumerate(world.scenario.tasks):
        item = ObjectTask(id=int(task.id), status=int(world.status[k]))
        item.pick_pose = _box_pose_msg(world.picks[k])
        item.place_pose = _box_pose_msg(task.place)
        item.size.x, item.size.y, item.size.z = (float(s) for s in task.size_m)
        msg.tasks.append(item)
    n = cell.n_joints
    for arm in (LEFT, RIGHT):
        held = world.holding(arm)
        msg.arms.append(ArmState(
            name=ARM_NAMES[arm], joint_names=cell.joint_names(arm),
            positions=q[arm * n:(arm + 1) * n].copy(), ee_pose=_pose_msg(*tips[arm]),
            holding=-1 if held is None else int(world.scenario.tasks[held].id),
            location=int(world.location[arm])))
    return msg


def marker_array_msg(world: World, tips, table_top_z_m: float, stamp) -> MarkerArray:
    """RViz markers: DELETEALL, then each box where it is (coloured by status) and its place target."""
    markers = [Marker(action=Marker.DELETEALL)]
    for k, task in enumerate(world.scenario.tasks):
        box = Marker(ns='boxes', id=int(task.id), type=Marker.CUBE, action=Marker.ADD)
        box.pose = _pose_msg(*world.box_pose(k, tips))
        box.scale.x, box.scale.y, box.scale.z = (float(s) for s in task.size_m)
        box.color.r, box.color.g, box.color.b, box.color.a = _COLOURS[world.status[k]]
        target = Marker(ns='targets', id=int(task.id), type=Marker.CUBE, action=Marker.ADD)
        target.pose = _box_pose_msg(task.place)
        target.pose.position.z = table_top_z_m + 0.001
        target.scale.x, target.scale.y, target.scale.z = float(task.size_m[0]), float(task.size_m[1]), 0.002
        target.color.r, target.color.g, target.color.b, target.color.a = 0.3, 0.3, 0.9, 0.4
        for marker in (box, target):
            marker.header.frame_id, marker.header.stamp = 'world', stamp
            markers.append(marker)
    return MarkerArray(markers=markers)


class SimulatorNode(Node):
    """The simulated cell; see the module docstring."""

    def __init__(self) -> None:
        super().__init__('simulator')
        self._started = False
        self.add_on_set_parameters_callback(self._check_grasp_reach)
        p = declare(self, SPECS)
        self.cell = Cell(load_cell_config(p['cell_config'] or None))
        reason = self._grasp_reach_reason(p['grasp_reach_m'])
        if reason:
            raise ValueError(reason)
        self.add_post_set_parameters_callback(self._apply_runtime_parameters)
        self.joint_names = list(self.cell.all_joint_names)
        self.limits = JointLimits.from_cell(self.cell)
        self.world = self._make_world(self._scenario_from(p['scenario_file'], p['n_tasks'], p['seed']))
        self.follower = TrajectoryFollower(self.cell.home_q())
        self.time_scale = float(p['time_scale'])
        self.paused = bool(p['paused'])
        self.check_collisions = bool(p['check_collisions'])
        self._anchor = (self._wall_now_s(), 0.0)  # (steady wall s, cell s) of the last re-anchor
        self._was_moving = False
        self._collision_logged = False
        self._last_markers_s = 0.0
        self.viewer = self._make_viewer() if p['gui'] else None

        # 1 s of samples kept for reliable subscribers (the recorder): one starved for a moment on a
        # loaded machine catches up instead of losing the samples depth 10 would overwrite
        self.joint_pub = self.create_publisher(JointState, 'joint_states', JOINT_STATES_DEPTH)
        self.state_pub = self.create_publisher(WorkspaceState, 'workspace/state', latched_qos())
        self.marker_pub = self.create_publisher(MarkerArray, 'workspace/markers', latched_qos())
        self.robot_marker_pub = self.create_publisher(MarkerArray, 'robot/markers', latched_qos())
        self._last_robot_markers_s = -math.inf
        self.status_pub = self.create_publisher(DiagnosticStatus, 'arm_controller/status', 10)
        self.health = Health(self, 'dual_arm_sim')
        self.clock_pub = self.create_publisher(Clock, 'clock', 10)   # /clock; bringup remaps it in a namespace
        self._following: tuple[float, float] | None = None   # (start, end) cell s of the running motion
        self.create_subscription(JointTrajectory, 'arm_controller/joint_trajectory',
                                 self._on_trajectory, 10)
        guard = guards_of(self).service
        for arm in (LEFT, RIGHT):
            name = f'gripper/{ARM_NAMES[arm]}/command'
            self.create_service(SetBool, name, guard(
                lambda req, res, arm=arm: self._on_gripper(arm, req, res), name))
        self.create_service(LoadScenario, 'simulator/load_scenario',
                            guard(self._on_load_scenario, 'simulator/load_scenario'))
        self.create_service(Trigger, 'simulator/reset', guard(self._on_reset, 'simulator/reset'))
        # on the steady clock: under use_sim_time a timer on the node's clock would wait for the
        # /clock that only this timer publishes
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / float(p['publish_rate_hz']), self._on_tick, clock=steady)
        self.create_timer(1.0 / float(p['clock_rate_hz']), self._publish_clock, clock=steady)
        self._started = True
        self._publish_world()
        self.health.ready()
        self.get_logger().info(f'{self._summary()}; joint_states at {p["publish_rate_hz"]} Hz, '
                               f'time_scale {self.time_scale}')

    # ------------------------------------------------------------------ set-up
    def _grasp_reach_reason(self, grasp_reach_m: float) -> str:
        approach_m = self.cell.config.approach_height_m
        if grasp_reach_m <= approach_m:
            return (f'grasp_reach_m must exceed the approach height {approach_m:g} m of the cell, '
                    f'got {grasp_reach_m:g}')
        return ''

    def _check_grasp_reach(self, params) -> SetParametersResult:
        """At run time, grasp_reach_m must still exceed the cell's approach height."""
        for param in params:
            if param.name == 'grasp_reach_m' and self._started:
                reason = self._grasp_reach_reason(float(param.value))
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_runtime_parameters(self, params) -> None:
        """Post-set: every value was validated; those that can change at run time take effect."""
        values = {p.name: p.value for p in params}
        if 'time_scale' in values or 'paused' in values:
            self._anchor = (self._wall_now_s(), self._cell_time_s())
            self.time_scale = float(values.get('time_scale', self.time_scale))
            self.paused = bool(values.get('paused', self.paused))
        if 'check_collisions' in values:
            self.check_collisions = bool(values['check_collisions'])
        changes = {k: float(values[k]) for k in ('grasp_reach_m', 'place_tolerance_m') if k in values}
        if changes:
            self.world.with_config(**changes)

    def _make_world(self, scenario: Scenario) -> World:
        table = self.cell.config.table
        config = WorldConfig(table_top_z_m=table.top_z_m, table_centre_xy=tuple(table.centre_xy),
                             table_size_xy=tuple(table.size_xy),
                             grasp_reach_m=float(self.get_parameter('grasp_reach_m').value),
                             place_tolerance_m=float(self.get_parameter('place_tolerance_m').value))
        return World(scenario, config)

    def _scenario_from(self, path: str, n_tasks: int, seed: int) -> Scenario:
        """Load (validated against this cell) or sample a scenario; ScenarioError says why not."""
        if not path:
            return sample_scenario(self.cell, int(n_tasks), int(seed))
        if not os.path.isfile(path):
            raise ScenarioError(f'scenario_file {path!r} does not exist')
        scenario = load_scenario(path)
        validate_scenario(scenario, self.cell)
        if scenario.cell_hash != self.cell.config.config_hash():
            self.get_logger().warning(f'{path} was made for cell {scenario.cell_hash}, this cell is '
                                      f'{self.cell.config.config_hash()}; it fits this cell')
        return scenario

    def _make_viewer(self):
        if sys.platform.startswith('linux') and not os.environ.get('DISPLAY'):
            raise ValueError('gui:=true needs a display, and DISPLAY is not set')
        import pybullet
        from dual_arm_sim.gui_viewer import CellViewer
        return CellViewer(self.cell.config, pybullet.GUI)

    def _summary(self) -> str:
        s = self.world.scenario
        origin = f'seed {s.seed}' if s.seed is not None else 'hand-made'
        return f'scenario of {len(s.tasks)} tasks ({origin})'

    # ------------------------------------------------------------------ time
    @staticmethod
    def _wall_now_s() -> float:
        """The steady wall clock the cell's clock is made from. Not the node's clock: under
        use_sim_time that is the /clock this node publishes, which would then never advance."""
        return time.monotonic()

    def _cell_time_s(self) -> float:
        """Cell seconds: steady wall time since the last re-anchor x time_scale (0 while paused)."""
        wall_s, cell_s = self._anchor
        return cell_s if self.paused else cell_s + (self._wall_now_s() - wall_s) * self.time_scale

    def _cell_stamp(self):
        """Now on the cell's clock as a message stamp: every stamp this node publishes is one."""
        return cell_stamp(self._cell_time_s())

    # ------------------------------------------------------------------ callbacks
    def _on_tick(self) -> None:
        t = self._cell_time_s()
        self.health.count('joint_states')
        q, v = self.follower.sample(t)
        msg = JointState(name=self.joint_names)
        msg.header.stamp = cell_stamp(t)
        msg.position = q
        msg.velocity = v
        self.joint_pub.publish(msg)
        moving = self.follower.moving(t)
        if moving and self.check_collisions and not self._collision_logged:
            self._check_collision(q)
        if self._was_moving and not moving:
            self._report_arrival()
            self._arrived(q)
        elif any(self.world.holding(arm) is not None for arm in (LEFT, RIGHT)) and moving:
            if time.monotonic() - self._last_markers_s >= MARKER_PERIOD_S:
                self._publish_markers(q)
        if moving and time.monotonic() - self._last_robot_markers_s >= MARKER_PERIOD_S:
            self._publish_robot_markers(q)
        self._was_moving = moving
        self.health.set_busy(moving)
        if self.viewer is not None:
            self.viewer.update(q, self._box_views(q))

    def _publish_clock(self) -> None:
        self.clock_pub.publish(Clock(clock=self._cell_stamp()))

    def _check_collision(self, q: np.ndarray) -> None:
        """Warn (once per trajectory) when the commanded motion makes something collide."""
        held = tuple(None if self.world.holding(arm) is None
                     else self.world.scenario.tasks[self.world.holding(arm)].size_m for arm in (LEFT, RIGHT))
        pairs = self.cell.colliding_pairs(q, held)
        if pairs:
            self._collision_logged = True
            self.get_logger().warning(f'the followed trajectory collides: {sorted(set(pairs))[:4]}')

    def _arrived(self, q: np.ndarray) -> None:
        """A trajectory ended: the arms rest; an arm at home has location -1."""
        n = self.cell.n_joints
        home = self.cell.home_q()
        for arm in (LEFT, RIGHT):
            if np.max(np.abs(q[arm * n:(arm + 1) * n] - home[arm * n:(arm + 1) * n])) <= HOME_TOLERANCE_RAD:
                self.world.set_location_home(arm)
        self._publish_world(q)

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        t = self._cell_time_s()
        q_now, _ = self.follower.sample(t)
        stamp_ns = Duration(seconds=msg.header.stamp.sec, nanoseconds=msg.header.stamp.nanosec).nanoseconds
        delay_s = 0.0
        if stamp_ns:   # a start time on the cell's clock, as a controller reads it under sim time
            delay_s = stamp_ns * 1e-9 - t
        if not msg.points:   # "stop and hold": brake from the follower's own state
            self._start_following(self.follower.brake(t, self.limits), t, msg, 'braking to rest in')
            return
        points = [TrajectoryPoint(p.positions, p.velocities, p.accelerations, p.effort,
                                  p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec)
                  for p in msg.points]
        try:
            tolerances = Tolerances(float(self.get_parameter('start_tolerance_rad').value))
            traj = validate_trajectory(list(msg.joint_names), points, self.limits, q_now, tolerances, delay_s)
        except TrajectoryRejected as error:
            self.get_logger().error(f'rejected trajectory: {error}')
            self.health.error(f'rejected trajectory: {error}')
            self._report(DiagnosticStatus.ERROR, str(error), msg)
            return
        self.follower.start(traj, t)
        self._start_following(traj, t, msg, f'following a trajectory of {len(points)} points,')

    def _start_following(self, traj, t: float, msg: JointTrajectory, what: str) -> None:
        """`traj` has just replaced whatever ran at cell time t: counted, reported 'accepted' with
        its span on the cell's clock, logged."""
        self.health.count('trajectories')
        self._following = (t + traj.start_delay_s, self.follower.end_time_s())
        self._was_moving = True
        self._collision_logged = False
        self._report(DiagnosticStatus.OK, 'accepted', msg, traj.duration_s, self._following)
        self.get_logger().info(f'{what} {traj.duration_s:.3f} s, {len(traj.joint_indices)} joints')

    def _report(self, level: bytes, message: str, msg: JointTrajectory, duration_s: float = math.nan,
                span_s: tuple[float, float] | None = None):
        status = DiagnosticStatus(level=level, name='arm_controller', message=message,
                                  hardware_id='dual_arm_sim')
        status.values = [KeyValue(key='points', value=str(len(msg.points))),
                         KeyValue(key='joints', value=str(len(msg.joint_names))),
                         KeyValue(key='duration_s', value=f'{duration_s:.6f}')] + _span_values(span_s)
        self.status_pub.publish(status)

    def _report_arrival(self) -> None:
        """'arrived': the followed trajectory reached its last point; start and end on the cell's
        clock (/clock), so a client measures the motion's duration without its own latency."""
        if self._following is None:
            return
        start_s, end_s = self._following
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name='arm_controller', message='arrived',
                                  hardware_id='dual_arm_sim',
                                  values=[KeyValue(key='duration_s', value=f'{end_s - start_s:.6f}')]
                                  + _span_values(self._following))
        self.status_pub.publish(status)
        self._following = None

    def _on_gripper(self, arm: int, request: SetBool.Request, response: SetBool.Response):
        q, _ = self.follower.sample(self._cell_time_s())
        n = self.cell.n_joints
        tip = self.cell.fk(arm, q[arm * n:(arm + 1) * n])
        name = ARM_NAMES[arm]
        try:
            if request.data:
                k = self.world.grasp(arm, *tip)
                response.message = f'{name} gripper closed on task id {self.world.scenario.tasks[k].id}'
            else:
                k = self.world.release(arm, *tip)
                response.message = (f'{name} gripper opened' if k is None else self._released(name, k))
            response.success = True
        except GripperRefused as refusal:
            self.health.error(f'gripper {name}: {refusal}')
            response.success = False
            response.message = f'{name} gripper refused to {"close" if request.data else "open"}: {refusal}'
            self.get_logger().warning(response.message)
            return response
        self.get_logger().info(response.message)
        self._publish_world(q)
        return response

    def _released(self, name: str, k: int) -> str:
        task = self.world.scenario.tasks[k]
        verdict = 'DONE' if self.world.status[k] == DONE else 'PENDING, not at its place pose'
        return (f'{name} gripper released task id {task.id} {self.world.placement_error_m(k) * 1000:.1f} mm '
                f'from its place pose: {verdict}')

    def _on_load_scenario(self, request: LoadScenario.Request, response: LoadScenario.Response):
        try:
            scenario = self._scenario_from(request.scenario_file, request.n_tasks, request.seed)
        except (ScenarioError, OSError) as error:
            response.success, response.message = False, f'scenario not loaded: {error}'
            self.get_logger().error(response.message)
            return response
        self.world = self._make_world(scenario)
        self._go_home()
        response.success, response.n_tasks = True, len(scenario.tasks)
        response.message = f'loaded {self._summary()}'
        self.get_logger().info(response.message)
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        self.world.reset()
        self._go_home()
        response.success, response.message = True, f'reset to the start of the {self._summary()}'
        self.get_logger().info(response.message)
        return response

    def _go_home(self) -> None:
        self.follower.reset(self.cell.home_q())
        self._was_moving = False
        self._publish_world()

    # ------------------------------------------------------------------ outputs
    def _tips(self, q: np.ndarray):
        n = self.cell.n_joints
        return tuple(self.cell.fk(arm, q[arm * n:(arm + 1) * n]) for arm in (LEFT, RIGHT))

    def _publish_world(self, q: np.ndarray | None = None) -> None:
        if q is None:
            q, _ = self.follower.sample(self._cell_time_s())
        tips = self._tips(q)
        self.state_pub.publish(workspace_state_msg(self.world, self.cell, q, tips, self._cell_stamp()))
        self._publish_markers(q, tips)
        self._publish_robot_markers(q)

    def _publish_robot_markers(self, q: np.ndarray) -> None:
        """Both arms as stick models posed by forward kinematics (no TF needed in RViz)."""
        n = self.cell.n_joints
        chains = [self.cell.link_chain(arm, q[arm * n:(arm + 1) * n]) for arm in (LEFT, RIGHT)]
        self.robot_marker_pub.publish(robot_marker_array(chains, ARM_NAMES, self._cell_stamp()))
        self._last_robot_markers_s = time.monotonic()

    def _publish_markers(self, q: np.ndarray, tips=None) -> None:
        tips = tips if tips is not None else self._tips(q)
        self.marker_pub.publish(marker_array_msg(self.world, tips, self.cell.config.table.top_z_m,
                                                 self._cell_stamp()))
        self._last_markers_s = time.monotonic()

    def _box_views(self, q: np.ndarray):
        tips = self._tips(q)
        return [(self.world.box_pose(k, tips), task.size_m, self.world.status[k])
                for k, task in enumerate(self.world.scenario.tasks)]


def main(args=None) -> int:
    return run_node(SimulatorNode, 'simulator', args, specs=SPECS, purpose=purpose_of(__doc__))


if __name__ == '__main__':
    sys.exit(main())
