"""Training instances for the allocator: rearrangement instances paired with the cost model to train on.

Two sources, chosen by name (``--costs`` of the PPO CLI):

- ``synthetic``: box poses sampled uniformly in the cell's box region (no IK, no motion planner), with
  a Cartesian ``EuclideanCostModel`` (each fingertip on a straight line at nominal speed, the slower
  arm setting the pace). Cheap enough to draw fresh instances every iteration; used to pre-train and
  whenever nothing better is available.
- ``predicted``: scenarios of ``dual_arm_sim.scenario`` with the oracle's IK for reachability and the
  learned ``PredictedCostModel`` (``predictor/inference.py``), the costs the allocator plans on in the
  product. Expensive per instance (the environment tabulates (n+1)^4 cells), so PPO keeps a pool.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from dual_arm_scheduler.core.costs import CostModel, EuclideanConfig, EuclideanCostModel
from dual_arm_scheduler.core.problem import RearrangementInstance, wrap_angle
from dual_arm_sim.rules import SAFETY_DISTANCE_M

#: Nominal fingertip speed and acceleration of the synthetic Cartesian model (m/s, m/s^2): about what
#: the xArm6 reaches over table-top distances at its configured limits.
SYNTHETIC_SPEED_M_S = 0.6
SYNTHETIC_ACCEL_M_S2 = 1.5


@dataclass(frozen=True)
class SyntheticCell:
    """The geometry the synthetic source needs: box region, home fingertip positions, box size."""

    x_range_m: tuple[float, float] = (-0.25, 0.25)
    y_range_m: tuple[float, float] = (-0.35, 0.35)
    home_ee_pos: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (-0.2004, 0.0, 0.3575), (0.2004, 0.0, 0.3575))
    box_size_m: tuple[float, float, float] = (0.05, 0.05, 0.05)
    approach_height_m: float = 0.05
    safety_distance_m: float = SAFETY_DISTANCE_M
    min_separation_m: float = 0.075
    """Box centres of the starts (and of the targets) are at least this far apart: boxes never overlap."""

    @classmethod
    def from_cell_config(cls, config) -> "SyntheticCell":
        """Read the box region, sizes and home fingertip positions from a ``dual_arm_sim`` cell."""
        from dual_arm_sim.cell import Cell

        cell = Cell(config)
        try:
            home = tuple(tuple(float(v) for v in cell.fk(a, cell.home(a))[0]) for a in (0, 1))
        finally:
            cell.close()
        r = config.box_region
        return cls((r.x_min, r.x_max), (r.y_min, r.y_max), home, tuple(config.box_size_m),
                   float(config.approach_height_m), float(config.safety_distance_m))


def _sample_points(rng: np.random.Generator, n: int, cell: SyntheticCell, avoid: np.ndarray | None = None,
                   max_tries: int = 10_000) -> np.ndarray:
    """n points in the box region, pairwise >= min_separation_m apart and apart from ``avoid``."""
    pts: list[np.ndarray] = []
    others = [] if avoid is None else list(avoid)
    for _ in range(max_tries):
        if len(pts) == n:
            return np.stack(pts)
        p = np.array([rng.uniform(*cell.x_range_m), rng.uniform(*cell.y_range_m)])
        if all(np.linalg.norm(p - q) >= cell.min_separation_m for q in pts + others):
            pts.append(p)
    raise ValueError(f"could not place {n} boxes {cell.min_separation_m} m apart in the box region")


def synthetic_instance(n: int, seed: int, cell: SyntheticCell = SyntheticCell()
                       ) -> tuple[RearrangementInstance, CostModel]:
    """One synthetic instance (starts and targets never overlap) and its Cartesian Euclidean costs."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    picks = _sample_points(rng, n, cell)
    places = _sample_points(rng, n, cell, avoid=picks)
    half_h = cell.box_size_m[2] / 2
    yaw = rng.uniform(-np.pi, np.pi, size=(2, n))  # as dual_arm_sim.scenario samples yaws
    pick = np.column_stack([picks, np.full(n, half_h), yaw[0]])
    place = np.column_stack([places, np.full(n, half_h), yaw[1]])
    home = np.asarray(cell.home_ee_pos, float)
    geo = RearrangementInstance.from_arrays(
        pick, place, home, size_m=np.tile(cell.box_size_m, (n, 1)),
        approach_height_m=cell.approach_height_m, safety_distance_m=cell.safety_distance_m)
    # Home orientations as the real cell's FK gives them: both fingertips point down, the right
    # arm (turned by pi about z) with yaw pi; from_arrays would give both yaw 0.
    ee_euler = geo.ee_euler.copy()
    ee_euler[1, n, 2] = wrap_angle(np.pi)
    inst = RearrangementInstance(geo.pick, geo.place, geo.size_m, geo.reachable, geo.ee_pos, ee_euler,
                                 geo.safety_distance_m)
    lift = half_h * 2 + cell.approach_height_m
    pre_g = np.broadcast_to(pick[:, :3] + [0, 0, lift], (2, n, 3))
    pre_p = np.broadcast_to(place[:, :3] + [0, 0, lift], (2, n, 3))
    model = EuclideanCostModel(home, pre_g, pre_p, config=EuclideanConfig(
        metric="cartesian", max_speed=SYNTHETIC_SPEED_M_S, max_accel=SYNTHETIC_ACCEL_M_S2))
    return inst, model


