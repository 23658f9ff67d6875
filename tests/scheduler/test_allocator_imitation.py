"""Imitation of expert plans (learning/allocator/imitation.py): replay, targets, learning, CLI."""

import json

import pytest
import torch

from dual_arm_scheduler.core.problem import BatchedRearrangementEnv
from dual_arm_scheduler.learning.allocator import imitation, ppo
from dual_arm_scheduler.learning.allocator.instances import synthetic_instance
from dual_arm_scheduler.learning.allocator.policy import AllocatorPolicy, PolicyConfig, load_policy
from dual_arm_scheduler.methods.exact import ExactValueTable
from dual_arm_scheduler.core.state import RearrangementState, initial_state


def _source(n, seed):
    return synthetic_instance(n, seed)


def _tiny_policy(shard) -> AllocatorPolicy:
    probe = shard["env"].reset()
    return AllocatorPolicy(PolicyConfig(f_task=probe.task_features.shape[-1] + 1,
                                        f_depot=probe.depot_features.shape[-1], d_model=16, n_heads=2, d_coop=8))


def test_a_shard_replays_the_exact_plans_at_their_optimal_cost():
    seeds = [11, 12, 13]
    shard = imitation.collect_shard(_source, 5, seeds, "exact")
    assert shard["ok"].all()
    for k, seed in enumerate(seeds):
        inst, model = synthetic_instance(5, seed)
        optimum = ExactValueTable(inst, model).cost_to_go(RearrangementState.initial(5))
        plan, cost = imitation.expert_actions("exact", inst, model)
        assert shard["expert_cost_s"][k].item() == pytest.approx(cost, rel=1e-6)
        assert cost == pytest.approx(optimum, rel=1e-4)
        # the shard's actions are the plan, padded with idle steps
        assert shard["actions"][k, :len(plan)].tolist() == [list(a) for a in plan]
        assert (shard["actions"][k, len(plan):] == 5).all()
    # the environment priced the plans as the planning loop did (collect_shard checks it too)
    assert torch.allclose(shard["env"].state.cost_s, shard["expert_cost_s"], rtol=1e-4)


def test_an_illegal_expert_action_drops_its_instance_and_keeps_the_batch_legal():
    pairs = [synthetic_instance(4, s) for s in (1, 2)]
    env = BatchedRearrangementEnv([p[0] for p in pairs], [p[1] for p in pairs], lazy_tables=True)
    good = imitation.expert_actions("exact", *pairs[0])[0]
    other = imitation.expert_actions("exact", *pairs[1])[0]
    bad = [other[0], other[0]] + other[1:]          # takes the same tasks twice: masked at step 2
    actions, ok = imitation.replay_expert(env, [good, bad])
    assert ok.tolist() == [True, False]
    assert bool(env.state.finished.all())           # every row ended, on legal actions only
    actions, ok = imitation.replay_expert(env, [good, None])
    assert ok.tolist() == [True, False]


def test_decision_batches_hold_each_expert_decision_once_with_its_return_to_go():
    shard = imitation.collect_shard(_source, 6, [21, 22, 23, 24], "exact")
    batches = imitation.decision_batches(shard)
    n = 6
    plan_lengths = [int((shard["actions"][k] != n).any(1).sum()) for k in range(4)]
    assert sum(b.target.numel() for b in batches) == sum(plan_lengths)
    # the first decision's return-to-go is the whole plan's reward: -cost / 2
    assert torch.allclose(batches[0].return_to_go, -shard["expert_cost_s"] / 2, rtol=1e-4)
    # every target is a legal cell of its compact input
    for b in batches:
        assert b.obs.mask.flatten(1).gather(1, b.target[:, None]).all()


def test_behaviour_cloning_learns_the_exact_plans():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    shard = imitation.collect_shard(_source, 5, list(range(100, 108)), "exact")
    policy = _tiny_policy(shard)
    optimizer = torch.optim.Adam(policy.parameters(), lr=3e-3)
    batches = imitation.decision_batches(shard)
    before = sum(imitation.imitation_loss(policy, b, 0.0)[1]["ce"] for b in batches)
    for _ in range(40):
        for b in batches:
            loss, _ = imitation.imitation_loss(policy, b, 0.5)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    after = [imitation.imitation_loss(policy, b, 0.0)[1] for b in batches]
    assert sum(m["ce"] for m in after) < 0.5 * before
    assert min(m["agreement"] for m in after) > 0.7
    # decoding the training instances greedily then costs about what the optimal plans cost
    scores = imitation.held_out_scores(policy, [shard])
    assert scores[5]["success"] == 1.0
    assert scores[5]["ratio"] < 1.03


