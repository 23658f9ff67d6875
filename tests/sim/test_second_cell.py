"""The second shipped cell (two 7-axis Franka Panda, `config/cell_panda.yaml`) through the oracle,
the trajectory validator, the predictor's features and the simulator node: nothing assumes 12
joints."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from harness import wait_for

PANDA = Path(__file__).resolve().parents[2] / "src" / "dual_arm_sim" / "config" / "cell_panda.yaml"


@pytest.fixture(scope="module")
def panda():
    from dual_arm_sim.cell import Cell, load_cell_config

    cell = Cell(load_cell_config(str(PANDA)))
    yield cell
    cell.close()


@pytest.fixture(scope="module")
def carried(panda):
    """A scenario of the Panda cell and a feasible joint action where both arms take a task."""
    from dual_arm_sim.motion import MotionOracle
    from dual_arm_sim.scenario import sample_scenario

    scenario = sample_scenario(panda, 6, seed=11)
    oracle = MotionOracle(panda, scenario)
    for i in range(6):
        for j in range(6):
            if i != j and oracle.reachable(0, i) and oracle.reachable(1, j):
                plan = oracle.plan_joint_action(panda.home_q(), i, j)
                if plan.feasible:
                    return scenario, oracle, plan
    pytest.fail("no feasible two-arm joint action in the Panda scenario")


def test_the_panda_cell_is_a_7_axis_cell_of_its_own(panda):
    from dual_arm_sim.cell import load_cell_config

    assert panda.n_joints == 7 and len(panda.all_joint_names) == 14
    assert panda.all_joint_names[7] == "right_panda_joint1"
    assert panda.config.config_hash() != load_cell_config().config_hash()
    assert not panda.in_collision(panda.home_q())
    down = panda.fk(0, panda.home(0))[0]
    assert down[2] > panda.config.table.top_z_m + 0.05  # the fingertips above the table at home


def test_oracle_plans_and_the_validator_accepts_14_joint_trajectories(panda, carried):
    """The one validator (`dual_arm_sim.trajectory`): as the executor checks a planned trajectory
    and as the simulator checks one received as points."""
    from dual_arm_sim.trajectory import JointLimits, points_of, validate_planned, validate_trajectory

    _, _, plan = carried
    limits = JointLimits.from_cell(panda)
    assert len(limits.joint_names) == 14
    for motion in (plan.transit, plan.transfer):
        traj = motion.trajectory
        assert traj.positions.shape[1] == 14 and traj.velocities.shape[1] == 14
        assert motion.duration_s > 0
        validate_planned(traj, limits, traj.positions[0])
        checked = validate_trajectory(traj.joint_names, points_of(traj), limits, traj.positions[0])
        assert checked.positions.shape == traj.positions.shape
    q_end = plan.transfer.trajectory.positions[-1]
    assert np.allclose(plan.transit.trajectory.positions[-1], plan.transfer.trajectory.positions[0])
    assert panda.within_limits(0, q_end[:7]) and panda.within_limits(1, q_end[7:])


def test_predictor_features_of_a_7_axis_cell(panda, carried, tmp_path):
    """Label rows of the Panda cell, an untrained predictor built for them, and a cost matrix."""
    import torch

    from dual_arm_scheduler.learning.predictor import labels
    from dual_arm_scheduler.learning.predictor.dataset import load_dataset
    from dual_arm_scheduler.learning.predictor.inference import CostPredictor, PredictedCostModel
    from dual_arm_scheduler.learning.predictor.model import CheckpointInfo
    from dual_arm_scheduler.learning.predictor.train import TrainConfig, build_net

    settings = labels.LabelSettings(seed=3, tasks_per_scenario=3, scenarios_per_shard=1, motions_per_scenario=8,
                                    cell_config=str(PANDA))
    labels.run(settings, labels.RunOptions(out=str(tmp_path / "l"), num_shards=1, workers=1, show_progress=False))
    data, manifests = load_dataset([str(tmp_path / "l")])
    assert manifests[0]["n_joints"] == 7 and data.x.shape == (8, 4 * 7 + 9)
    net = build_net(TrainConfig(data=(str(tmp_path / "l"),), out=str(tmp_path), hidden=(16,)), manifests[0])
    p, d = CostPredictor(net, CheckpointInfo(cell_hash=manifests[0]["cell_hash"])).predict_rows(data.x)
    assert p.shape == (8,) and np.all((p >= 0) & (p <= 1)) and np.all(np.isfinite(d))
    scenario, oracle, _ = carried
    model = PredictedCostModel.from_oracle(CostPredictor(net, CheckpointInfo()), oracle, scenario)
    matrices = model.matrices(panda.home_q(), np.zeros(6, bool))
    assert matrices.transit_s.shape == (7, 7) and torch.is_tensor(net.velocity_limits)


@pytest.mark.ros
def test_simulator_node_runs_the_panda_cell(ros_process, ros_context, spin_node):
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from dual_arm_msgs.msg import WorkspaceState

    ros_process([sys.executable, "-m", "dual_arm_sim.ros.simulator", "--ros-args", "-p", f"cell_config:={PANDA}",
                 "-p", "n_tasks:=4", "-p", "seed:=2"], name="simulator")
    node = spin_node(Node("panda_test_client", context=ros_context))
    joint_states, states = [], []
    node.create_subscription(JointState, "joint_states", joint_states.append, qos_profile_sensor_data)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(WorkspaceState, "workspace/state", states.append, latched)
    assert wait_for(lambda: joint_states and states, 60.0), "the simulator never published"
    msg = joint_states[-1]
    assert len(msg.name) == 14 and len(msg.position) == 14 and msg.name[7] == "right_panda_joint1"
    arms = states[-1].arms
    assert [len(a.positions) for a in arms] == [7, 7] and len(states[-1].tasks) == 4


def test_a_rearrangement_on_the_panda_cell_executed_by_the_oracle(tmp_path):
    """`dual-arm-eval` on sets made for the Panda cell: whole rearrangements, every joint action
    planned and executed by the oracle in 14-D."""
    import json

    from dual_arm_scheduler.tools.evaluation import main

    sets = tmp_path / "sets"
    assert main(["make-sets", "--cell-config", str(PANDA), "--n", "4", "--count", "1", "--sets-dir", str(sets)]) == 0
    assert main(["run", "--cell-config", str(PANDA), "--sets-dir", str(sets), "--n", "4", "--cost-model", "euclidean",
                 "--methods", "greedy", "matching", "--loss-instances", "0", "--workers", "1",
                 "--out", str(tmp_path / "run"), "--quiet"]) == 0
    (record,) = [json.loads(line) for line in (tmp_path / "run" / "results.jsonl").read_text().splitlines()]
    for result in record["results"]:
        assert result["status"] == "ok" and result["success"] and result["cost_s"] > 0
        assert sum((a >= 0) + (b >= 0) for a, b in result["steps"]) == 4


@pytest.mark.ros
def test_the_6_joint_predictor_is_refused_on_the_panda_cell_even_with_the_override():
    import subprocess

    from dual_arm_scheduler.paths import shipped_model

    done = subprocess.run([sys.executable, "-m", "dual_arm_scheduler.ros.cost_predictor", "--ros-args",
                           "-p", f"cell_config:={PANDA}", "-p", f"model_path:={shipped_model('cost_predictor.pt')}",
                           "-p", "allow_cell_mismatch:=true"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    (line,) = [x for x in done.stderr.splitlines() if x.startswith("cost_predictor:")]
    assert "7 joints, the predictor's 6" in line and "dual-arm-calibrate" in line


@pytest.mark.ros
def test_the_panda_cell_selects_its_own_shipped_predictor(ros_process, tmp_path):
    """cell_config alone chooses the cell's models: the node loads the Panda cell's shipped predictor
    (models/cells.json), bound to that cell, and serves."""
    from dual_arm_sim.cell import load_cell_config
    from dual_arm_scheduler.paths import shipped_model

    panda_hash = load_cell_config(str(PANDA)).config_hash()
    model = shipped_model("cost_predictor.pt", panda_hash)
    assert model != shipped_model("cost_predictor.pt") and model.parent.name == "cell_panda"
    ros_process([sys.executable, "-m", "dual_arm_scheduler.ros.cost_predictor", "--ros-args",
                 "-p", f"cell_config:={PANDA}"], name="panda_predictor")
    log = tmp_path / "panda_predictor.log"
    assert wait_for(lambda: "ready" in log.read_text(), 120), log.read_text()
    assert f"{model}, cell {panda_hash}" in log.read_text()


def test_the_panda_cell_has_its_own_allocator_bound_to_it():
    """The cell's fine-tuned allocator ships beside its predictor and names the cell it was
    trained on, so a scheduler on that cell picks it and warns of nothing."""
    from dual_arm_sim.cell import load_cell_config
    from dual_arm_scheduler.learning.allocator.policy import load_policy
    from dual_arm_scheduler.methods.rl import allocator_cell_warning
    from dual_arm_scheduler.paths import shipped_model

    panda_hash = load_cell_config(str(PANDA)).config_hash()
    model = shipped_model("allocator.pt", panda_hash)
    assert model.parent.name == "cell_panda" and (model.parent / "allocator.md").is_file()
    _, meta = load_policy(model)
    assert meta["cell_hash"] == panda_hash and meta["init_from"].endswith("models/allocator.pt")
    assert allocator_cell_warning(str(model), panda_hash) is None
    assert allocator_cell_warning(str(shipped_model("allocator.pt")), panda_hash)   # the default one warns