InstanceSource = Callable[[int, int], tuple[RearrangementInstance, CostModel]]


def predicted_instance_source(predictor_path: str | None = None, cell_config: str | None = None,
                              allow_cell_mismatch: bool = False) -> InstanceSource:
    """Scenarios of the cell ``cell_config`` (default: the package's) with the learned cost model:
    ``(n, seed) -> (instance, model)``. The predictor must have been trained for that cell
    (``learning.cell_binding``; CellMismatchError otherwise).

    Reachability comes from the oracle's IK (computed once per task); no motion is planned. Imports
    lazily: the predictor and the motion oracle are other modules' work and heavy to load.
    """
    import warnings

    from dual_arm_sim.cell import Cell, load_cell_config
    from dual_arm_sim.motion import MotionOracle, OracleConfig
    from dual_arm_sim.scenario import sample_scenario

    from dual_arm_scheduler.learning.cell_binding import check_predictor_cell
    from dual_arm_scheduler.paths import shipped_model
    from dual_arm_scheduler.learning.predictor.inference import CostPredictor, PredictedCostModel

    cell = Cell(load_cell_config(cell_config))
    path = predictor_path or shipped_model("cost_predictor.pt")
    predictor = CostPredictor.load(path)
    warning = check_predictor_cell(path, predictor.info.cell_hash, cell.config.config_hash(), cell_config,
                                   allow_cell_mismatch)
    if warning:
        warnings.warn(warning)

    def make(n: int, seed: int) -> tuple[RearrangementInstance, CostModel]:
        scenario = sample_scenario(cell, n, seed)
        oracle = MotionOracle(cell, scenario, OracleConfig(build_trajectories=False))
        model = PredictedCostModel.from_oracle(predictor, oracle)
        return RearrangementInstance.from_scenario(scenario, cell, oracle), model

    return make


def instance_source(name: str, predictor_path: str | None = None, cell_config: str | None = None) -> InstanceSource:
    """The instance source called ``name`` ('synthetic' or 'predicted') on the cell ``cell_config``
    (default: the package's)."""
    if name == "synthetic":
        if cell_config is None:
            return lambda n, seed: synthetic_instance(n, seed)
        from dual_arm_sim.cell import load_cell_config

        geometry = SyntheticCell.from_cell_config(load_cell_config(cell_config))
        return lambda n, seed: synthetic_instance(n, seed, geometry)
    if name == "predicted":
        return predicted_instance_source(predictor_path, cell_config)
    raise ValueError(f"unknown cost source {name!r}: expected 'synthetic' or 'predicted'")
