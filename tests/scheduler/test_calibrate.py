"""`dual-arm-calibrate` end to end on a tiny budget (a few hundred labels, a few epochs): the cell
check, labels, training, the hard-example step, the held-out report and card, an allocator
fine-tuning step and a reduced Table I on a non-default cell, then a resumed run that redoes only
what lost its stamp."""
from __future__ import annotations

import json

import pytest
import yaml

from cell_configs import write_closer_cell
from dual_arm_scheduler.tools import calibrate


@pytest.fixture(scope="module")
def closer_cell(tmp_path_factory):
    """The default cell with the arm bases 10 cm closer together."""
    from dual_arm_sim.cell import load_cell_config

    path = write_closer_cell(tmp_path_factory.mktemp("cell"))
    return path, load_cell_config(str(path)).config_hash()


def tiny_argv(cell, out) -> list[str]:
    return ["--cell-config", str(cell), "--out", str(out), "--train-motions", "200", "--test-motions", "100",
            "--tasks-per-scenario", "3", "--scenarios-per-shard", "2", "--motions-per-scenario", "50",
            "--epochs", "5", "--hidden", "64,64", "--reach-grid", "4", "--workers", "1",
            "--hard-motions", "100", "--hard-candidates", "4", "--finetune-epochs", "2",
            "--allocator-iterations", "1", "--allocator-pool", "8",
            "--table-sizes", "3", "--table-instances", "1", "--table-methods", "greedy", "rl"]


def test_calibrate_a_cell_end_to_end_and_resume(closer_cell, tmp_path, capsys):
    from dual_arm_scheduler.learning.allocator.policy import load_policy
    from dual_arm_scheduler.learning.predictor.model import load_checkpoint

    cell, cell_hash = closer_cell
    out = tmp_path / "my_cell"
    assert calibrate.main(tiny_argv(cell, out)) == 0
    printed = capsys.readouterr().out
    assert "estimate: labels_train" in printed and "h in all" in printed
    assert printed.index("estimate:") < printed.index("check: done")
    # the cell check
    check = json.loads((out / "cell_check.json").read_text())
    assert check["cell_hash"] == cell_hash and check["n_joints"] == 6
    assert all(0 < a["reach_share"] <= 1 for a in check["arms"])
    assert 0 < check["both_reach_share"] <= min(a["reach_share"] for a in check["arms"])
    assert len(check["arms"][0]["joints"]) == 6 and check["arms"][1]["joints"][0].startswith("right_")
    assert (out / "cell_check.png").stat().st_size > 10_000
    # labels, predictor, report and card, all of this cell
    for name, count in (("train", 200), ("test", 100)):
        manifest = json.loads((out / "labels" / name / "manifest.json").read_text())
        assert manifest["cell_hash"] == cell_hash and manifest["total_motions"] == count
    assert load_checkpoint(out / "cost_predictor.pt")[1].cell_hash == cell_hash
    # the hard-example step: labels scored by the first predictor, the fine-tuned one installed
    hard = json.loads((out / "labels" / "hard" / "manifest.json").read_text())
    assert hard["total_motions"] == 100 and hard["settings"]["hard_example_candidates"] == 4
    assert hard["settings"]["hard_example_model"] == str(out / "predictor_run" / "best.pt")
    assert (out / "cost_predictor.pt").read_bytes() == (out / "finetune_run" / "best.pt").read_bytes()
    tuned = load_checkpoint(out / "cost_predictor.pt")[1].metadata
    assert tuned["train_config"]["init_from"] == str(out / "predictor_run" / "best.pt")
    assert tuned["loaded_motions"] == 300
    card = (out / "cost_predictor.md").read_text()
    assert cell_hash in card and "| feasibility accuracy |" not in card.split("report:begin")[0]
    assert "--hard-motions 100" in card and "Hard-example step: 100 more motions" in card
    assert "feasibility accuracy" in card.split("report:begin")[1]
    assert "(filled by the report stage)" not in card
    assert (out / "cost_predictor_report.md").is_file()
    # the fine-tuned allocator records this cell
    _, meta = load_policy(out / "allocator.pt")
    assert meta["cell_hash"] == cell_hash and meta["iterations"] == 1
    # the reduced Table I on this cell with these models
    report = (out / "table1" / "report.md").read_text()
    assert f"Cell config hash `{cell_hash}`" in report and str(out / "cost_predictor.pt") in report
    assert str(out / "allocator.pt") in report
    records = [json.loads(line) for line in (out / "table1" / "results.jsonl").read_text().splitlines()]
    assert len(records) == 1 and records[0]["cell_hash"] == cell_hash
    assert {r["method"] for r in records[0]["results"]} == {"greedy", "rl"}
    assert all(r["status"] == "ok" for r in records[0]["results"])
    # every stage is stamped; a second run skips them all
    stamps = {p.stem for p in (out / "stamps").glob("*.json")}
    assert stamps == set(calibrate.STAGES)
    before = (out / "cost_predictor.pt").read_bytes()
    assert calibrate.main(tiny_argv(cell, out)) == 0
    printed = capsys.readouterr().out
    assert printed.count("done earlier") == len(calibrate.STAGES) and "estimate:" not in printed
    assert (out / "cost_predictor.pt").read_bytes() == before
    # a changed report-stage input re-runs that stage and the later ones only
    argv = tiny_argv(cell, out)
    argv[argv.index("--table-instances") + 1] = "2"
    assert calibrate.main(argv) == 0
    printed = capsys.readouterr().out
    assert "train: done earlier" in printed and "table1: done in" in printed
    records = [json.loads(line) for line in (out / "table1" / "results.jsonl").read_text().splitlines()]
    assert sorted(r["index"] for r in records) == [0, 1]
    assert (out / "cost_predictor.pt").read_bytes() == before


def test_bad_cells_are_one_line(tmp_path, capsys):
    from dual_arm_sim.cell import DEFAULT_CONFIG_PATH

    broken = tmp_path / "broken.yaml"
    data = yaml.safe_load(open(DEFAULT_CONFIG_PATH, encoding="utf-8"))
    data["arms"][0]["urdf"] = "pybullet_data://no/such_arm.urdf"
    broken.write_text(yaml.safe_dump(data))
    assert calibrate.main(["--cell-config", str(broken), "--out", str(tmp_path / "o")]) == 2
    lines = [x for x in capsys.readouterr().err.splitlines() if x.startswith("dual-arm-calibrate:")]
    assert len(lines) == 1 and "does not load" in lines[0]
    far = tmp_path / "far.yaml"
    data = yaml.safe_load(open(DEFAULT_CONFIG_PATH, encoding="utf-8"))
    data["arms"][0]["base_xyz"] = [-3.0, 0.0, 0.0]
    far.write_text(yaml.safe_dump(data))
    assert calibrate.main(["--cell-config", str(far), "--out", str(tmp_path / "f"), "--reach-grid", "3"]) == 2
    lines = [x for x in capsys.readouterr().err.splitlines() if x.startswith("dual-arm-calibrate:")]
    assert len(lines) == 1 and "left reaches none of the box region" in lines[0]
    with pytest.raises(SystemExit) as exit_info:
        calibrate.main(["--cell-config", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "m")])
    assert exit_info.value.code == 2
