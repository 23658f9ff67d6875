"""PredictCostTables messages <-> core cost tables (`core/table_costs.py`), for both sides.

The cost_predictor fills responses with `fill_scenario` / `fill_transit`; the scheduler reads them
with `scenario_tables_from` and asks for transit costs through `ServiceTransitSource`. Nothing
here imports the simulator or PyBullet: the scheduler process must not need a physics engine.
"""
from __future__ import annotations

import array
from typing import Callable

import numpy as np

from dual_arm_msgs.srv import PredictCostTables
from dual_arm_scheduler.core.problem import RearrangementInstance
from dual_arm_scheduler.core.table_costs import ScenarioTables

Call = Callable[[PredictCostTables.Request], PredictCostTables.Response]
# how a predictor's refusal of a scenario key begins (it restarted, or evicted the scenario)
UNKNOWN_SCENARIO_KEY = 'unknown scenario key'


def _packed(values, typecode: str) -> array.array:
    """A numeric sequence field's value: the generated message setter stores an array.array of its
    type as is, but checks a numpy array element by element (4.7 ms against 0.1 ms for one n = 40
    request of 20 transit matrices)."""
    dtype = {'i': np.int32, 'f': np.float32, 'd': np.float64}[typecode]
    return array.array(typecode, np.ascontiguousarray(values, dtype).tobytes())


def _bools(values) -> np.ndarray:
    """A bool[] field (a list of Python bools) as a numpy array: through bytes, 2.5x faster than
    np.asarray on the list."""
    return np.frombuffer(bytes(values), np.uint8).astype(bool)


def fill_scenario(response: PredictCostTables.Response, tables: ScenarioTables) -> None:
    """Write the state-independent tables (and their instance) into a response."""
    inst, n = tables.instance, tables.n
    response.n, response.n_joints = n, int(tables.location_q.shape[-1])
    response.task_ids = _packed(inst.task_ids, 'i')
    response.pick = _packed(inst.pick, 'd')
    response.place = _packed(inst.place, 'd')
    response.size = _packed(inst.size_m, 'd')
    response.instance_reachable = np.asarray(inst.reachable, bool).ravel().tolist()
    response.reachable = np.asarray(tables.reachable, bool).ravel().tolist()
    response.ee_pos = _packed(inst.ee_pos, 'd')
    response.ee_euler = _packed(inst.ee_euler, 'd')
    response.safety_distance_m = float(inst.safety_distance_m)
    response.location_q = _packed(tables.location_q, 'd')
    response.transfer = _packed(tables.transfer_s, 'f')
    response.transfer_ok = tables.transfer_ok.ravel().tolist()
    response.idle_transfer = _packed(tables.idle_transfer_s, 'f')
    response.idle_transfer_ok = tables.idle_transfer_ok.ravel().tolist()
    response.return_home = _packed(tables.home_s, 'f')
    response.return_home_ok = tables.home_ok.ravel().tolist()


def _array(values, dtype, shape: tuple[int, ...], name: str) -> np.ndarray:
    a = _bools(values) if dtype is bool else np.asarray(values, dtype)
    if a.size != int(np.prod(shape)):
        raise ValueError(f'cost tables: {name} has {a.size} values, expected {int(np.prod(shape))}')
    return a.reshape(shape)


def scenario_tables_from(response: PredictCostTables.Response) -> ScenarioTables:
    """The ScenarioTables of a response to an include_scenario request; ValueError if malformed."""
    n, j = int(response.n), int(response.n_joints)
    if n < 1 or j < 1:
        raise ValueError(f'cost tables: n = {n}, n_joints = {j}')
    n1 = n + 1
    instance = RearrangementInstance(
        pick=_array(response.pick, float, (n, 4), 'pick'), place=_array(response.place, float, (n, 4), 'place'),
        size_m=_array(response.size, float, (n, 3), 'size'),
        reachable=_array(response.instance_reachable, bool, (2, n), 'instance_reachable'),
        ee_pos=_array(response.ee_pos, float, (2, n1, 3), 'ee_pos'),
        ee_euler=_array(response.ee_euler, float, (2, n1, 3), 'ee_euler'),
        safety_distance_m=float(response.safety_distance_m),
        task_ids=tuple(int(t) for t in _array(response.task_ids, np.int64, (n,), 'task_ids')))
    f32 = np.float32
    return ScenarioTables(
        instance=instance, reachable=_array(response.reachable, bool, (2, n), 'reachable'),
        location_q=_array(response.location_q, float, (2, n1, j), 'location_q'),
        transfer_s=_array(response.transfer, f32, (n, n), 'transfer'),
        transfer_ok=_array(response.transfer_ok, bool, (n, n), 'transfer_ok'),
        idle_transfer_s=_array(response.idle_transfer, f32, (2, n1, n), 'idle_transfer'),
        idle_transfer_ok=_array(response.idle_transfer_ok, bool, (2, n1, n), 'idle_transfer_ok'),
        home_s=_array(response.return_home, f32, (n1, n1), 'return_home'),
        home_ok=_array(response.return_home_ok, bool, (n1, n1), 'return_home_ok'))


