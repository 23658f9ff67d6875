"""cost_predictor: the cooperative cost matrix of a workspace state, from the learned predictor.

Service `cost_predictor/predict_costs` (PredictCosts): WorkspaceState in, CostMatrix out, in
milliseconds and without motion planning. Service `cost_predictor/predict_cost_tables`
(PredictCostTables): a scenario's state-independent tables once, then the transit costs of many
location pairs or cells per request: what the scheduler plans on (core/table_costs.py), so it needs
neither a round trip per search state nor a kinematic model of its own. IK of a scenario's tasks is
computed once and cached (keyed by the tasks' geometry); with `prepare_from_workspace_state` the
node computes it (and the scenario's tables) as soon as a new scenario appears on the latched
`workspace/state`, so not even the first plan request of a scenario waits for it. A bad request is answered with `success = false` and a message; the node keeps serving.
"""
from __future__ import annotations

import sys
import time

import numpy as np
from rclpy.node import Node


from dual_arm_sim.ros.guards import guards_of
from dual_arm_sim.ros.health import Health
from dual_arm_sim.ros.main import STARTUP_ERRORS, run_node
from dual_arm_sim.ros.params import ParamSpec, declare, purpose_of
from dual_arm_sim.ros.qos import latched_qos
from dual_arm_msgs.msg import CostMatrix, ObjectTask, WorkspaceState
from dual_arm_msgs.srv import PredictCosts, PredictCostTables
from dual_arm_scheduler.ros.cost_tables import UNKNOWN_SCENARIO_KEY, fill_scenario, fill_transit
from dual_arm_scheduler.core.validation import WorkspaceRules
from dual_arm_scheduler.ros.conversions import validated_snapshot
from dual_arm_scheduler.paths import shipped_model
from dual_arm_scheduler.learning.cell_binding import check_predictor_cell
from dual_arm_scheduler.learning.predictor.endpoints import EndpointChecks
from dual_arm_scheduler.learning.predictor.inference import (CostPredictor, InferenceInputError,
                                                             PredictedCostCache, PredictedCostModel,
                                                             PreparedScenario)
from dual_arm_sim.cell import Cell, load_cell_config


SPECS = (
    ParamSpec('model_path', '', "predictor checkpoint ('' = the shipped one of the cell in use: "
              "models/cost_predictor.pt, or the cell's in models/cells.json)",
              read_only=True),
    ParamSpec('cell_config', '', "cell YAML ('' = dual_arm_sim's config/cell.yaml)", read_only=True),
    ParamSpec('max_tasks', 40, 'largest number of tasks a request may hold', minimum=1, maximum=200),
    ParamSpec('torch_threads', 1, 'torch intra-op threads for inference', minimum=1, maximum=256,
              read_only=True),
    ParamSpec('precision', 'auto', "MLP matrix-product dtype: 'auto' = bfloat16 where the CPU has it "
              'natively', choices=('auto', 'float32', 'bfloat16'), read_only=True),
    ParamSpec('feasibility_threshold', 0.5, 'predicted feasibility probability above which a motion '
              'counts as feasible', minimum=0.0, maximum=1.0, read_only=True),
    ParamSpec('endpoint_checks', True, "decide a motion's start and goal collisions with the cell's "
              'collision check, the network deciding the rest (learning/predictor/endpoints.py)', read_only=True),
    ParamSpec('path_threshold', EndpointChecks.path_threshold, 'with endpoint_checks: the network probability '
              'above which a motion between free endpoints counts as feasible', minimum=0.0, maximum=0.999,
              read_only=True),
    ParamSpec('check_confidence', EndpointChecks.confidence, 'with endpoint_checks: network probabilities above '
              'this (or below 1 - this) stand without a check (1 = check every motion)', minimum=0.5,
              maximum=1.0, read_only=True),
    ParamSpec('prepare_from_workspace_state', True, 'compute IK and cost tables of each new scenario '
              'seen on workspace/state', read_only=True),
    ParamSpec('allow_cell_mismatch', False, 'serve a predictor trained for another cell (experts: its '
              'costs may be wrong)', read_only=True),
)


