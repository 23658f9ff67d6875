"""Scenarios: deterministic sampling, geometric guarantees, JSON round trip, validation errors."""

import dataclasses
import json
import math

import pytest

from dual_arm_sim.scenario import FOOTPRINT_CLEARANCE_M, SCHEMA_VERSION, BoxPose, Scenario, ScenarioError, Task, \
    arms_reaching, footprints_overlap, load_scenario, sample_scenario, save_scenario, \
    scenario_from_dict, scenario_to_dict, validate_scenario

SIZE = (0.04, 0.04, 0.04)


def test_sampling_is_deterministic_by_seed(cell, scenario):
    again = sample_scenario(cell, 8, seed=11)
    assert again == scenario
    other = sample_scenario(cell, 8, seed=12)
    assert other != scenario
    assert scenario.n == 8 and scenario.seed == 11
    assert scenario.cell_hash == cell.config.config_hash()


def test_sampled_footprints_disjoint_and_tasks_reachable(cell, scenario):
    poses = [p for t in scenario.tasks for p in (t.pick, t.place)]
    for a in range(len(poses)):
        for b in range(a + 1, len(poses)):
            assert not footprints_overlap(poses[a], SIZE, poses[b], SIZE)
    for task in scenario.tasks:
        assert arms_reaching(cell, task), f"task {task.id} reachable by some arm"
        assert task.pick.z == pytest.approx(cell.config.table.top_z_m + 0.5 * SIZE[2])
    validate_scenario(scenario, cell)


def test_crowded_region_falls_back_to_the_dense_layout(cell):
    """n = 60 (120 footprints) jams uniform sampling on the default region; the jittered grid
    still gives disjoint footprints with the clearance, reachable tasks, deterministically."""
    crowded = sample_scenario(cell, 60, seed=5)
    assert crowded.n == 60 and crowded == sample_scenario(cell, 60, seed=5)
    poses = [p for t in crowded.tasks for p in (t.pick, t.place)]
    for a in range(len(poses)):
        for b in range(a + 1, len(poses)):
            assert not footprints_overlap(poses[a], SIZE, poses[b], SIZE, FOOTPRINT_CLEARANCE_M)
    assert all(-math.pi <= p.yaw_rad <= math.pi for p in poses)
    validate_scenario(crowded, cell)
    with pytest.raises(ScenarioError, match="too many boxes for the region"):
        sample_scenario(cell, 80, seed=5)  # 160 footprints: more than the grid's cells


def test_json_round_trip(tmp_path, scenario):
    path = tmp_path / "s.json"
    save_scenario(scenario, str(path))
    assert json.loads(path.read_text())["schema_version"] == SCHEMA_VERSION
    assert load_scenario(str(path)) == scenario


def test_footprint_overlap_uses_rotation():
    a = BoxPose(0.0, 0.0, 0.02, 0.0)
    # 4.4 cm apart: axis-aligned squares do not touch, a 45-degree one reaches 2.8 cm out
    assert not footprints_overlap(a, SIZE, BoxPose(0.044, 0.0, 0.02, 0.0), SIZE)
    assert footprints_overlap(a, SIZE, BoxPose(0.044, 0.0, 0.02, math.pi / 4), SIZE)


def _task(i, pick, place):
    return Task(id=i, pick=BoxPose(*pick), place=BoxPose(*place), size_m=SIZE)


def _with(scenario, index, **changes):
    tasks = list(scenario.tasks)
    tasks[index] = dataclasses.replace(tasks[index], **changes)
    return dataclasses.replace(scenario, tasks=tuple(tasks))


def test_rejects_empty():
    with pytest.raises(ScenarioError, match="no tasks"):
        validate_scenario(Scenario(tasks=(), seed=None, cell_hash=""))


def test_rejects_n_zero_when_sampling(cell):
    with pytest.raises(ScenarioError, match="n >= 1"):
        sample_scenario(cell, 0, seed=1)


def test_rejects_overlap_naming_both_tasks(scenario):
    t0 = scenario.tasks[0]
    bad = _with(scenario, 3, place=dataclasses.replace(t0.pick, x=t0.pick.x + 0.01))
    with pytest.raises(ScenarioError, match=r"task 0 \(id 0\) pick overlaps task 3 \(id 3\) place"):
        validate_scenario(bad)


def test_rejects_nan_naming_the_task(scenario):
    bad = _with(scenario, 2, pick=dataclasses.replace(scenario.tasks[2].pick, yaw_rad=math.nan))
    with pytest.raises(ScenarioError, match=r"task 2 \(id 2\) pick.yaw_rad"):
        validate_scenario(bad)


def test_rejects_nan_in_json_file(tmp_path, scenario):
    d = scenario_to_dict(scenario)
    d["tasks"][1]["place"]["x"] = float("nan")
    path = tmp_path / "nan.json"
    path.write_text(json.dumps(d))          # Python writes NaN as a bare literal
    with pytest.raises(ScenarioError, match=r"task 1 \(id 1\) place.x"):
        load_scenario(str(path))


def test_rejects_unknown_fields(scenario):
    d = scenario_to_dict(scenario)
    d["colour"] = "red"
    with pytest.raises(ScenarioError, match=r"scenario has unknown fields \['colour'\]"):
        scenario_from_dict(d)
    d = scenario_to_dict(scenario)
    d["tasks"][4]["weight"] = 1.0
    with pytest.raises(ScenarioError, match=r"task 4 has unknown fields \['weight'\]"):
        scenario_from_dict(d)
    d = scenario_to_dict(scenario)
    d["tasks"][5]["pick"]["roll"] = 0.0
    with pytest.raises(ScenarioError, match=r"task 5 \(id 5\) pick has unknown fields"):
        scenario_from_dict(d)


def test_rejects_other_schema_version(scenario):
    d = scenario_to_dict(scenario)
    d["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(ScenarioError, match="schema_version"):
        scenario_from_dict(d)


def test_rejects_duplicate_id(scenario):
    bad = _with(scenario, 6, id=scenario.tasks[1].id)
    with pytest.raises(ScenarioError, match=r"task 6 \(id 1\) repeats an id"):
        validate_scenario(bad)


def test_rejects_unreachable_task(cell):
    far = Scenario(tasks=(_task(0, (0.0, 0.1, 0.02, 0.0), (0.0, -0.1, 0.02, 0.0)),
                          _task(7, (0.0, 0.3, 0.02, 0.0), (2.0, 0.0, 0.02, 0.0))),
                   seed=None, cell_hash=cell.config.config_hash())
    validate_scenario(far)                       # structurally fine
    with pytest.raises(ScenarioError, match=r"task 1 \(id 7\) is unreachable"):
        validate_scenario(far, cell)


def test_rejects_box_not_on_table(cell, scenario):
    bad = _with(scenario, 0, pick=dataclasses.replace(scenario.tasks[0].pick, z=0.3))
    with pytest.raises(ScenarioError, match=r"task 0 \(id 0\) pick does not rest on the table"):
        validate_scenario(bad, cell)