def fill_transit(response: PredictCostTables.Response, source, request: PredictCostTables.Request) -> None:
    """Answer the request's location pairs and cells from `source` (a `table_costs.TransitSource`)."""
    if len(request.pair_left) != len(request.pair_right):
        raise ValueError(f'{len(request.pair_left)} left and {len(request.pair_right)} right pair locations')
    cells = (request.cell_left_loc, request.cell_right_loc, request.cell_left, request.cell_right)
    if len({len(c) for c in cells}) != 1:
        raise ValueError(f'cell arrays of unequal lengths {[len(c) for c in cells]}')
    if len(request.pair_left):
        dur, ok = source.transit_tables(np.asarray(request.pair_left, np.int64),
                                        np.asarray(request.pair_right, np.int64))
        response.transit = _packed(dur, 'f')
        response.transit_ok = np.asarray(ok, bool).ravel().tolist()
    if len(request.cell_left):
        dur, ok = source.transit_cells(*(np.asarray(c, np.int64) for c in cells))
        response.cell_transit = _packed(dur, 'f')
        response.cell_transit_ok = np.asarray(ok, bool).tolist()


class ServiceTransitSource:
    """`table_costs.TransitSource` over the cost_predictor's PredictCostTables service.

    `call(request) -> response` does the round trip (the node waits on a future); a failed
    response raises `TableRequestError` with the predictor's message. The first request carries
    the workspace state; the later ones carry the scenario key its answer gave, which spares both
    sides converting and validating the whole state again (a third of a round trip at n = 40). A
    predictor that does not know the key (it restarted) gets the state again.
    """

    def __init__(self, call: Call, state, n: int) -> None:
        self.call, self.state, self.n = call, state, int(n)
        self.cell_hash = ''   # the predictor's cell, from its scenario answer
        self.scenario_key = ''

    def _request(self, **fields) -> PredictCostTables.Response:
        if self.scenario_key:
            response = self.call(PredictCostTables.Request(scenario_key=self.scenario_key, **fields))
            if response.success or not response.message.startswith(UNKNOWN_SCENARIO_KEY):
                return self._checked(response)
        response = self._checked(self.call(PredictCostTables.Request(state=self.state, **fields)))
        self.scenario_key = response.scenario_key
        return response

    @staticmethod
    def _checked(response: PredictCostTables.Response) -> PredictCostTables.Response:
        if not response.success:
            raise TableRequestError(f'cost predictor: {response.message}')
        return response

    def key(self) -> str:
        """The predictor's key of this scenario (one small round trip): it names the scenario and
        the predictor process, so a plan can reuse the tables an earlier plan fetched."""
        return self._request().scenario_key

    def scenario_tables(self) -> ScenarioTables:
        response = self._request(include_scenario=True)
        self.cell_hash = response.cell_hash
        return scenario_tables_from(response)

    def transit_tables(self, loc_left: np.ndarray, loc_right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = self._request(pair_left=_packed(loc_left, 'i'), pair_right=_packed(loc_right, 'i'))
        shape = (len(loc_left), self.n + 1, self.n + 1)
        return _array(r.transit, np.float32, shape, 'transit'), _array(r.transit_ok, bool, shape, 'transit_ok')

    def transit_cells(self, loc_left, loc_right, left_cell, right_cell) -> tuple[np.ndarray, np.ndarray]:
        r = self._request(cell_left_loc=_packed(loc_left, 'i'), cell_right_loc=_packed(loc_right, 'i'),
                          cell_left=_packed(left_cell, 'i'), cell_right=_packed(right_cell, 'i'))
        m = (len(left_cell),)
        return _array(r.cell_transit, np.float32, m, 'cell_transit'), _array(r.cell_transit_ok, bool, m, 'cell_transit_ok')


class TableRequestError(ValueError):
    """The cost predictor refused a tables request, or could not be reached; the message says why."""