class CostPredictorNode(Node):
    def __init__(self):
        super().__init__('cost_predictor')
        p = declare(self, SPECS)
        self.add_post_set_parameters_callback(self.on_parameters_set)
        self.max_tasks = int(p['max_tasks'])
        self.cell = Cell(load_cell_config(p['cell_config'] or None))
        # '' = the shipped predictor of this cell (models/cells.json), else the default cell's
        self.model_path = p['model_path'] or str(shipped_model('cost_predictor.pt', self.cell.config.config_hash()))
        self.predictor = self.load_predictor(self.model_path)
        self.check_cell()
        checks = EndpointChecks(bool(p['endpoint_checks']), float(p['path_threshold']), float(p['check_confidence']))
        # IK and tables once per scenario
        self.scenarios = PredictedCostCache(self.predictor, self.cell, checks=checks)
        self.health = Health(self)
        self.service = self.create_service(PredictCosts, 'cost_predictor/predict_costs', guards_of(self).service(
            self.on_predict, 'cost_predictor/predict_costs'))
        self.tables_service = self.create_service(
            PredictCostTables, 'cost_predictor/predict_cost_tables',
            guards_of(self).service(self.on_predict_tables, 'cost_predictor/predict_cost_tables'))
        if self.get_parameter('prepare_from_workspace_state').value:
            self.create_subscription(WorkspaceState, 'workspace/state', self.on_workspace_state, latched_qos())
        self.health.ready()
        self.get_logger().info(f'ready ({self.model_path}, cell {self.predictor.info.cell_hash}, '
                               f'inference in {self.predictor.precision})')

    def load_predictor(self, path: str) -> CostPredictor:
        """The checkpoint at `path`; ValueError in one line when it is not a predictor's."""
        try:
            return CostPredictor.load(path, threads=int(self.get_parameter('torch_threads').value),
                                      threshold=float(self.get_parameter('feasibility_threshold').value),
                                      precision=str(self.get_parameter('precision').value))
        except FileNotFoundError:
            raise ValueError(f'model_path {path} does not exist') from None
        except Exception as error:  # noqa: BLE001 - whatever unpickling garbage raises
            raise ValueError(f'model_path {path}: not a cost predictor checkpoint '
                             f'({type(error).__name__})') from None

    def check_cell(self) -> None:
        """Refuse a predictor trained for another cell (CellMismatchError: exit 2 with one line)."""
        warning = check_predictor_cell(
            self.model_path, self.predictor.info.cell_hash, self.cell.config.config_hash(),
            self.get_parameter('cell_config').value or None,
            bool(self.get_parameter('allow_cell_mismatch').value),
            joints=(self.predictor.net.config.n_joints, self.cell.n_joints))
        if warning:
            self.get_logger().warning(warning)

    def on_parameters_set(self, params) -> None:
        """Post-set: max_tasks applies from the next request (the others are read-only)."""
        self.max_tasks = int(self.get_parameter('max_tasks').value)

    def on_predict(self, request: PredictCosts.Request, response: PredictCosts.Response):
        t0 = time.perf_counter()
        self.health.count('requests')
        try:
            response.matrix = self.predict(request.state)
        except (InferenceInputError, ValueError, KeyError) as error:
            response.success = False
            response.message = str(error)
            self.get_logger().warning(f'predict_costs rejected: {error}')
            self.health.error(f'predict_costs rejected: {error}')
            return response
        response.success = True
        response.message = ''
        self.get_logger().debug(f'predict_costs: n={response.matrix.size - 1} '
                                f'in {1e3 * (time.perf_counter() - t0):.1f} ms')
        return response

    def validated(self, state: WorkspaceState):
        """The snapshot of a state the one validator accepts (InvalidWorkspaceState, a ValueError,
        naming the first problem otherwise)."""
        return validated_snapshot(state, WorkspaceRules.from_cell(self.cell, self.max_tasks))

    def on_workspace_state(self, state: WorkspaceState) -> None:
        """Prepare a new scenario before anyone asks (its IK takes ~0.5 s at n = 40); a state the
        predictor cannot serve is left for the requests to refuse with their message."""
        t0 = time.perf_counter()
        try:
            known = self.scenario_for(self.validated(state))
            if known.prepared:
                return
            known.tables(self.cell)
            self.get_logger().info(f'prepared the scenario of {known.model.n} tasks on workspace/state '
                                   f'in {time.perf_counter() - t0:.2f} s')
        except (InferenceInputError, ValueError, KeyError) as error:
            self.get_logger().debug(f'workspace/state not prepared: {error}')

    def on_predict_tables(self, request: PredictCostTables.Request, response: PredictCostTables.Response):
        t0 = time.perf_counter()
        self.health.count('table_requests')
        try:
            known = self.known_scenario(request)
            model = known.model
            response.n, response.n_joints = model.n, model.geometry.n_joints
            response.scenario_key = self.scenarios.key_of(known)
            if request.include_scenario:
                fill_scenario(response, known.tables(self.cell))
                response.cell_hash = self.cell.config.config_hash()
            fill_transit(response, model, request)
        except (InferenceInputError, ValueError, KeyError) as error:
            self.get_logger().warning(f'predict_cost_tables rejected: {error}')
            self.health.error(f'predict_cost_tables rejected: {error}')
            return PredictCostTables.Response(success=False, message=str(error))
        response.success = True
        self.get_logger().debug(f'predict_cost_tables: n={model.n}, {len(request.pair_left)} pairs, '
                                f'{len(request.cell_left)} cells in {1e3 * (time.perf_counter() - t0):.1f} ms')
        return response

    def known_scenario(self, request: PredictCostTables.Request):
        """The scenario a tables request names: by the key an earlier answer gave (the state is
        then not read), else by its state, validated."""
        if not request.scenario_key:
            return self.scenario_for(self.validated(request.state))
        known = self.scenarios.by_key(request.scenario_key)
        if known is None:
            raise ValueError(f'{UNKNOWN_SCENARIO_KEY} {request.scenario_key!r} (not one of this process, or '
                             'forgotten): send the state')
        return known

    def predict(self, state: WorkspaceState) -> CostMatrix:
        snapshot = self.validated(state)
        model = self.model_for(snapshot)
        q = snapshot.configuration(self.cell.all_joint_names)
        unavailable = np.array([s != ObjectTask.PENDING for s in snapshot.status], bool)
        matrices = model.matrices(q, unavailable)
        home_s, home_ok = model.return_home(*snapshot.location_indices())
        return self.to_msg(state, matrices, home_s, home_ok)

    def model_for(self, snapshot) -> PredictedCostModel:
        return self.scenario_for(snapshot).model

    def scenario_for(self, snapshot) -> PreparedScenario:
        """What this node keeps of a scenario's geometry (`PredictedCostCache`)."""
        return self.scenarios.scenario_for(snapshot.scenario(self.cell.config.config_hash()))

    @staticmethod
    def to_msg(state: WorkspaceState, matrices, home_s: float, home_ok: bool) -> CostMatrix:
        msg = CostMatrix()
        msg.header = state.header
        msg.size = int(matrices.task_ids.shape[0])
        msg.task_ids = matrices.task_ids.astype(np.int32)
        msg.transit = np.ascontiguousarray(matrices.transit_s, np.float32).ravel()
        msg.transfer = np.ascontiguousarray(matrices.transfer_s, np.float32).ravel()
        msg.feasible = matrices.feasible.ravel().tolist()
        msg.return_home = float(home_s)
        msg.return_home_feasible = bool(home_ok)
        return msg


def main(args=None) -> int:
    return run_node(CostPredictorNode, 'cost_predictor', args,
                    startup_errors=STARTUP_ERRORS + (RuntimeError,),  # RuntimeError: a bad checkpoint
                    specs=SPECS, purpose=purpose_of(__doc__))


if __name__ == '__main__':
    sys.exit(main())