def test_cli_collects_trains_resumes_and_exports(tmp_path, capsys):
    run = str(tmp_path / "run")
    common = ["--run-dir", run, "--costs", "synthetic"]
    assert imitation.main(["collect", *common, "--sizes", "4,7", "--instances", "4", "--held-out", "2",
                           "--shard-size", "2", "--exact-max-n", "4"]) == 0
    assert sorted(p.name for p in (tmp_path / "run" / "demos").iterdir()) == [
        "n04_000.pt", "n04_001.pt", "n07_000.pt", "n07_001.pt"]
    experts = {torch.load(str(p), weights_only=False)["expert"] for p in (tmp_path / "run" / "demos").iterdir()}
    assert experts == {"exact", "matching+ls"}
    # collecting again writes nothing: every shard is there
    assert imitation.main(["collect", *common, "--sizes", "4,7", "--instances", "4", "--held-out", "2",
                           "--shard-size", "2", "--exact-max-n", "4"]) == 0
    assert '"shards_written": 0' in capsys.readouterr().out
    train = ["train", "--run-dir", run, "--d-model", "16", "--n-heads", "2", "--d-coop", "8"]
    assert imitation.main([*train, "--epochs", "1"]) == 0
    assert imitation.main([*train, "--epochs", "2"]) == 0          # resumes after epoch 1
    rows = (tmp_path / "run" / ppo.LOG).read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["0", "1", "2"]
    meta = ppo.export_policy(run, tmp_path / "il.pt", tmp_path / "run" / imitation.BEST)
    assert meta["n_tasks"] == "4,7" and meta["costs"] == "synthetic"
    policy, stored = load_policy(tmp_path / "il.pt")
    assert policy.config.d_model == 16 and stored["args"]["imitation"]["epochs"] == 2


