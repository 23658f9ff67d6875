"""Every model is bound to its cell: a predictor trained for another cell is refused at every
loading point (nodes and CLIs) with one line naming both hashes and the calibrate command; the
override warns; the RL allocator is allowed across cells with a warning."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from cell_configs import write_closer_cell
from harness import wait_for

from dual_arm_scheduler.learning.cell_binding import (CellMismatchError, allocator_cell_hash, check_allocator_cell,
                                                      check_predictor_cell)


@pytest.fixture(scope="module")
def closer_cell(tmp_path_factory):
    """The default cell with the arm bases 10 cm closer together (everything else the same)."""
    from dual_arm_sim.cell import load_cell_config

    path = write_closer_cell(tmp_path_factory.mktemp("cell"))
    return path, load_cell_config(str(path)).config_hash(), load_cell_config().config_hash()


def _shipped_predictor_hash() -> str:
    from dual_arm_scheduler.learning.predictor.model import load_checkpoint
    from dual_arm_scheduler.paths import shipped_model

    return load_checkpoint(shipped_model("cost_predictor.pt"))[1].cell_hash


def test_the_check_refuses_names_both_and_the_fix():
    assert check_predictor_cell("m.pt", "aaaa", "aaaa") is None
    with pytest.raises(CellMismatchError) as error:
        check_predictor_cell("m.pt", "aaaa", "bbbb", "my_cell.yaml")
    line = str(error.value)
    assert "\n" not in line and "aaaa" in line and "bbbb" in line
    assert "dual-arm-calibrate --cell-config my_cell.yaml" in line
    with pytest.raises(CellMismatchError, match="unrecorded cell"):
        check_predictor_cell("m.pt", "", "bbbb")
    warning = check_predictor_cell("m.pt", "aaaa", "bbbb", allow_mismatch=True, joints=(6, 6))
    assert "aaaa" in warning and "bbbb" in warning and "allow_cell_mismatch" in warning
    with pytest.raises(CellMismatchError, match="7 joints, the predictor's 6"):   # no override helps
        check_predictor_cell("m.pt", "aaaa", "bbbb", allow_mismatch=True, joints=(6, 7))


def test_shipped_models_are_bound_to_the_default_cell(closer_cell):
    from dual_arm_scheduler.methods.rl import allocator_cell_warning

    _, closer_hash, default_hash = closer_cell
    assert _shipped_predictor_hash() == default_hash
    assert allocator_cell_warning(None, default_hash) is None
    warning = allocator_cell_warning(None, closer_hash)
    assert default_hash in warning and closer_hash in warning and "used anyway" in warning
    assert allocator_cell_hash({"cell_hash": "cccc"}) == "cccc"
    assert allocator_cell_hash({"costs": "predicted", "predictor_path": "elsewhere.pt"}) == ""
    assert "unrecorded" in check_allocator_cell("a.pt", {}, default_hash)


def test_allocator_instances_refuse_a_predictor_of_another_cell(closer_cell):
    from dual_arm_scheduler.learning.allocator.instances import predicted_instance_source

    path, closer_hash, default_hash = closer_cell
    with pytest.raises(CellMismatchError, match=f"{default_hash}.*{closer_hash}"):
        predicted_instance_source(cell_config=str(path))


def test_eval_refuses_the_predictor_and_foreign_sets(closer_cell, tmp_path, capsys):
    from dual_arm_scheduler.tools.evaluation import main

    path, closer_hash, default_hash = closer_cell
    sets = tmp_path / "sets"
    assert main(["make-sets", "--n", "3", "--count", "2", "--sets-dir", str(sets), "--cell-config", str(path)]) == 0
    capsys.readouterr()
    # the default predictor on the closer cell
    assert main(["run", "--n", "3", "--sets-dir", str(sets), "--cell-config", str(path), "--methods", "greedy",
                 "--out", str(tmp_path / "a"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and default_hash in err and closer_hash in err
    assert "dual-arm-calibrate" in err
    # the closer cell's sets in the default cell: the advice names the options that help
    assert main(["run", "--n", "3", "--sets-dir", str(sets), "--cost-model", "euclidean", "--methods", "greedy",
                 "--out", str(tmp_path / "b"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "make-sets" in err and "--sets-dir" in err and "--cell-config" in err
    assert "rebuild it from its seeds" not in err


def test_eval_runs_a_non_default_cell_in_its_workers(closer_cell, tmp_path):
    from dual_arm_scheduler.tools.evaluation import main

    path, closer_hash, _ = closer_cell
    sets = tmp_path / "sets"
    assert main(["make-sets", "--n", "3", "--count", "2", "--sets-dir", str(sets), "--cell-config", str(path)]) == 0
    out = tmp_path / "run"
    assert main(["run", "--n", "3", "--sets-dir", str(sets), "--cell-config", str(path), "--cost-model",
                 "euclidean", "--methods", "greedy", "--loss-instances", "0", "--workers", "2",
                 "--out", str(out), "--quiet"]) == 0
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(records) == 2
    assert {r["cell_hash"] for r in records} == {closer_hash}  # what each pool worker built
    assert all(r["results"][0]["status"] == "ok" for r in records)
    report = (out / "report.md").read_text()
    assert f"Cell config hash `{closer_hash}`" in report and str(sets) in report


def test_make_sets_with_an_impossible_n_is_one_line(tmp_path, capsys):
    from dual_arm_scheduler.tools.evaluation import main

    assert main(["make-sets", "--n", "0", "--count", "1", "--sets-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "n = 0" in err
    assert main(["make-sets", "--n", "200", "--count", "1", "--sets-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "n = 200" in err and "too many boxes" in err
    assert main(["make-sets", "--n", "3", "--count", "0", "--sets-dir", str(tmp_path)]) == 2
    assert "--count" in capsys.readouterr().err


def test_predictor_report_refuses_labels_of_another_cell(closer_cell, tmp_path, capsys):
    from dual_arm_scheduler.learning.predictor import labels, report
    from dual_arm_scheduler.paths import shipped_model

    path, closer_hash, default_hash = closer_cell
    data = tmp_path / "labels"
    assert labels.main(["--out", str(data), "--seed", "7", "--num-motions", "10", "--tasks-per-scenario", "3",
                        "--scenarios-per-shard", "1", "--motions-per-scenario", "10", "--cell-config", str(path),
                        "--workers", "1", "--no-progress"]) == 0
    capsys.readouterr()
    assert report.main(["--model", str(shipped_model("cost_predictor.pt")), "--test", str(data)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and default_hash in err and closer_hash in err
    assert report.main(["--model", str(shipped_model("cost_predictor.pt")), "--test", str(data),
                        "--cell-config", str(path), "--allow-cell-mismatch"]) == 0
    assert "used anyway" in capsys.readouterr().err


def _node(module: str, *params: str) -> list[str]:
    return [sys.executable, "-m", module, "--ros-args", *(x for p in params for x in ("-p", p))]


@pytest.mark.ros
def test_cost_predictor_node_refuses_another_cell(closer_cell, ros_process, tmp_path):
    path, closer_hash, default_hash = closer_cell
    done = subprocess.run(_node("dual_arm_scheduler.ros.cost_predictor", f"cell_config:={path}"),
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    lines = [line for line in done.stderr.splitlines() if line.startswith("cost_predictor:")]
    assert len(lines) == 1 and default_hash in lines[0] and closer_hash in lines[0]
    assert "dual-arm-calibrate" in lines[0]
    # the expert override starts, with a warning
    ros_process(_node("dual_arm_scheduler.ros.cost_predictor", f"cell_config:={path}", "allow_cell_mismatch:=true"),
                name="overridden")
    log = tmp_path / "overridden.log"
    assert wait_for(lambda: "ready" in log.read_text(), 120), log.read_text()
    assert "used anyway (allow_cell_mismatch)" in log.read_text()


@pytest.mark.ros
def test_scheduler_warns_once_about_an_allocator_of_another_cell(closer_cell):
    """The scheduler node in the closer cell (its hash comes with the cost predictor's tables): loading
    the shipped allocator logs the warning with both hashes, once per checkpoint; a classical method
    loads nothing and warns nothing."""
    import rclpy

    from dual_arm_scheduler.ros.scheduler import SchedulerNode

    path, closer_hash, default_hash = closer_cell
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    try:
        node = SchedulerNode(context=context)
        warnings: list[str] = []
        logger = node.get_logger()
        node.get_logger = lambda: type("Log", (), {"warning": staticmethod(warnings.append),
                                                   "info": logger.info, "debug": logger.debug})()
        node.make_allocator("matching+ls", closer_hash)
        assert warnings == []
        node.make_allocator("rl+ls", closer_hash)
        node.make_allocator("portfolio", closer_hash)
        assert len(warnings) == 1 and default_hash in warnings[0] and closer_hash in warnings[0]
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_eval_on_ray_builds_the_non_default_cell_in_its_workers(closer_cell, tmp_path):
    pytest.importorskip("ray")
    import os

    import ray

    from dual_arm_scheduler.tools.evaluation import main

    path, closer_hash, _ = closer_cell
    sets = tmp_path / "sets"
    assert main(["make-sets", "--n", "3", "--count", "2", "--sets-dir", str(sets), "--cell-config", str(path)]) == 0
    os.environ.setdefault("RAY_DISABLE_USAGE_STATS", "1")
    try:
        assert main(["run", "--n", "3", "--sets-dir", str(sets), "--cell-config", str(path), "--cost-model",
                     "euclidean", "--methods", "greedy", "--loss-instances", "0", "--ray-address", "local",
                     "--out", str(tmp_path / "ray"), "--quiet"]) == 0
    finally:
        ray.shutdown()
    records = [json.loads(line) for line in (tmp_path / "ray" / "results.jsonl").read_text().splitlines()]
    assert len(records) == 2 and {r["cell_hash"] for r in records} == {closer_hash}


def test_choosing_a_cell_chooses_its_shipped_models(tmp_path, monkeypatch):
    """models/cells.json maps a cell's hash to the directory of its calibrated models; another
    cell, or a file that directory lacks, gets the default cell's model (which the binding refuses)."""
    from dual_arm_scheduler import paths

    (tmp_path / "cell_b").mkdir()
    for file in (tmp_path / "cost_predictor.pt", tmp_path / "allocator.pt", tmp_path / "cell_b" / "cost_predictor.pt"):
        file.write_bytes(b"weights")
    (tmp_path / "cells.json").write_text(json.dumps({"bbbb": "cell_b"}))
    monkeypatch.setattr(paths, "package_data_dir", lambda name: tmp_path)
    assert paths.shipped_model("cost_predictor.pt", "bbbb") == tmp_path / "cell_b" / "cost_predictor.pt"
    assert paths.shipped_model("allocator.pt", "bbbb") == tmp_path / "allocator.pt"     # none of its own
    assert paths.shipped_model("cost_predictor.pt", "cccc") == tmp_path / "cost_predictor.pt"
    assert paths.shipped_model("cost_predictor.pt") == tmp_path / "cost_predictor.pt"
