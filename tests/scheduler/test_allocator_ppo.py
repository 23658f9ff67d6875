"""PPO tests of the allocator: GAE, a learning signal on a toy instance, the CLI's checkpoint + resume."""

import csv

import pytest
import torch

from dual_arm_scheduler.learning.allocator import ppo
from dual_arm_scheduler.learning.allocator.instances import synthetic_instance
from dual_arm_scheduler.learning.allocator.policy import AllocatorPolicy
from dual_arm_scheduler.core.problem import BatchedRearrangementEnv


def test_gae_with_gamma_one_and_lambda_one_is_the_return_to_go_minus_value():
    rewards = torch.tensor([[-1.0, -2.0], [-3.0, -4.0], [-5.0, 0.0]])
    values = torch.tensor([[0.5, 0.1], [0.2, 0.3], [0.4, 0.0]])
    alive = torch.tensor([[True, True], [True, True], [True, False]])
    adv, ret = ppo.compute_gae(rewards, values, alive, gamma=1.0, gae_lambda=1.0)
    assert torch.allclose(ret[:, 0], torch.tensor([-9.0, -8.0, -5.0]))
    assert torch.allclose(ret[:2, 1], torch.tensor([-6.0, -4.0]))
    assert adv[2, 1] == 0                                    # after the episode ended: nothing


def _toy_env(copies: int) -> BatchedRearrangementEnv:
    inst, model = synthetic_instance(4, seed=7)
    return BatchedRearrangementEnv([inst] * copies, [model] * copies)


def test_ppo_updates_raise_the_return_on_a_toy_instance():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    args = ppo.Args(d_model=16, n_heads=2, d_coop=8, learning_rate=3e-3, update_epochs=4,
                    num_minibatches=2, target_kl=None, ent_coef=0.0)
    env = _toy_env(16)
    probe = env.reset()
    policy = AllocatorPolicy(ppo.policy_config(args, probe.task_features.shape[-1] + 1,
                                               probe.depot_features.shape[-1]))
    optimizer = torch.optim.Adam(policy.parameters(), lr=args.learning_rate)
    gen = torch.Generator().manual_seed(1)

    def mean_return() -> float:
        policy.eval()
        return ppo.collect_rollout(policy, _toy_env(64), generator=gen).episode_return.mean().item()

    before = mean_return()
    for _ in range(6):
        policy.eval()
        rollout = ppo.collect_rollout(policy, env, generator=gen)
        policy.train()
        metrics = ppo.ppo_update(policy, optimizer, rollout, args)
        assert metrics["losses/approx_kl"] == metrics["losses/approx_kl"]   # not NaN
    after = mean_return()
    assert after > before + 0.3, (before, after)


def test_cli_tiny_run_checkpoints_and_resumes(tmp_path):
    argv = ["--run-dir", str(tmp_path), "--n-tasks", "3", "--num-envs", "8", "--pool-size", "16",
            "--pool-refresh", "8", "--eval-instances", "8", "--eval-every", "1", "--checkpoint-every", "1",
            "--d-model", "16", "--n-heads", "2", "--d-coop", "8", "--total-iterations", "2"]
    ppo.main(argv)
    rows = list(csv.DictReader((tmp_path / ppo.LOG).open()))
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    assert (tmp_path / ppo.CURVE).is_file()
    argv[argv.index("--total-iterations") + 1] = "3"
    ppo.main(argv)                                            # resumes at iteration 2
    rows = list(csv.DictReader((tmp_path / ppo.LOG).open()))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    assert float(rows[-1]["charts/episodes"]) == 24
    blob = torch.load(tmp_path / ppo.CHECKPOINT, weights_only=False)
    assert blob["meta"]["iteration"] == 3 and "optimizer" in blob
    # the best held-out evaluation's checkpoint: the iteration of the lowest logged ratio
    ratios = {int(r["iteration"]): float(r["eval/ratio_to_greedy"]) for r in rows
              if r["eval/success_rate"] == "1.0"}
    best = torch.load(tmp_path / ppo.BEST, weights_only=False)
    assert best["meta"]["iteration"] == min(ratios, key=ratios.get)
    assert best["meta"]["best_eval_ratio"] == pytest.approx(min(ratios.values()))
    # export: the latest checkpoint, or a kept copy of an earlier one, without the optimizer
    from dual_arm_scheduler.learning.allocator.policy import load_policy

    snapshot = tmp_path / "kept.pt"
    snapshot.write_bytes((tmp_path / ppo.CHECKPOINT).read_bytes())
    argv[argv.index("--total-iterations") + 1] = "4"
    ppo.main(argv)
    for checkpoint, iterations in ((None, 4), (snapshot, 3)):
        out = tmp_path / f"exported_{iterations}_{checkpoint is None}.pt"
        extra = [] if checkpoint is None else ["--checkpoint", str(checkpoint)]
        ppo.main(["export", "--run-dir", str(tmp_path), "--out", str(out), *extra])
        policy, meta = load_policy(out)
        assert meta["iterations"] == iterations and meta["checkpoint"] == str(checkpoint or tmp_path / ppo.CHECKPOINT)
        assert "optimizer" not in torch.load(out, weights_only=False)


