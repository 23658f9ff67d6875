"""bench/bench_allocator.py's training curves: held-out ratios per run, against iterations or wall time."""

import csv

from harness import load_bench


def _progress(run_dir, rows):
    run_dir.mkdir()
    with (run_dir / "progress.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["iteration", "wall_s", "eval/ratio_to_greedy"])
        writer.writeheader()
        writer.writerows({"iteration": i, "wall_s": w, "eval/ratio_to_greedy": r} for i, w, r in rows)


def test_curves_keep_only_evaluated_iterations_with_their_wall_time(tmp_path):
    # two runs of equal wall time, the wider one doing half the iterations; rows without an
    # evaluation (the empty ratio) are not points of the curve
    _progress(tmp_path / "small", [(5, 60.0, 1.02), (6, 72.0, ""), (10, 120.0, 0.98)])
    _progress(tmp_path / "wide", [(5, 120.0, 1.01)])
    bench = load_bench("bench_allocator")
    curves = bench.training_curves([f"small={tmp_path / 'small'}", f"wide={tmp_path / 'wide'}"], tmp_path, axis="wall")
    assert curves["small"]["iterations"] == [5, 10]
    assert curves["small"]["wall_s"] == [60.0, 120.0]
    assert curves["small"]["ratio"] == [1.02, 0.98]
    assert curves["wide"] == {"run_dir": str(tmp_path / "wide"), "iterations": [5], "wall_s": [120.0],
                              "ratio": [1.01]}
    assert (tmp_path / "training_curves.png").stat().st_size > 0
    # the wall axis puts both runs' last evaluation at the same x, 2 minutes; iterations do not
    assert bench.curve_x(curves["small"], "wall") == [1.0, 2.0]
    assert bench.curve_x(curves["wide"], "wall") == [2.0]
    assert bench.curve_x(curves["small"], "iteration") == [5, 10]
    assert bench.curve_x(curves["wide"], "iteration") == [5]
