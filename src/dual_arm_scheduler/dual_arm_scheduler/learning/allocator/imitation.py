"""Imitation of strong plans for the allocator: expert schedules collected across sizes, then
DAgger on the exact DP (what the shipped ``allocator.pt`` was trained with) or behaviour cloning.

Three commands, each resumable (a second call with the same run directory continues)::

    nice -n 10 python -m dual_arm_scheduler.learning.allocator.imitation collect --run-dir runs/imitation \
        --sizes 6,10,20,30,40 --instances 256
    nice -n 10 python -m dual_arm_scheduler.learning.allocator.imitation dagger --run-dir runs/imitation \
        --out-dir runs/imitation_dagger --init-from src/dual_arm_scheduler/models/allocator_ppo.pt --pair-scores true
    nice -n 10 python -m dual_arm_scheduler.learning.allocator.imitation train --run-dir runs/imitation \
        --init-from src/dual_arm_scheduler/models/allocator_ppo.pt
    python -m dual_arm_scheduler.learning.allocator.ppo export --run-dir runs/imitation_dagger \
        --checkpoint runs/imitation_dagger/best.pt --out my_allocator.pt

Why: PPO at n = 10 plus short fine-tunes left the policy 4-6 % behind perfect matching at n >= 20
(issue 14), and PPO across five sizes needs hours of CPU per improvement. A supervised signal is
far denser: every decision of a strong plan says which joint action to take. The experts are the
exact DP where it reaches (``exact_max_n``: optimal plans) and ``expert`` (default ``matching+ls``
under the work budget, the best classical plan) above; both plan on the same cost model the
environment steps on, so every expert action is legal in the environment (an instance whose plan
is not is dropped from training and counted).

``collect`` plans each instance with its expert and replays the plan in a lazy-table
``BatchedRearrangementEnv`` (which tabulates exactly the location pairs the plan visits); a shard
of ``shard_size`` instances (the environment, the expert's joint actions, its cost) is one file,
so an interrupted collection loses at most one shard. ``dagger`` samples the policy on the DP's
instances and teaches every state it visits the DP's value of each action (soft targets), so the
policy learns where it goes, not only along the expert's path. ``train`` replays each shard once to build
its decision states, then runs epochs of cross-entropy between the policy's joint distribution and
the expert's joint action (one minibatch = one decision step of one shard, as PPO's minibatches),
plus a regression of the value head on the expert's return-to-go (so a PPO fine-tune started from
the result, ``ppo --init-from``, starts with a critic); on this project's data it did not beat its
starting policy (models/allocator.md, stage 5). After each epoch or round the policy decodes the
held-out shards greedily; ``best.pt`` keeps the one with the lowest mean score over sizes
(cost / expert cost per instance, a run that dead-ends scored 2.0). The checkpoints have PPO's
keys: ``ppo export`` ships them, ``ppo --init-from`` fine-tunes them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dual_arm_scheduler.core.problem import BatchedRearrangementEnv
from dual_arm_scheduler.core.state import task_to_cell
from dual_arm_scheduler.learning.allocator.instances import InstanceSource, instance_source
from dual_arm_scheduler.learning.allocator.ppo import (append_log, collect_rollout, dataclass_parser, restore_rng,
                                                       rng_states)
from dual_arm_scheduler.learning.allocator.policy import (AllocatorPolicy, PolicyConfig, PolicyInput,
                                                          compact_observation, expand_actions,
                                                          observation_from_state, policy_from_checkpoint,
                                                          select_actions)

#: Seeds of the instances (k-th instance of size n): training and held-out never meet, nor meet
#: PPO's (1,000,000 / 10,000,000 on) or the benchmark's (90,000,000 on).
TRAIN_SEED_BASE = 2_000_000
HELD_OUT_SEED_BASE = 20_000_000
FAILED_RUN_SCORE = 2.0   # held-out score of a greedy decoding that dead-ends (cost / expert cost)

CHECKPOINT = "checkpoint.pt"
AGGREGATE = "aggregate"   # dagger: the states each round labelled, kept so a resumed run trains on all of them
BEST = "best.pt"


def _sizes(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"sizes must be comma-separated task counts like '6,10,20', got {text!r}") from None
    if not sizes or min(sizes) < 1:
        raise ValueError(f"sizes must be positive task counts, got {text!r}")
    return sizes


@dataclass
class CollectArgs:
    """Arguments of ``collect`` (each field is a command-line option, '_' written as '-')."""

    run_dir: str = "runs/imitation"
    """Where the shards go (``demos/`` and ``held_out/``)."""
    sizes: str = "6,10,20,30,40"
    """Task counts to collect, comma-separated."""
    instances: int = 256
    """Training instances per size."""
    held_out: int = 32
    """Held-out instances per size (seeds disjoint from training)."""
    shard_size: int = 32
    """Instances per shard file (one batched environment)."""
    expert: str = "matching+ls"
    """Expert method above ``exact_max_n`` (a `methods` name; searching methods run under the work
    budget, so a plan does not depend on the machine's load)."""
    exact_max_n: int = 10
    """Sizes up to this are planned by the exact DP (optimal on the cost model)."""
    costs: str = "predicted"
    """Cost source of the instances ('predicted': the shipped predictor on the cell's scenarios;
    'synthetic': Cartesian costs on sampled boxes, for tests)."""
    predictor_path: str | None = None
    """Cost-predictor checkpoint for --costs predicted (default: the shipped one)."""
    cell_config: str | None = None
    """Cell YAML the instances come from (default: the package's cell)."""
    threads: int = 1
    """torch intra-op threads."""

    def __post_init__(self) -> None:
        _sizes(self.sizes)
        if self.instances < 0 or self.held_out < 0 or self.shard_size < 1:
            raise ValueError("instances and held_out must be >= 0 and shard_size >= 1")


@dataclass
class TrainArgs:
    """Arguments of ``train`` (each field is a command-line option, '_' written as '-')."""

    run_dir: str = "runs/imitation"
    """The collection's run directory; checkpoints, args and the CSV log go there too."""
    init_from: str | None = None
    """Start from these policy weights (e.g. the shipped allocator.pt); None = a fresh network."""
    seed: int = 1
    """Seed of torch, numpy and random (shard and step order)."""
    epochs: int = 20
    """Passes over the training shards."""
    learning_rate: float = 2e-4
    """Adam learning rate."""
    max_grad_norm: float = 0.5
    """Gradient clipping."""
    vf_coef: float = 0.5
    """Weight of the value head's regression on the expert's return-to-go (the critic is detached
    from the encoders, so it does not pull on the policy)."""
    max_minutes: float = 0.0
    """Stop after this many minutes of this process (0 = no limit); a resumed run continues."""
    threads: int = 1
    """torch intra-op threads."""
    d_model: int = 64
    """Node embedding width of a fresh network (ignored with --init-from: the checkpoint's config)."""
    n_heads: int = 4
    d_coop: int = 32
    coop_encoder: str = "attention"
    action_generator: str = "attention"
    pair_scores: bool = False
    """Give the network a score per joint action (``PolicyConfig.pair_scores``); added to an
    --init-from checkpoint without one, zero-initialized."""


def _parse(cls, argv: list[str]):
    prog = f"imitation {cls.__name__.replace('Args', '').lower()}"
    return cls(**vars(dataclass_parser(cls, prog, cls.__doc__).parse_args(argv)))


# --------------------------------------------------------------------------------------------------
# Collection: expert plans replayed in lazy batched environments
# --------------------------------------------------------------------------------------------------
def expert_name(n: int, args: CollectArgs) -> str:
    return "exact" if n <= args.exact_max_n else args.expert


def expert_actions(method: str, instance, model) -> tuple[list[tuple[int, int]], float] | None:
    """The expert's plan on the cost model as cell-index joint actions, and its cost (s); None when
    the expert finds no plan."""
    from dual_arm_scheduler.methods import WorkBudget, make_allocator, plan

    schedule = plan(make_allocator(method, budget=WorkBudget()), instance, model)
    if not schedule.success:
        return None
    n = instance.n
    return [(task_to_cell(a, n), task_to_cell(b, n)) for a, b in schedule.steps], float(schedule.cost_s)


def replay_expert(env: BatchedRearrangementEnv, plans: list[list[tuple[int, int]] | None]
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Step ``env`` through every instance's plan at once (padded with idle steps after its end).

    Returns (actions long [B, n, 2], ok bool [B]): ok is False for an instance without a plan, whose
    plan takes a joint action the environment masks, or that does not finish; such an instance
    takes its first legal action instead (it must stay legal to keep the batch stepping) and is left
    out of training."""
    n, b = env.n, env.batch_size
    actions = torch.full((b, n, 2), n, dtype=torch.long)
    ok = torch.tensor([p is not None and 0 < len(p) <= n for p in plans])
    for k, p in enumerate(plans):
        if ok[k]:
            actions[k, :len(p)] = torch.as_tensor(p, dtype=torch.long)
    state = env.reset()
    rows = torch.arange(b)
    for t in range(n):
        if bool(state.finished.all()):
            break
        act = actions[:, t].clone()
        legal = state.mask[rows, act[:, 0], act[:, 1]]
        off = ~state.finished & ~legal
        for k in off.nonzero().squeeze(1).tolist():
            ok[k] = False
            act[k] = state.mask[k].nonzero()[0]
            actions[k, t] = act[k]
        state, _, _ = env.step(act)
    return actions, ok & state.success


def shard_path(run_dir: Path, part: str, n: int, index: int) -> Path:
    return run_dir / part / f"n{n:02d}_{index:03d}.pt"


def collect_shard(source: InstanceSource, n: int, seeds: list[int], method: str) -> dict:
    """One shard: the instances of ``seeds``, their expert plans, replayed in a lazy environment."""
    pairs = [source(n, s) for s in seeds]
    results = [expert_actions(method, inst, model) for inst, model in pairs]
    env = BatchedRearrangementEnv([p[0] for p in pairs], [p[1] for p in pairs], lazy_tables=True)
    actions, ok = replay_expert(env, [r[0] if r else None for r in results])
    cost = torch.tensor([r[1] if r else math.inf for r in results])
    replayed = env.state.cost_s
    # the environment and the planning loop price the same plan on the same model
    same = torch.isclose(replayed, cost, rtol=1e-3, atol=1e-3) | ~ok
    if not bool(same.all()):
        k = int((~same).nonzero()[0, 0])
        raise RuntimeError(f"seed {seeds[k]}: the environment prices the expert plan {float(replayed[k]):.3f} s, "
                           f"the planning loop {float(cost[k]):.3f} s: they must agree")
    return {"n": n, "seeds": seeds, "expert": method, "env": env, "actions": actions, "ok": ok,
            "expert_cost_s": cost}


SOURCE_FIELDS = ("costs", "predictor_path", "cell_config", "expert", "exact_max_n")


def _record_source(run_dir: Path, args: CollectArgs) -> None:
    """Write what the run's shards come from to ``source.json``; refuse a collection into the same
    run with other costs or experts (collections of other sizes may run side by side)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "source.json"
    mine = {k: getattr(args, k) for k in SOURCE_FIELDS}
    if path.exists():
        theirs = json.loads(path.read_text())
        if theirs != mine:
            raise ValueError(f"{run_dir} holds shards from {theirs}, not {mine}: use another --run-dir")
        return
    path.write_text(json.dumps(mine, indent=2))


def collect(args: CollectArgs) -> dict[str, int]:
    """Collect every missing shard; returns counts (shards written, instances dropped)."""
    torch.set_num_threads(args.threads)
    run_dir = Path(args.run_dir)
    _record_source(run_dir, args)
    source = instance_source(args.costs, args.predictor_path, args.cell_config)
    written = dropped = 0
    for n in _sizes(args.sizes):
        for part, count, base in (("held_out", args.held_out, HELD_OUT_SEED_BASE),
                                  ("demos", args.instances, TRAIN_SEED_BASE)):
            for index in range(math.ceil(count / args.shard_size)):
                path = shard_path(run_dir, part, n, index)
                if path.exists():
                    continue
                first = index * args.shard_size
                seeds = [base + 10_000 * n + k for k in range(first, min(first + args.shard_size, count))]
                start = time.time()
                shard = collect_shard(source, n, seeds, expert_name(n, args))
                shard["args"] = dataclasses.asdict(args)
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(".tmp")
                torch.save(shard, str(tmp))
                os.replace(tmp, path)
                written += 1
                dropped += int((~shard["ok"]).sum())
                print(f"{path.name} ({part}): {len(seeds)} instances, expert {shard['expert']}, "
                      f"{int(shard['ok'].sum())} usable, mean expert cost "
                      f"{float(shard['expert_cost_s'][shard['ok']].mean()):.2f} s, {time.time() - start:.0f} s",
                      flush=True)
    return {"shards_written": written, "instances_dropped": dropped}


# --------------------------------------------------------------------------------------------------
# Training: cross-entropy on the expert's joint actions
# --------------------------------------------------------------------------------------------------
@dataclass
class DecisionBatch:
    """The live decision states of one step of one shard, with the expert's choice."""

    obs: PolicyInput          # compact (done tasks dropped)
    target: torch.Tensor      # long [B'], flat joint-action index in the compact input
    return_to_go: torch.Tensor  # [B'], sum of the environment's rewards from this step on


def decision_batches(shard: dict) -> list[DecisionBatch]:
    """Replay a shard's expert plans and keep, per step, the states of its usable instances."""
    env: BatchedRearrangementEnv = shard["env"]
    actions, ok = shard["actions"], shard["ok"]
    n = env.n
    state = env.reset()
    steps, rewards = [], []
    for t in range(n):
        rows = (~state.finished & ok).nonzero().squeeze(1)
        if rows.numel():
            obs, index = compact_observation(observation_from_state(state).index(rows))
            act = actions[rows, t]
            # real choice -> its position among the compact choices
            ci = (index == act[:, :1]).float().argmax(1)
            cj = (index == act[:, 1:]).float().argmax(1)
            steps.append((rows, obs, ci * index.shape[1] + cj))
        state, reward, _ = env.step(actions[:, t])
        rewards.append(reward)
        if bool(state.finished.all()):
            break
    rtg = torch.stack(rewards).flip(0).cumsum(0).flip(0)    # [T, B]
    return [DecisionBatch(obs, target, rtg[t, rows]) for t, (rows, obs, target) in enumerate(steps)]


def imitation_loss(policy: AllocatorPolicy, batch: DecisionBatch, vf_coef: float) -> tuple[torch.Tensor, dict]:
    """Cross-entropy of the joint distribution on the expert's action + value regression."""
    out = policy(batch.obs)
    logp = out.joint_logp.gather(1, batch.target[:, None]).squeeze(1)
    if not bool(torch.isfinite(logp).all()):
        raise RuntimeError("an expert action has probability 0 under the mask: the shard disagrees with the rules")
    ce = -logp.mean()
    v_loss = 0.5 * ((out.value - batch.return_to_go) ** 2).mean()
    agree = (out.joint_logp.argmax(1) == batch.target).float().mean()
    return ce + vf_coef * v_loss, {"ce": ce.item(), "value_loss": v_loss.item(), "agreement": agree.item()}


@torch.no_grad()
def held_out_scores(policy: AllocatorPolicy, shards: list[dict]) -> dict[int, dict[str, float]]:
    """Greedy decoding on the held-out shards, per size: mean score (cost / expert cost, a dead end
    scored ``FAILED_RUN_SCORE``), mean ratio over the finished runs, success rate."""
    policy.eval()
    per_size: dict[int, list[tuple[float, bool]]] = {}
    for shard in shards:
        ev = collect_rollout(policy, shard["env"], greedy=True)
        for ok, cost, expert, success in zip(shard["ok"].tolist(), ev.episode_cost_s.tolist(),
                                             shard["expert_cost_s"].tolist(), ev.success.tolist()):
            if ok:
                per_size.setdefault(shard["n"], []).append((cost / expert if success else math.nan, success))
    out = {}
    for n, rows in sorted(per_size.items()):
        ratios = [r for r, s in rows if s]
        out[n] = {"score": float(np.mean([r if s else FAILED_RUN_SCORE for r, s in rows])),
                  "ratio": float(np.mean(ratios)) if ratios else math.nan,
                  "success": float(np.mean([s for _, s in rows]))}
    return out


def load_shards(run_dir: Path, part: str) -> list[dict]:
    paths = sorted((run_dir / part).glob("n*_*.pt"))
    return [torch.load(str(p), weights_only=False) for p in paths]


def _save(run_dir: Path, name: str, policy: AllocatorPolicy, optimizer, args: TrainArgs, counters: dict,
          sizes: str) -> None:
    """PPO's checkpoint keys, so that ``ppo export`` and ``ppo --init-from`` take it."""
    source = json.loads((run_dir / "source.json").read_text())
    blob = {"config": dataclasses.asdict(policy.config), "state_dict": policy.state_dict(),
            "optimizer": optimizer.state_dict(),
            "args": {"costs": source["costs"], "predictor_path": source["predictor_path"],
                     "cell_config": source["cell_config"], "init_from": args.init_from,
                     "n_tasks": sizes, "seed": args.seed, "imitation": dataclasses.asdict(args),
                     "source": source},
            "meta": dict(counters),
            "rng": rng_states()}
    tmp = run_dir / (name + ".tmp")
    torch.save(blob, str(tmp))
    os.replace(tmp, run_dir / name)


def _optimizer_and_counters(policy: AllocatorPolicy, learning_rate: float, resume: dict | None):
    """Adam and the run's counters, fresh or as a checkpoint left them (the RNG streams too)."""
    optimizer = torch.optim.Adam(policy.parameters(), lr=learning_rate, eps=1e-5)
    counters = {"iteration": 0, "episodes": 0, "global_step": 0, "wall_s": 0.0, "best_score": math.inf}
    if resume is not None:
        optimizer.load_state_dict(resume["optimizer"])
        counters.update(resume["meta"])
        restore_rng(resume["rng"])
    return optimizer, counters


def _gradient_step(policy: AllocatorPolicy, optimizer, loss: torch.Tensor, max_grad_norm: float) -> None:
    optimizer.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(policy.parameters(), max_grad_norm)
    optimizer.step()


def _log_and_save(run_dir: Path, row: dict, policy: AllocatorPolicy, optimizer, args, counters: dict,
                  sizes: str) -> None:
    """Log an epoch's or round's row; keep the checkpoint, and ``best.pt`` when its held-out score
    is the lowest so far."""
    append_log(run_dir, row)
    if row["eval/score"] < counters["best_score"]:
        counters["best_score"] = row["eval/score"]
        _save(run_dir, BEST, policy, optimizer, args, counters, sizes)
    _save(run_dir, CHECKPOINT, policy, optimizer, args, counters, sizes)


def _eval_row(scores: dict[int, dict[str, float]]) -> dict:
    row = {"eval/score": float(np.mean([s["score"] for s in scores.values()])) if scores else math.nan}
    for n, s in scores.items():
        row[f"eval/n{n}_ratio"] = round(s["ratio"], 4)
        row[f"eval/n{n}_success"] = round(s["success"], 3)
    return row


def train(args: TrainArgs) -> Path:
    """Run (or resume) behaviour cloning on the run directory's shards; returns the checkpoint path."""
    torch.set_num_threads(args.threads)
    run_dir = Path(args.run_dir)
    train_shards = load_shards(run_dir, "demos")
    held_out = load_shards(run_dir, "held_out")
    if not train_shards:
        raise FileNotFoundError(f"no training shards in {run_dir / 'demos'}: run `imitation collect` first")
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    ckpt_path = run_dir / CHECKPOINT
    resume = torch.load(str(ckpt_path), weights_only=False) if ckpt_path.exists() else None
    if resume is not None:
        policy = policy_from_checkpoint(resume)
    elif args.init_from:
        policy = policy_from_checkpoint(torch.load(args.init_from, weights_only=False), args.pair_scores)
    else:
        probe = train_shards[0]["env"].reset()
        policy = AllocatorPolicy(PolicyConfig(
            f_task=probe.task_features.shape[-1] + 1, f_depot=probe.depot_features.shape[-1],
            d_model=args.d_model, n_heads=args.n_heads, d_coop=args.d_coop,
            coop_encoder=args.coop_encoder, action_generator=args.action_generator,
            pair_scores=args.pair_scores))
    optimizer, counters = _optimizer_and_counters(policy, args.learning_rate, resume)
    if resume is not None:
        print(f"resumed {ckpt_path} after epoch {counters['iteration']}", flush=True)
    (run_dir / "train_args.json").write_text(json.dumps(dataclasses.asdict(args), indent=2))
    sizes = ",".join(str(n) for n in sorted({s["n"] for s in train_shards}))
    batches = [b for shard in train_shards for b in decision_batches(shard)]
    instances = sum(int(s["ok"].sum()) for s in train_shards)
    print(f"{len(train_shards)} training shards, {instances} usable instances, "
          f"{sum(b.target.numel() for b in batches)} expert decisions", flush=True)
    if resume is None:
        scores = held_out_scores(policy, held_out)
        append_log(run_dir, {"iteration": 0, "episodes": 0, "global_step": 0, "wall_s": 0.0, "ce": math.nan,
                              "value_loss": math.nan, "agreement": math.nan, **_eval_row(scores)})
        print(f"epoch 0 (initial policy): {scores}", flush=True)
    start, wall0 = time.time(), float(counters["wall_s"])
    while counters["iteration"] < args.epochs:
        if args.max_minutes and time.time() - start > args.max_minutes * 60:
            break
        policy.train()
        metrics: dict[str, list[float]] = {"ce": [], "value_loss": [], "agreement": []}
        for k in torch.randperm(len(batches)).tolist():
            loss, m = imitation_loss(policy, batches[k], args.vf_coef)
            _gradient_step(policy, optimizer, loss, args.max_grad_norm)
            for key, v in m.items():
                metrics[key].append(v)
        counters["iteration"] += 1
        counters["episodes"] += instances
        counters["global_step"] += sum(b.target.numel() for b in batches)
        counters["wall_s"] = wall0 + time.time() - start
        scores = held_out_scores(policy, held_out)
        row = {"iteration": counters["iteration"], "episodes": counters["episodes"],
               "global_step": counters["global_step"], "wall_s": round(counters["wall_s"], 1),
               **{k: float(np.mean(v)) for k, v in metrics.items()}, **_eval_row(scores)}
        _log_and_save(run_dir, row, policy, optimizer, args, counters, sizes)
        print(f"epoch {counters['iteration']}: ce {row['ce']:.3f} agree {row['agreement']:.3f} "
              f"held-out {json.dumps({n: round(s['score'], 4) for n, s in scores.items()})} "
              f"({row['wall_s']:.0f} s)", flush=True)
    _save(run_dir, CHECKPOINT, policy, optimizer, args, counters, sizes)
    return ckpt_path


# --------------------------------------------------------------------------------------------------
# DAgger on the exact DP: the policy's own states, taught every action's optimal value
# --------------------------------------------------------------------------------------------------
@dataclass
class DaggerArgs:
    """Arguments of ``dagger`` (each field is a command-line option, '_' written as '-')."""

    run_dir: str = "runs/imitation"
    """The collection's run directory, or several, comma-separated (e.g. one on predicted and one on
    synthetic costs, so that the policy keeps working on both): their exact-expert training shards
    are the instances, their held-out shards (every size) the evaluation."""
    out_dir: str = "runs/imitation_dagger"
    """Checkpoints, args and the CSV log."""
    init_from: str | None = None
    """Start from these policy weights (e.g. the shipped allocator.pt)."""
    seed: int = 1
    """Seed of torch, numpy and random (sampling and batch order)."""
    rounds: int = 10
    """Rounds of (sample the policy on every instance, label its states, train)."""
    epochs_per_round: int = 2
    """Passes over all states gathered so far, per round."""
    temperature_s: float = 0.05
    """Target p(a) ~ exp(-(Q(a) - min Q) / temperature_s): actions within a few temperatures of the
    optimum share the mass (ties are not forced apart), worse ones get almost none."""
    learning_rate: float = 2e-4
    """Adam learning rate."""
    max_grad_norm: float = 0.5
    """Gradient clipping."""
    max_minutes: float = 0.0
    """Stop after this many minutes of this process (0 = no limit); a resumed run continues."""
    threads: int = 1
    """torch intra-op threads."""
    pair_scores: bool = False
    """Add the per-joint-action score head (``PolicyConfig.pair_scores``) to an --init-from
    checkpoint without one, zero-initialized."""


@dataclass
class SoftBatch:
    """Decision states of one step of one shard with a target distribution over their actions."""

    obs: PolicyInput              # compact
    target: torch.Tensor          # [B', M+1 * M+1], sums to 1 over each row's legal actions


def exact_tables(env: BatchedRearrangementEnv) -> list:
    """The DP's value table of every instance of a lazy-table environment (its own cost models)."""
    from dual_arm_scheduler.methods.exact import ExactValueTable

    return [ExactValueTable(inst, model) for inst, model in zip(env.instances, env.tables.models)]


def soft_targets(tables: list, state, rows: torch.Tensor, index: torch.Tensor,
                 temperature_s: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Target distributions [B', (M+1)^2] over the compact actions of the states ``rows`` of the
    batched ``state`` and which rows have one (a state from which nothing completes has none)."""
    from dual_arm_scheduler.core.state import RearrangementState, index_locs

    n = state.done.shape[1]
    out, keep = [], []
    for k, row in enumerate(rows.tolist()):
        here = RearrangementState(state.done[row].numpy().copy(),
                                  tuple(int(x) for x in index_locs(state.loc[row].numpy(), n)))
        q = torch.as_tensor(tables[row].action_values(here), dtype=torch.float64)
        q = q[index[k][:, None], index[k][None, :]].flatten()
        finite = torch.isfinite(q)
        keep.append(bool(finite.any()))
        logits = torch.where(finite, -(q - q[finite].min()) / temperature_s, float("-inf")) if keep[-1] \
            else torch.zeros_like(q)
        out.append(torch.softmax(logits, 0).float())
    return torch.stack(out), torch.tensor(keep)


@torch.no_grad()
def dagger_batches(policy: AllocatorPolicy | None, shard: dict, tables: list, temperature_s: float,
                   generator: torch.Generator | None = None) -> list[SoftBatch]:
    """Walk every instance of ``shard`` (sampling the policy; with ``policy`` None, along the
    expert's plans) and label each state it visits with the DP's soft targets."""
    env: BatchedRearrangementEnv = shard["env"]
    n = env.n
    state = env.reset()
    batches = []
    for t in range(n):
        rows = (~state.finished).nonzero().squeeze(1)
        if not rows.numel():
            break
        obs, index = compact_observation(observation_from_state(state).index(rows))
        target, keep = soft_targets(tables, state, rows, index, temperature_s)
        if bool(keep.any()):
            batches.append(SoftBatch(obs.index(keep.nonzero().squeeze(1)), target[keep]))
        act = torch.full((env.batch_size, 2), n, dtype=torch.long)
        if policy is None:
            act[rows] = shard["actions"][rows, t]
        else:
            chosen, _ = select_actions(policy(obs).joint_logp, obs.mask, greedy=False, generator=generator)
            act[rows] = expand_actions(chosen, index)
        state, _, _ = env.step(act)
    return batches


def _round_path(out_dir: Path, round_index: int) -> Path:
    return out_dir / AGGREGATE / f"round_{round_index:03d}.pt"


def _save_round(out_dir: Path, round_index: int, batches: list[SoftBatch]) -> None:
    """Keep one round's labelled states beside the checkpoint (DAgger's aggregate is the data)."""
    path = _round_path(out_dir, round_index)
    path.parent.mkdir(exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(batches, str(tmp))
    os.replace(tmp, path)


def _saved_rounds(out_dir: Path, rounds_done: int) -> list[SoftBatch]:
    """The labelled states of rounds 1..rounds_done, as a resumed run found them; a round saved
    after its checkpoint's round (an interruption between the two) is not the run's and is left
    out, to be written again. Says which rounds have no saved states."""
    batches, missing = [], []
    for k in range(1, rounds_done + 1):
        path = _round_path(out_dir, k)
        if path.exists():
            batches += torch.load(str(path), weights_only=False)
        else:
            missing.append(k)
    if missing:
        print(f"dagger: no saved states for rounds {missing} in {out_dir / AGGREGATE}; "
              f"training on the expert's and the other rounds' states", flush=True)
    return batches


def soft_loss(policy: AllocatorPolicy, batch: SoftBatch) -> torch.Tensor:
    """Cross-entropy of the policy's joint distribution against the soft target."""
    logp = policy(batch.obs).joint_logp
    return -torch.where(batch.target > 0, batch.target * logp, torch.zeros_like(logp)).sum(1).mean()


def _record_sources(out_dir: Path, run_dirs: list[Path]) -> None:
    """``source.json`` of a run trained on several collections: each one's, and the cost sources
    joined (what an exported checkpoint records as its ``costs``)."""
    sources = {str(d): json.loads((d / "source.json").read_text()) for d in run_dirs}
    first = next(iter(sources.values()))
    costs = "+".join(dict.fromkeys(s["costs"] for s in sources.values()))
    predicted = [s for s in sources.values() if s["costs"] == "predicted"]
    (out_dir / "source.json").write_text(json.dumps(
        {"costs": costs, "predictor_path": (predicted or [first])[0]["predictor_path"],
         "cell_config": first["cell_config"], "runs": sources}, indent=2))


def dagger(args: DaggerArgs) -> Path:
    """Run (or resume) DAgger with the exact DP as the teacher; returns the checkpoint path."""
    torch.set_num_threads(args.threads)
    run_dirs, out_dir = [Path(d) for d in args.run_dir.split(",") if d.strip()], Path(args.out_dir)
    shards = [s for d in run_dirs for s in load_shards(d, "demos") if s["expert"] == "exact"]
    held_out = [s for d in run_dirs for s in load_shards(d, "held_out")]
    if not shards:
        raise FileNotFoundError(f"no exact-expert training shards in {args.run_dir} (demos/): run `imitation collect` "
                                "with sizes up to --exact-max-n first")
    out_dir.mkdir(parents=True, exist_ok=True)
    _record_sources(out_dir, run_dirs)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    ckpt_path = out_dir / CHECKPOINT
    resume = torch.load(str(ckpt_path), weights_only=False) if ckpt_path.exists() else None
    blob = resume or (torch.load(args.init_from, weights_only=False) if args.init_from else None)
    if blob is None:
        raise ValueError("dagger starts from a policy: give --init-from (e.g. the shipped allocator.pt)")
    policy = policy_from_checkpoint(blob, args.pair_scores)
    optimizer, counters = _optimizer_and_counters(policy, args.learning_rate, resume)
    (out_dir / "dagger_args.json").write_text(json.dumps(dataclasses.asdict(args), indent=2))
    sizes = ",".join(str(n) for n in sorted({s["n"] for s in shards}))
    start, wall0 = time.time(), float(counters["wall_s"])
    tables = [exact_tables(s["env"]) for s in shards]
    data = [b for s, tab in zip(shards, tables) for b in dagger_batches(None, s, tab, args.temperature_s)]
    print(f"{len(shards)} shards (n = {sizes}), {sum(s['env'].batch_size for s in shards)} instances, "
          f"{sum(b.target.shape[0] for b in data)} expert states", flush=True)
    data += _saved_rounds(out_dir, counters["iteration"])
    if resume is None:
        scores = held_out_scores(policy, held_out)
        append_log(out_dir, {"iteration": 0, "episodes": 0, "global_step": 0, "wall_s": 0.0, "loss": math.nan,
                             "states": sum(b.target.shape[0] for b in data), **_eval_row(scores)})
        print(f"round 0 (initial policy): {json.dumps({n: round(s['score'], 4) for n, s in scores.items()})}", flush=True)
    while counters["iteration"] < args.rounds:
        if args.max_minutes and time.time() - start > args.max_minutes * 60:
            break
        policy.eval()
        new = [b for s, tab in zip(shards, tables) for b in dagger_batches(policy, s, tab, args.temperature_s, gen)]
        _save_round(out_dir, counters["iteration"] + 1, new)
        data += new
        policy.train()
        losses = []
        for _ in range(args.epochs_per_round):
            for k in torch.randperm(len(data)).tolist():
                loss = soft_loss(policy, data[k])
                _gradient_step(policy, optimizer, loss, args.max_grad_norm)
                losses.append(loss.item())
        counters["iteration"] += 1
        counters["episodes"] += sum(s["env"].batch_size for s in shards)
        counters["global_step"] += sum(b.target.shape[0] for b in data) * args.epochs_per_round
        counters["wall_s"] = wall0 + time.time() - start
        scores = held_out_scores(policy, held_out)
        row = {"iteration": counters["iteration"], "episodes": counters["episodes"],
               "global_step": counters["global_step"], "wall_s": round(counters["wall_s"], 1),
               "loss": float(np.mean(losses)), "states": sum(b.target.shape[0] for b in data), **_eval_row(scores)}
        _log_and_save(out_dir, row, policy, optimizer, args, counters, sizes)
        print(f"round {counters['iteration']}: loss {row['loss']:.3f}, {row['states']} states, held-out "
              f"{json.dumps({n: round(s['score'], 4) for n, s in scores.items()})} ({row['wall_s']:.0f} s)", flush=True)
    _save(out_dir, CHECKPOINT, policy, optimizer, args, counters, sizes)
    return ckpt_path


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    usage = "usage: imitation {collect,train,dagger} [options]  (--help after the command lists them)"
    if argv[:1] in (["-h"], ["--help"]):
        print(f"{usage}\n\n{__doc__}")
        return 0
    if not argv or argv[0] not in ("collect", "train", "dagger"):
        print(usage, file=sys.stderr)
        return 2
    command, rest = argv[0], argv[1:]
    try:
        if command == "collect":
            print(json.dumps(collect(_parse(CollectArgs, rest))))
        elif command == "train":
            train(_parse(TrainArgs, rest))
        else:
            dagger(_parse(DaggerArgs, rest))
    except (ValueError, FileNotFoundError) as exc:
        print(f"imitation {command}: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
