"""The benchmark: a small report from a 3-instance set, executed by the real motion oracle."""
from __future__ import annotations

import json
import shutil

import pytest

from dual_arm_scheduler.tools.evaluation import (
    SET_COUNT, BenchmarkError, benchmark_seed, load_set, main, make_set, save_set, set_path,
    summarize,
)


@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    from dual_arm_sim.cell import Cell

    cell = Cell()
    d = tmp_path_factory.mktemp("sets")
    save_set(make_set(3, count=3, cell=cell, progress=False), set_path(d, 3))
    return d, cell.config.config_hash()


def test_set_from_recorded_seeds(small_set):
    d, cell_hash = small_set
    scenarios = load_set(set_path(d, 3), cell_hash)
    assert [s["seed"] for s in scenarios] == [benchmark_seed(3, k) for k in range(3)]
    with pytest.raises(BenchmarkError, match="made for cell"):
        load_set(set_path(d, 3), "not-this-cell")
    with pytest.raises(BenchmarkError, match="does not exist"):
        load_set(set_path(d, 7))


def test_small_report(small_set, tmp_path, capsys):
    d, _ = small_set
    out = tmp_path / "out"
    argv = ["run", "--n", "3", "--sets-dir", str(d), "--cost-model", "euclidean", "--methods", "exact",
            "matching", "mtsp", "greedy", "--workers", "1", "--loss-n", "3", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(records) == 3
    for rec in records:
        assert {r["method"] for r in rec["results"]} == {"exact", "matching", "mtsp", "greedy"}
        assert rec["oracle_costs"]["method"] == "greedy@oracle-costs"
        for r in rec["results"]:
            if r["success"]:
                assert r["cost_s"] > 0 and r["planning_time_s"] >= 0
                assert sum((a >= 0) + (b >= 0) for a, b in r["steps"]) == 3
    report = (out / "report.md").read_text()
    assert (f"Reduced run, not the full benchmark: n = 3: 3 of 3 instances (sets smaller than the "
            f"protocol's {SET_COUNT} instances)") in report
    assert f"sets from recorded seeds in `{d}`" in report
    for m in ("exact", "matching", "mtsp", "greedy"):
        assert f"| `{m}` |" in report
    assert "Planning on predicted vs oracle costs" in report and "/3 |" in report
    assert (out / "table1.png").stat().st_size > 1000
    cells, methods, sizes = summarize(records)
    assert sizes == [3]
    ratios = [x for m in methods for x in cells[(m, 3)].ratios]
    assert ratios and min(ratios) == pytest.approx(1.0)
    # the report regenerates from the records alone
    (out / "report.md").unlink()
    assert main(["report", "--out", str(out)]) == 0
    assert "regenerated from the records" in (out / "report.md").read_text()
    # resumable: a second run re-uses the finished instances
    mtime = (out / "results.jsonl").stat().st_mtime_ns
    assert main(argv) == 0
    assert len((out / "results.jsonl").read_text().splitlines()) == 3
    assert (out / "results.jsonl").stat().st_mtime_ns >= mtime
    # resuming with other methods would keep the old records without them: refused, one line
    other = [a for a in argv if a != "mtsp"]
    assert main(other) == 2
    assert "holds a run with other settings (methods)" in capsys.readouterr().err
    assert len((out / "results.jsonl").read_text().splitlines()) == 3


def _run_euclidean(sets_dir, out, *args) -> int:
    """`dual-arm-eval run` on the small set, Euclidean costs, one worker, no oracle-cost loss runs."""
    return main(["run", "--n", "3", "--sets-dir", str(sets_dir), "--cost-model", "euclidean", "--workers", "1",
                 "--loss-instances", "0", "--quiet", *args, "--out", str(out)])


@pytest.fixture(scope="module")
def small_runs(small_set, tmp_path_factory):
    """Two runs of the small set: `base` (greedy and matching, every instance) and `part` (greedy,
    the first 2 instances). Tests that change a run work on a copy."""
    d, _ = small_set
    runs = tmp_path_factory.mktemp("runs")
    assert _run_euclidean(d, runs / "base", "--methods", "greedy", "matching") == 0
    assert _run_euclidean(d, runs / "part", "--methods", "greedy", "--instances", "2") == 0
    return runs


def test_merge_replaces_the_rerun_methods_only(small_set, small_runs, tmp_path, capsys):
    """A model changed: re-run its methods on the same sets and merge them into the full table."""
    d, _ = small_set
    for run in ("base", "part"):
        shutil.copytree(small_runs / run, tmp_path / run)
    assert _run_euclidean(d, tmp_path / "update", "--methods", "greedy", "exact") == 0
    out = tmp_path / "merged"
    assert main(["merge", "--base", str(tmp_path / "base"), "--update", str(tmp_path / "update"),
                 "--out", str(out)]) == 0

    def load(run):
        return {r["index"]: r for r in map(json.loads, (tmp_path / run / "results.jsonl").read_text().splitlines())}
    base, update, merged = load("base"), load("update"), load("merged")
    assert sorted(merged) == sorted(base) == [0, 1, 2]
    for k, rec in merged.items():
        by_method = {r["method"]: r for r in rec["results"]}
        assert sorted(by_method) == ["exact", "greedy", "matching"]
        assert by_method["matching"] == next(r for r in base[k]["results"] if r["method"] == "matching")
        assert by_method["exact"] == next(r for r in update[k]["results"] if r["method"] == "exact")
    report = (out / "report.md").read_text()
    assert "Methods `exact`, `greedy` replaced by those of `dual-arm-eval run" in report
    # the merged run keeps the settings its cost model came from (`bound` re-prices plans with them)
    settings = json.loads((out / "config.json").read_text())
    assert settings["config"] == json.loads((tmp_path / "base" / "config.json").read_text())["config"]
    assert [u["config"]["methods"] for u in settings["updates"]] == [["greedy", "exact"]]
    # runs that planned on other cost models are not merged into one table
    cfg = json.loads((tmp_path / "update" / "config.json").read_text())
    cfg["config"]["endpoint_checks"] = not cfg["config"]["endpoint_checks"]
    (tmp_path / "update" / "config.json").write_text(json.dumps(cfg))
    assert main(["merge", "--base", str(tmp_path / "base"), "--update", str(tmp_path / "update"),
                 "--out", str(tmp_path / "mixed")]) == 2
    assert "the runs differ in endpoint_checks" in capsys.readouterr().err
    # a merge into a merge keeps both notes, in the order of the runs
    assert main(["merge", "--base", str(out), "--update", str(tmp_path / "base"), "--out", str(tmp_path / "again")]) == 0
    again = (tmp_path / "again" / "report.md").read_text()
    updates = json.loads((tmp_path / "again" / "config.json").read_text())["updates"]
    assert [u["argv"][u["argv"].index("--out") + 1] for u in updates] == [str(tmp_path / "update"), str(small_runs / "base")]
    first, second = (again.index(f"Methods {m} replaced") for m in ("`exact`, `greedy`", "`greedy`, `matching`"))
    assert first < second
    # an update that does not cover the base is refused, with one line saying which instance
    assert main(["merge", "--base", str(tmp_path / "base"), "--update", str(tmp_path / "part"),
                 "--out", str(tmp_path / "bad")]) == 2
    assert "lacks n = 3 instance 2" in capsys.readouterr().err


def test_bad_arguments_are_reported(small_set, capsys):
    d, _ = small_set
    assert main(["run", "--n", "3", "--sets-dir", str(d), "--cost-model", "magic", "--quiet"]) == 2
    assert "--cost-model" in capsys.readouterr().err


def test_ray_runs_the_same_benchmark(small_set, tmp_path):
    """--ray-address on a local Ray instance gives the records the process pool gives."""
    pytest.importorskip("ray")
    import os

    import ray

    d, _ = small_set
    os.environ.setdefault("RAY_DISABLE_USAGE_STATS", "1")
    # the oracle's wall-clock cap far above what a motion needs: its deterministic check budget
    # decides, so a loaded machine cannot turn a motion into a timeout in one run only
    common = ["run", "--n", "3", "--sets-dir", str(d), "--cost-model", "euclidean", "--methods",
              "greedy", "matching", "--loss-instances", "0", "--oracle-planning-time-s", "60", "--quiet"]
    assert main([*common, "--workers", "1", "--out", str(tmp_path / "pool")]) == 0
    try:
        assert main([*common, "--ray-address", "local", "--out", str(tmp_path / "ray")]) == 0
    finally:
        ray.shutdown()

    def steps(run):
        records = [json.loads(line) for line in (tmp_path / run / "results.jsonl").read_text().splitlines()]
        return sorted((rec["seed"], r["method"], r["success"], [tuple(s) for s in r["steps"]])
                      for rec in records for r in rec["results"])
    assert steps("ray") == steps("pool") and len(steps("ray")) == 6


def test_bound_adds_the_gap_to_the_lower_bound(small_set, tmp_path, capsys):
    """`dual-arm-eval bound`: a certified bound per instance on the run's cost model, every method's
    executed plan priced on that model at or above it, the gap table in the regenerated report."""
    d, _ = small_set
    out = tmp_path / "run"
    assert main(["run", "--n", "3", "--sets-dir", str(d), "--cost-model", "euclidean", "--methods", "exact",
                 "matching", "greedy", "--workers", "1", "--loss-instances", "0", "--out", str(out), "--quiet"]) == 0
    assert main(["bound", "--out", str(out), "--n", "3", "--sets-dir", str(d), "--quiet"]) == 0
    bounds = [json.loads(line) for line in (out / "bounds.jsonl").read_text().splitlines()]
    assert sorted(b["index"] for b in bounds) == [0, 1, 2]
    for b in bounds:
        assert b["cost_model"] == "euclidean" and 0 < b["root_bound_s"] <= b["bound_s"]
        priced = [c for c in b["model_cost_s"].values() if c is not None]
        assert priced and min(priced) >= b["bound_s"] * (1 - 1e-9)
    report = (out / "report.md").read_text()
    assert "## Gap to the certified lower bound" in report and "on the `euclidean` cost model" in report
    assert "| `exact` |" in report.split("## Gap to the certified lower bound")[1]
    assert "Bounds computed by `dual-arm-eval bound" in report
    # resumable: bounded instances are not bounded again
    assert main(["bound", "--out", str(out), "--n", "3", "--sets-dir", str(d), "--quiet"]) == 0
    assert len((out / "bounds.jsonl").read_text().splitlines()) == 3
    # a later run of the same sets on the same model takes the bounds and prices its own plans
    later = tmp_path / "later"
    shutil.copytree(out, later)
    (later / "bounds.jsonl").unlink()
    assert main(["bound", "--out", str(later), "--n", "3", "--sets-dir", str(d), "--quiet",
                 "--reuse-bounds", str(out)]) == 0
    reused = {b["index"]: b for b in map(json.loads, (later / "bounds.jsonl").read_text().splitlines())}
    for b in bounds:
        assert reused[b["index"]]["bound_reused"] and reused[b["index"]]["bound_s"] == b["bound_s"]
        assert reused[b["index"]]["model_cost_s"] == pytest.approx(b["model_cost_s"])
    assert "## Gap to the certified lower bound" in (later / "report.md").read_text()
    # ... but not the bounds of another cost model
    other = tmp_path / "other"
    shutil.copytree(out, other)
    meta = json.loads((other / "meta.json").read_text())
    (other / "meta.json").write_text(json.dumps({**meta, "cost_model": "oracle"}))
    (later / "bounds.jsonl").unlink()
    capsys.readouterr()
    assert main(["bound", "--out", str(later), "--n", "3", "--sets-dir", str(d), "--quiet",
                 "--reuse-bounds", str(other)]) == 2
    assert "a bound holds only for the model it was computed on" in capsys.readouterr().err
    # no run there: exit 2 and one line
    capsys.readouterr()
    assert main(["bound", "--out", str(tmp_path / "nothing"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "holds no run" in err and len(err.strip().splitlines()) == 1


def test_bound_on_the_predicted_model_the_scheduler_plans_on(small_set, tmp_path):
    """The product's cost model (the predictor's tables of each instance): bound and priced plans."""
    d, _ = small_set
    out = tmp_path / "run"
    assert main(["run", "--n", "3", "--sets-dir", str(d), "--cost-model", "predicted", "--methods", "matching",
                 "greedy", "--workers", "1", "--loss-instances", "0", "--instances", "2", "--out", str(out),
                 "--quiet"]) == 0
    assert main(["bound", "--out", str(out), "--n", "3", "--sets-dir", str(d), "--quiet"]) == 0
    bounds = [json.loads(line) for line in (out / "bounds.jsonl").read_text().splitlines()]
    assert sorted(b["index"] for b in bounds) == [0, 1]
    for b in bounds:
        priced = [c for c in b["model_cost_s"].values() if c is not None]
        assert b["cost_model"] == "predicted" and priced and 0 < b["bound_s"] <= min(priced) * (1 + 1e-9)


def test_compare_says_how_the_numbers_moved(small_runs, tmp_path, capsys):
    """A later run of the same sets gains a before -> after table against the earlier run."""
    shutil.copytree(small_runs / "base", tmp_path / "before")
    shutil.copytree(small_runs / "part", tmp_path / "after")
    # the earlier run's directory may go: the comparison is kept beside the later run
    assert main(["compare", "--base", str(tmp_path / "before"), "--out", str(tmp_path / "after")]) == 0
    (tmp_path / "before" / "results.jsonl").rename(tmp_path / "before" / "gone.jsonl")
    assert main(["report", "--out", str(tmp_path / "after")]) == 0
    report = (tmp_path / "after" / "report.md").read_text()
    section = report[report.index("## How the numbers moved"):]
    rows = [line for line in section.splitlines() if line.startswith("| `")]

    def load(run, name="results.jsonl"):
        return {r["index"]: {x["method"]: x for x in r["results"]}
                for r in map(json.loads, (tmp_path / run / name).read_text().splitlines())}
    before, after = load("before", "gone.jsonl"), load("after")
    # greedy ran in both on instances 0 and 1 (the later run's two), matching only before
    assert len(rows) == 1 and rows[0].startswith("| `greedy` | 3 | 2 |")
    pairs = [(before[k]["greedy"], after[k]["greedy"]) for k in (0, 1)]
    both = [(b["cost_s"], a["cost_s"]) for b, a in pairs if b["success"] and a["success"]]
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert cells[5] == f"{sum(a / b for b, a in both) / len(both):.3f}"
    assert cells[4] == (f"{sum(b['cost_s'] for b, _ in pairs if b['success']) / sum(b['success'] for b, _ in pairs):.2f}"
                        f" -> {sum(a['cost_s'] for _, a in pairs if a['success']) / sum(a['success'] for _, a in pairs):.2f}")
    # a run of another cell is refused with one line
    meta = json.loads((tmp_path / "before" / "meta.json").read_text())
    (tmp_path / "before" / "gone.jsonl").rename(tmp_path / "before" / "results.jsonl")
    (tmp_path / "before" / "meta.json").write_text(json.dumps({**meta, "cell_hash": "other"}))
    assert main(["compare", "--base", str(tmp_path / "before"), "--out", str(tmp_path / "after")]) == 2
    assert "the runs are of other cells" in capsys.readouterr().err


def test_a_work_budget_run_plans_the_same_schedules_twice(small_set, tmp_path):
    """`--planning-budget work`: the searching methods stop on fixed amounts of search, so two runs
    make the same plans; the report says so; a run recorded before the setting existed resumes."""
    d, _ = small_set

    def run(out):
        assert main(["run", "--n", "3", "--sets-dir", str(d), "--cost-model", "euclidean", "--methods", "matching+ls",
                     "greedy+ls", "--planning-budget", "work", "--workers", "1", "--loss-instances", "0",
                     "--out", str(out), "--quiet"]) == 0
        return sorted((rec["index"], r["method"], [tuple(s) for s in r["steps"]], r["predicted_cost_s"])
                      for rec in map(json.loads, (out / "results.jsonl").read_text().splitlines())
                      for r in rec["results"])
    first = run(tmp_path / "a")
    assert first == run(tmp_path / "b") and len(first) == 6
    assert "Planning budget: work" in (tmp_path / "a" / "report.md").read_text()
    config = json.loads((tmp_path / "a" / "config.json").read_text())
    del config["config"]["planning_budget"]               # as a run from before the setting wrote it
    (tmp_path / "a" / "config.json").write_text(json.dumps(config))
    assert main(["run", "--n", "3", "--sets-dir", str(d), "--cost-model", "euclidean", "--methods", "matching+ls",
                 "greedy+ls", "--workers", "1", "--loss-instances", "0", "--out", str(tmp_path / "a"), "--quiet"]) == 0


def test_the_paired_section_divides_each_instance_by_its_yardstick():
    from dual_arm_scheduler.tools.evaluation import paired_ratios, paired_section

    def rec(n, index, **costs):
        return {"n": n, "index": index, "results": [
            {"method": m, "status": "ok", "success": c is not None, "cost_s": c} for m, c in costs.items()]}

    records = [rec(6, 0, matching=10.0, exact=9.0, rl=11.0),
               rec(6, 1, matching=20.0, exact=16.0, rl=None),       # rl failed: left out of its ratio
               rec(20, 0, matching=30.0, rl=27.0)]
    assert paired_ratios(records, "rl", "matching", 6) == [1.1]
    assert paired_ratios(records, "exact", "matching", 6) == [0.9, 0.8]
    text = paired_section(records, ["matching", "exact", "rl"], [6, 20])
    assert "| method / `matching` | n=6 | n=20 |" in text
    assert "| `exact` | 0.850 | – |" in text            # mean of 0.9 and 0.8; no exact at n = 20
    assert "| `rl` | 1.100 (1) | 0.900 |" in text       # one of the two n = 6 instances completed
    assert "| method / `exact` | n=6 |" in text           # the optimum's table has only the sizes it ran
    assert "`matching+ls`" not in text                    # a yardstick the run lacks gets no table
