"""cost_predictor: the cooperative cost matrix of a workspace state, from the learned predictor.

Service `cost_predictor/predict_costs` (PredictCosts): WorkspaceState in, CostMatrix out, in
milliseconds and without motion planning. IK of a scenario's tasks is computed once and cached
(keyed by the tasks' geometry), so only the first request of a scenario pays for it. A bad state is
answered with `success = false` and a message; the node keeps serving.
"""
from __future__ import annotations

import gc
import sys
import time

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node

from dual_arm_sim.ros.guards import guards_of
from dual_arm_sim.ros.main import STARTUP_ERRORS, run_node
from dual_arm_msgs.msg import CostMatrix, ObjectTask, WorkspaceState
from dual_arm_msgs.srv import PredictCosts
from dual_arm_scheduler.core.validation import WorkspaceRules
from dual_arm_scheduler.ros.conversions import validated_snapshot
from dual_arm_scheduler.paths import shipped_model
from dual_arm_scheduler.learning.cell_binding import check_predictor_cell
from dual_arm_scheduler.learning.predictor.inference import (CostPredictor, InferenceInputError,
                                                    PredictedCostModel)
from dual_arm_sim.cell import Cell, load_cell_config
from dual_arm_sim.motion import MotionOracle

_GEOMETRY_CACHE_SIZE = 8


class CostPredictorNode(Node):
    def __init__(self):
        super().__init__('cost_predictor')
        self.declare_parameter('model_path', '', ParameterDescriptor(
            description="predictor checkpoint ('' = the shipped models/cost_predictor.pt)", read_only=True))
        self.declare_parameter('cell_config', '', ParameterDescriptor(
            description="cell YAML ('' = dual_arm_sim's config/cell.yaml)", read_only=True))
        self.declare_parameter('max_tasks', 40, ParameterDescriptor(
            description='largest number of tasks a request may hold (1..200)'))
        self.declare_parameter('torch_threads', 1, ParameterDescriptor(
            description='torch intra-op threads for inference', read_only=True))
        self.declare_parameter('precision', 'auto', ParameterDescriptor(
            description="MLP matrix-product dtype: 'auto' (bfloat16 where the CPU has it natively), "
                        "'float32' or 'bfloat16'", read_only=True))
        self.declare_parameter('feasibility_threshold', 0.5, ParameterDescriptor(
            description='predicted feasibility probability above which a motion counts as feasible',
            read_only=True))
        self.declare_parameter('allow_cell_mismatch', False, ParameterDescriptor(
            description='serve a predictor trained for another cell (experts: its costs may be wrong)',
            read_only=True))
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.max_tasks = int(self.get_parameter('max_tasks').value)
        if not 1 <= self.max_tasks <= 200:   # the set-parameters callback does not see start-up values
            raise ValueError(f'max_tasks must be in 1..200, got {self.max_tasks}')
        self.predictor = self.load_predictor(
            self.get_parameter('model_path').value or str(shipped_model('cost_predictor.pt')))
        self.cell = Cell(load_cell_config(self.get_parameter('cell_config').value or None))
        self.check_cell()
        self._models: dict[tuple, PredictedCostModel] = {}
        self.service = self.create_service(PredictCosts, 'cost_predictor/predict_costs', guards_of(self).service(
            self.on_predict, 'cost_predictor/predict_costs'))
        # Startup objects (torch, the model, the cell) are frozen out of the cyclic GC: a full
        # collection would traverse them all and add tens of ms to an unlucky request.
        gc.freeze()
        self.get_logger().info(f'ready (inference in {self.predictor.precision})')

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
            self.get_parameter('model_path').value or shipped_model('cost_predictor.pt'),
            self.predictor.info.cell_hash, self.cell.config.config_hash(),
            self.get_parameter('cell_config').value or None,
            bool(self.get_parameter('allow_cell_mismatch').value),
            joints=(self.predictor.net.config.n_joints, self.cell.n_joints))
        if warning:
            self.get_logger().warning(warning)

    def destroy_node(self) -> None:
        gc.unfreeze()  # let the startup objects be freed at exit again
        super().destroy_node()

    def on_set_parameters(self, params) -> SetParametersResult:
        for param in params:
            if param.name == 'max_tasks':
                if not 1 <= int(param.value) <= 200:
                    return SetParametersResult(successful=False, reason='max_tasks must be in 1..200')
                self.max_tasks = int(param.value)
        return SetParametersResult(successful=True)

    def on_predict(self, request: PredictCosts.Request, response: PredictCosts.Response):
        t0 = time.perf_counter()
        try:
            response.matrix = self.predict(request.state)
        except (InferenceInputError, ValueError, KeyError) as error:
            response.success = False
            response.message = str(error)
            self.get_logger().warning(f'predict_costs rejected: {error}')
            return response
        response.success = True
        response.message = ''
        self.get_logger().debug(f'predict_costs: n={response.matrix.size - 1} '
                                f'in {1e3 * (time.perf_counter() - t0):.1f} ms')
        return response

    def predict(self, state: WorkspaceState) -> CostMatrix:
        snapshot = validated_snapshot(state, WorkspaceRules.from_cell(self.cell, self.max_tasks))
        model = self.model_for(snapshot)
        q = snapshot.configuration(self.cell.all_joint_names)
        unavailable = np.array([s != ObjectTask.PENDING for s in snapshot.status], bool)
        matrices = model.matrices(q, unavailable)
        home_s, home_ok = model.return_home(*snapshot.location_indices())
        return self.to_msg(state, matrices, home_s, home_ok)

    def model_for(self, snapshot) -> PredictedCostModel:
        """The cost model of this scenario's geometry (IK once per scenario, LRU-cached)."""
        key = tuple((t.id, t.pick, t.place, t.size_m) for t in snapshot.tasks)
        if key not in self._models:
            scenario = snapshot.scenario(self.cell.config.config_hash())
            oracle = MotionOracle(self.cell, scenario)
            self._models[key] = PredictedCostModel.from_oracle(self.predictor, oracle, scenario)
            while len(self._models) > _GEOMETRY_CACHE_SIZE:
                self._models.pop(next(iter(self._models)))
        return self._models[key]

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
                    startup_errors=STARTUP_ERRORS + (RuntimeError,))  # RuntimeError: a bad checkpoint


if __name__ == '__main__':
    sys.exit(main())