def test_cli_refuses_mixed_sources_and_missing_shards(tmp_path, capsys):
    run = str(tmp_path / "run")
    assert imitation.main(["train", "--run-dir", run]) == 2
    assert "run `imitation collect` first" in capsys.readouterr().err
    assert imitation.main(["collect", "--run-dir", run, "--costs", "synthetic", "--sizes", "3",
                           "--instances", "1", "--held-out", "0"]) == 0
    assert imitation.main(["collect", "--run-dir", run, "--costs", "synthetic", "--sizes", "3",
                           "--instances", "1", "--held-out", "0", "--expert", "greedy"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "use another --run-dir" in err[0]
    assert json.loads((tmp_path / "run" / "source.json").read_text())["expert"] == "matching+ls"
    assert imitation.main(["nonsense"]) == 2
    assert imitation.main(["--help"]) == 0


LOAD_AND_DECODE = """
import json, sys, torch
from dual_arm_scheduler.learning.allocator import ppo
from dual_arm_scheduler.learning.allocator.policy import load_policy
from dual_arm_scheduler.methods.rl import default_model_path
shard = torch.load(sys.argv[1], weights_only=False)
visited = shard["env"].tables.tabulated_pairs
checks = sum(m.endpoints.checks for m in shard["env"].tables.models)
ev = ppo.collect_rollout(load_policy(default_model_path())[0], shard["env"], greedy=True)
print(json.dumps({"visited": visited, "after": shard["env"].tables.tabulated_pairs,
                  "checks": sum(m.endpoints.checks for m in shard["env"].tables.models) - checks,
                  "success": ev.success.tolist(), "cost_s": ev.episode_cost_s.tolist()}))
"""


def test_a_saved_predicted_shard_prices_new_location_pairs_in_another_process(tmp_path):
    """Training loads shards in a new process and the held-out decoding leaves the expert's path:
    the loaded cost models must still price (their endpoint checks reconnect the cell's world)."""
    import subprocess
    import sys

    from dual_arm_scheduler.learning.allocator.instances import instance_source
    from dual_arm_scheduler.methods.rl import default_model_path

    # matching's plans price few location pairs (the DP's would price all, leaving nothing to ask)
    shard = imitation.collect_shard(instance_source("predicted"), 6, [31, 32, 33, 34], "matching")
    for model in shard["env"].tables.models:
        model.endpoints.confidence = 1.0      # check every motion's endpoints, sure or not
    torch.save(shard, str(tmp_path / "shard.pt"))
    done = subprocess.run([sys.executable, "-c", LOAD_AND_DECODE, str(tmp_path / "shard.pt")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    there = json.loads(done.stdout.strip().splitlines()[-1])
    here = ppo.collect_rollout(load_policy(default_model_path())[0], shard["env"], greedy=True)
    assert there["after"] > there["visited"]          # it priced pairs the plans never visited
    assert there["checks"] > 0                        # with the cell's collision checks, in that process
    assert there["success"] == here.success.tolist() and any(there["success"])
    assert there["cost_s"] == pytest.approx(here.episode_cost_s.tolist(), rel=1e-5)
    # the optimum bounds every completed decoding on the same model (the DP runs after the save:
    # it prices every pair, which would have left the other process nothing to check)
    env = shard["env"]
    optimum = torch.tensor([ExactValueTable(inst, model).cost_to_go(initial_state(6))
                            for inst, model in zip(env.instances, env.tables.models)])
    assert bool((here.episode_cost_s[here.success] >= optimum[here.success].float() - 1e-4).all())


def test_soft_targets_put_the_mass_on_the_dp_optimal_actions():
    shard = imitation.collect_shard(_source, 5, [41, 42, 43], "exact")
    tables = imitation.exact_tables(shard["env"])
    batches = imitation.dagger_batches(None, shard, tables, temperature_s=1e-3)
    assert sum(b.target.shape[0] for b in batches) == sum(
        int((shard["actions"][k] != 5).any(1).sum()) for k in range(3))   # every expert state, once
    for b in batches:
        assert torch.allclose(b.target.sum(1), torch.ones(b.target.shape[0]))
        assert not (b.target * ~b.obs.mask.flatten(1)).any()          # nothing on an illegal action
    # at a tiny temperature the first state's target is the optimal first action(s)
    first = batches[0]
    for k in range(3):
        q = tables[k].action_values(initial_state(5)).flatten()
        best = torch.as_tensor(q == q.min())
        # the first state is uncompacted (nothing done), so compact and real cells coincide
        assert first.target[k][best].sum() > 0.99
    # a wider temperature spreads it over near-optimal actions
    wide = imitation.dagger_batches(None, shard, tables, temperature_s=1.0)[0]
    assert bool((wide.target.max(1).values < first.target.max(1).values).all())


def test_dagger_cli_runs_rounds_on_the_policys_own_states(tmp_path):
    run, other = str(tmp_path / "run"), str(tmp_path / "other")
    for d, size in ((run, "4"), (other, "5")):
        assert imitation.main(["collect", "--run-dir", d, "--costs", "synthetic", "--sizes", size, "--instances", "4",
                               "--held-out", "2", "--shard-size", "2"]) == 0
    out = tmp_path / "dagger"
    argv = ["dagger", "--run-dir", f"{run},{other}", "--out-dir", str(out), "--init-from",
            str(imitation_policy_path(tmp_path)), "--rounds", "2"]
    assert imitation.main(argv) == 0
    rows = (out / ppo.LOG).read_text().splitlines()
    header = rows[0].split(",")
    states = [int(r.split(",")[header.index("states")]) for r in rows[1:]]
    assert len(states) == 3 and states[0] < states[1] < states[2]    # each round adds the policy's states
    assert (out / imitation.BEST).exists() and (out / imitation.CHECKPOINT).exists()
    assert {"eval/n4_ratio", "eval/n5_ratio"} <= set(header)             # both collections' held-out sets
    source = json.loads((out / "source.json").read_text())
    assert source["costs"] == "synthetic" and sorted(source["runs"]) == sorted([run, other])
    assert sorted(p.name for p in (out / imitation.AGGREGATE).iterdir()) == ["round_001.pt", "round_002.pt"]
    assert imitation.main(argv[:-2] + ["--rounds", "3"]) == 0         # resumes after round 2
    rows = (out / ppo.LOG).read_text().splitlines()
    assert len(rows) == 5
    assert int(rows[-1].split(",")[header.index("states")]) > states[2]  # rounds 1 and 2's states kept


def imitation_policy_path(tmp_path):
    """A tiny fresh policy saved as a checkpoint (dagger starts from one)."""
    from dual_arm_scheduler.learning.allocator.policy import save_policy

    inst, model = synthetic_instance(4, 0)
    probe = BatchedRearrangementEnv([inst], [model]).reset()
    policy = AllocatorPolicy(PolicyConfig(f_task=probe.task_features.shape[-1] + 1,
                                          f_depot=probe.depot_features.shape[-1], d_model=16, n_heads=2, d_coop=8))
    save_policy(policy, tmp_path / "tiny.pt")
    return tmp_path / "tiny.pt"