def test_cli_mixture_over_sizes_takes_each_size_in_turn_and_resumes(tmp_path):
    """Training across sizes: one pool per size, iterations rotate through them, lazy tables."""
    argv = ["--run-dir", str(tmp_path), "--n-tasks", "4", "--mix-sizes", "3,6", "--lazy-tables", "true",
            "--num-envs", "4", "--pool-size", "4", "--pool-refresh", "0", "--eval-instances", "4",
            "--eval-every", "1", "--checkpoint-every", "1", "--d-model", "16", "--n-heads", "2",
            "--d-coop", "8", "--total-iterations", "3"]
    ppo.main(argv)
    rows = list(csv.DictReader((tmp_path / ppo.LOG).open()))
    assert [int(r["n_tasks"]) for r in rows] == [3, 6, 3]
    assert all(r["eval/ratio_to_greedy"] not in ("", "nan") for r in rows)  # held out at n = 4
    assert (tmp_path / "pool_n03.pt").is_file() and (tmp_path / "pool_n06.pt").is_file()
    argv[argv.index("--total-iterations") + 1] = "4"
    ppo.main(argv)                                            # resumes: the next size in turn
    rows = list(csv.DictReader((tmp_path / ppo.LOG).open()))
    assert [int(r["n_tasks"]) for r in rows] == [3, 6, 3, 6]
    with pytest.raises(ValueError, match="mix_sizes"):
        ppo.Args(mix_sizes="6,ten")


def test_cli_mixture_reaches_n40_on_predicted_costs_with_lazy_tables(tmp_path):
    """The real use: real scenarios and the shipped predictor up to n = 40, a tiny budget."""
    argv = ["--run-dir", str(tmp_path), "--costs", "predicted", "--n-tasks", "6", "--mix-sizes", "6,40",
            "--lazy-tables", "true", "--num-envs", "2", "--pool-size", "2", "--pool-refresh", "0",
            "--eval-instances", "2", "--eval-every", "2", "--checkpoint-every", "2", "--d-model", "16",
            "--n-heads", "2", "--d-coop", "8", "--total-iterations", "2"]
    ppo.main(argv)
    rows = list(csv.DictReader((tmp_path / ppo.LOG).open()))
    assert [int(r["n_tasks"]) for r in rows] == [6, 40]
    assert float(rows[1]["charts/episode_cost_s"]) > 0
    pool = torch.load(tmp_path / "pool_n40.pt", weights_only=False)
    env = pool["envs"][0]
    # cached before any episode: the lazy tables cost nothing up front
    assert env.n == 40 and env.tables.lazy and env.tables.tabulated_pairs == 0


def test_a_batch_with_no_legal_first_action_is_skipped_not_an_index_error():
    """Every episode dead at the start (a cost model that reaches nothing): no update, no crash."""
    inst, model = synthetic_instance(4, seed=7)
    inst.static_mask[:] = False
    env = BatchedRearrangementEnv([inst] * 4, [model] * 4)
    args = ppo.Args(d_model=16, n_heads=2, d_coop=8)
    probe = env.reset()
    assert bool(probe.finished.all())
    policy = AllocatorPolicy(ppo.policy_config(args, probe.task_features.shape[-1] + 1,
                                               probe.depot_features.shape[-1]))
    optimizer = torch.optim.Adam(policy.parameters())
    weights = [p.clone() for p in policy.parameters()]
    rollout = ppo.collect_rollout(policy, env)
    assert len(rollout.obs) == 0 and not bool(rollout.success.any())
    metrics = ppo.ppo_update(policy, optimizer, rollout, args)
    assert metrics["charts/transitions"] == 0.0 and metrics["losses/epochs"] == 0.0
    assert metrics["losses/approx_kl"] != metrics["losses/approx_kl"]   # NaN: nothing measured
    assert all(torch.equal(a, b) for a, b in zip(weights, policy.parameters()))


def test_ppo_fine_tunes_a_checkpoint_with_its_own_network(tmp_path):
    """--init-from takes the checkpoint's network (its sizes, the pair head of the shipped one)."""
    from dual_arm_scheduler.learning.allocator.policy import load_policy
    from dual_arm_scheduler.methods.rl import default_model_path

    shipped, _ = load_policy(default_model_path())
    argv = ["--run-dir", str(tmp_path), "--n-tasks", "3", "--num-envs", "8", "--pool-size", "8",
            "--pool-refresh", "0", "--eval-instances", "8", "--eval-every", "1", "--total-iterations", "1",
            "--init-from", str(default_model_path())]
    ppo.main(argv)
    tuned, _ = load_policy(tmp_path / ppo.CHECKPOINT)
    assert tuned.config == shipped.config
    assert shipped.config.pair_scores and hasattr(tuned, "pair_head")
