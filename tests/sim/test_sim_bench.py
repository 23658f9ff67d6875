"""bench/bench_sim.py runs end to end on a tiny budget and prints its table."""

import pytest

from harness import load_bench


def test_quick_is_short():
    args = load_bench("bench_sim").parse_args(["--quick"])
    assert (args.n_actions, args.collision_queries, args.reach_grid) == (100, 2000, 7)


@pytest.mark.slow
def test_bench_prints_table(capsys):
    bench = load_bench("bench_sim")
    bench.main(["--n-actions", "6", "--n-tasks", "4", "--actions-per-scenario", "3",
                "--collision-queries", "50", "--planning-time-s", "0.5"])
    out = capsys.readouterr().out
    for metric in ("collision queries/s (no boxes)", "joint-action evaluations/s, straight line",
                   "joint-action evaluations/s, OMPL", "feasibility share", "interference share",
                   "planning time median (s)", "planning time p95 (s)"):
        assert metric in out
    assert "6 (scenarios of n = 4)" in out
