"""PPO training of the attention allocator, in CleanRL's single readable loop.

Run (in the background, resumable; a second call with the same ``--run-dir`` continues the run)::

    nice -n 10 python -m dual_arm_scheduler.learning.allocator.ppo --run-dir runs/allocator --n-tasks 10
    python -m dual_arm_scheduler.learning.allocator.ppo export --run-dir runs/allocator --out models/allocator.pt

Per-step PPO, not whole-episode: each joint action is one PPO action, advantages come from GAE with a
learned value of the state. Why: an episode at n = 10 has 5-10 decisions whose costs arrive step by
step; a per-step critic credits each decision with its own cost instead of the whole schedule's,
which is what makes PPO's many epochs over one batch of rollouts pay off on a CPU budget. The
episode-level alternative (REINFORCE with the episode return, as attention-learn-to-route) needs no
critic but far more episodes per improvement. gamma = 1 because the objective is the undiscounted
cumulative cost; lambda < 1 trades the critic's bias for variance.

One iteration = ``num_envs`` fresh episodes run to the end (an episode has at most n steps: every step
completes a task, or the episode ends with no legal action left), stored in preallocated buffers
[n, num_envs, ...]; the update uses only the live steps.
"""

from __future__ import annotations

import argparse
import csv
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
from torch import nn

from dual_arm_scheduler.core.problem import BatchedRearrangementEnv
from dual_arm_scheduler.learning.allocator.instances import InstanceSource, instance_source
from dual_arm_scheduler.learning.allocator.policy import (AllocatorPolicy, PolicyConfig, PolicyInput, compact_observation, expand_actions,
                     observation_from_state, policy_from_checkpoint, save_policy, select_actions)


@dataclass
class Args:
    """Arguments of a PPO run (each field is a command-line option, '_' written as '-')."""

    exp_name: str = "allocator_ppo"
    """Name of the experiment (part of the run name in the log)."""
    seed: int = 1
    """Seed of torch, numpy, random and of the training instances."""
    run_dir: str = "runs/allocator"
    """Where checkpoints, args.json, the CSV log and the PNG curve go. Resumes if a checkpoint exists."""
    threads: int = 1
    """torch intra-op threads (the machine has 2 cores shared with other work: 1 avoids contention)."""
    costs: str = "synthetic"
    """Training costs: 'synthetic' (Cartesian Euclidean on sampled boxes) or 'predicted' (the learned
    cost predictor on real scenarios)."""
    predictor_path: str | None = None
    """Cost-predictor checkpoint for --costs predicted (default: the shipped one)."""
    cell_config: str | None = None
    """Cell YAML the training instances come from (default: dual_arm_sim's config/cell.yaml); the
    predictor must have been trained for it (learning/cell_binding.py)."""
    init_from: str | None = None
    """Start a new run from these policy weights (e.g. a synthetic pre-training checkpoint)."""
    n_tasks: int = 10
    """Tasks per training instance (the paper trains at n = 10); the held-out evaluation's size."""
    mix_sizes: str = ""
    """Train across sizes: comma-separated task counts (e.g. '6,10,20,30,40'), one size per iteration
    in turn, each with its own pool of ``pool_size`` instances ('' = ``n_tasks`` alone). Sizes above
    about 25 need ``--costs predicted``: the synthetic source cannot pack more boxes in its region."""
    lazy_tables: bool = False
    """Tabulate an instance's costs per location pair when an episode first stands on it, instead of
    all (n+1)^4 cells up front (the batched environment's ``lazy_tables``): n = 40 pools fit."""
    pool_size: int = 1024
    """Training instances held at once; their cost tables are built once."""
    pool_refresh: int = 128
    """Instances of the pool replaced by fresh ones every ``refresh_every`` iterations (0 = fixed)."""
    refresh_every: int = 1
    """Iterations between pool refreshes (predicted costs take ~0.5 s per instance to tabulate)."""
    num_envs: int = 128
    """Episodes per iteration (one batched environment)."""
    total_iterations: int = 100_000
    """Stop after this many iterations (a wall-clock limit usually stops the run first)."""
    max_minutes: float = 0.0
    """Stop after this many minutes of this process (0 = no limit); a resumed run continues."""
    learning_rate: float = 1e-4
    """Adam learning rate."""
    gamma: float = 1.0
    """Discount: 1, the objective is the undiscounted cumulative cost."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    num_minibatches: int = 4
    """Minibatch size = live steps / this; each minibatch is drawn within one decision step."""
    update_epochs: int = 3
    """Epochs over each iteration's data."""
    norm_adv: bool = True
    """Normalize advantages per minibatch."""
    clip_coef: float = 0.2
    """PPO ratio clipping."""
    clip_vloss: bool = False
    """Clip the value loss as in CleanRL (off: returns are in seconds, not normalized, and the critic
    does not share gradients with the actor)."""
    failure_penalty: float = 2.0
    """Extra reward penalty per task left undone when an episode dead-ends, on top of the paper's
    c_p = n_undone / n (which the environment applies). In our units (reward = -seconds / 2, about
    -0.7 per task) c_p alone makes a dead end cheaper than finishing the work; this makes it dearer."""
    ent_coef: float = 0.01
    """Entropy bonus of the joint-action distribution."""
    vf_coef: float = 0.5
    """Value-loss weight (actor and critic share the encoders)."""
    max_grad_norm: float = 0.5
    """Gradient clipping."""
    target_kl: float | None = 0.05
    """Stop the epochs of an iteration early when approx-KL exceeds this (None = never)."""
    d_model: int = 64
    """Node embedding width (the paper: 128; 64 fits the CPU budget of this project's training)."""
    n_heads: int = 4
    """Heads of the node attention layers."""
    d_coop: int = 32
    """Cell embedding width of the coop encoder."""
    coop_encoder: str = "attention"
    """'attention' or 'mlp' (Table II ablation)."""
    action_generator: str = "attention"
    """'attention' or 'mlp' (Table II ablation)."""
    checkpoint_every: int = 5
    """Iterations between checkpoints (and PNG curve refreshes)."""
    eval_every: int = 10
    """Iterations between greedy evaluations on the fixed held-out set."""
    eval_instances: int = 128
    """Size of the held-out evaluation set (seeds disjoint from training)."""

    def __post_init__(self) -> None:
        sizes = self.train_sizes  # raises on a malformed list
        if any(n < 1 for n in sizes):
            raise ValueError(f"mix_sizes must be positive task counts, got {self.mix_sizes!r}")
        if self.num_envs > self.pool_size:
            raise ValueError(f"num_envs ({self.num_envs}) must not exceed pool_size ({self.pool_size})")
        if self.pool_size % self.num_envs:
            raise ValueError(f"pool_size ({self.pool_size}) must be a multiple of num_envs ({self.num_envs})")
        if self.pool_refresh % self.num_envs and self.pool_refresh:
            raise ValueError(f"pool_refresh ({self.pool_refresh}) must be 0 or a multiple of num_envs")


    @property
    def train_sizes(self) -> tuple[int, ...]:
        """The task counts trained on, in the order iterations take them."""
        if not self.mix_sizes.strip():
            return (self.n_tasks,)
        try:
            return tuple(int(x) for x in self.mix_sizes.split(","))
        except ValueError:
            raise ValueError(f"mix_sizes must be comma-separated integers like '6,10,20', got {self.mix_sizes!r}") from None


EVAL_SEED_OFFSET = 10_000_000  # evaluation instances use seeds from here: never seen in training


def dataclass_parser(cls, prog: str | None = None, description: str | None = None,
                     types: dict | None = None) -> argparse.ArgumentParser:
    """A parser with one option per field of the dataclass ``cls`` ('_' written as '-'): booleans
    read 1/true/yes, fields defaulting to None read strings, ``types`` overrides a field's parser."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    for f in dataclasses.fields(cls):
        if types and f.name in types:
            kind = types[f.name]
        elif isinstance(f.default, bool):
            kind = lambda text: text.lower() in ("1", "true", "yes")  # noqa: E731
        else:
            kind = str if f.default is None else type(f.default)
        parser.add_argument("--" + f.name.replace("_", "-"), type=kind, default=f.default)
    return parser


def parse_args(argv: list[str] | None = None) -> Args:
    """Command line -> Args, one option per dataclass field."""
    parser = dataclass_parser(Args, description=__doc__.split("\n\n")[0],
                              types={"target_kl": lambda s: None if s.lower() == "none" else float(s)})
    return Args(**vars(parser.parse_args(argv)))


def policy_config(args: Args, f_task: int, f_depot: int) -> PolicyConfig:
    return PolicyConfig(f_task=f_task, f_depot=f_depot, d_model=args.d_model, n_heads=args.n_heads,
                        d_coop=args.d_coop,
                        coop_encoder=args.coop_encoder, action_generator=args.action_generator)


# --------------------------------------------------------------------------------------------------
# Instance pool: batched environments whose cost tables are built once
# --------------------------------------------------------------------------------------------------
class EnvPool:
    """``pool_size / num_envs`` batched environments; ``refresh`` rebuilds the oldest ones."""

    def __init__(self, source: InstanceSource, n: int, num_envs: int, pool_size: int, first_seed: int,
                 lazy_tables: bool = False):
        self.source, self.n, self.num_envs, self.lazy_tables = source, n, num_envs, lazy_tables
        self.next_seed = first_seed
        self.envs = [self._build() for _ in range(pool_size // num_envs)]
        self.cursor = 0

    def _build(self) -> BatchedRearrangementEnv:
        pairs = [self.source(self.n, self.next_seed + k) for k in range(self.num_envs)]
        self.next_seed += self.num_envs
        return BatchedRearrangementEnv([p[0] for p in pairs], [p[1] for p in pairs], lazy_tables=self.lazy_tables)

    def next_env(self) -> BatchedRearrangementEnv:
        env = self.envs[self.cursor]
        self.cursor = (self.cursor + 1) % len(self.envs)
        return env

    def refresh(self, count: int) -> None:
        """Replace ``count`` instances (whole environments), oldest first."""
        for _ in range(count // self.num_envs):
            self.envs[self.cursor] = self._build()
            self.cursor = (self.cursor + 1) % len(self.envs)


POOL_CACHE = "pool.pt"


def _pool_key(args: Args, n: int) -> dict:
    """What a cached pool of size n was built with (a cache made otherwise is rebuilt)."""
    return {"costs": args.costs, "predictor_path": args.predictor_path, "n": n,
            **({"cell_config": args.cell_config} if args.cell_config else {}),
            "num_envs": args.num_envs, "pool_size": args.pool_size, "eval_instances": args.eval_instances,
            "seed": args.seed, **({"lazy_tables": True} if args.lazy_tables else {})}


def _load_or_build_pool(run_dir: Path, args: Args, source: InstanceSource, n: int, first_seed: int) -> EnvPool:
    """The training pool of size n, cached in the run directory: tabulating predicted costs takes
    minutes, and a resumed run should not pay it again."""
    key = _pool_key(args, n)
    path = run_dir / (POOL_CACHE if args.train_sizes == (args.n_tasks,) else f"pool_n{n:02d}.pt")
    if path.exists():
        blob = torch.load(str(path), weights_only=False)
        if blob["key"] == key:
            old = blob.get("pool")                     # the first format pickled the EnvPool itself
            cached_next = blob["next_seed"] if old is None else old.next_seed
            # a resumed run has drawn further seeds since the cache was written: never reuse them
            pool = EnvPool(source, n, args.num_envs, 0, max(cached_next, first_seed), args.lazy_tables)
            pool.envs = blob["envs"] if old is None else old.envs
            print(f"loaded the instance pool from {path}")
            return pool
    pool = EnvPool(source, n, args.num_envs, args.pool_size, first_seed, args.lazy_tables)
    # plain environments only (EnvPool holds a closure, and may live in __main__ under python -m)
    torch.save({"key": key, "envs": pool.envs, "next_seed": pool.next_seed}, str(path))
    return pool


def _load_or_build_pools(run_dir: Path, args: Args, source: InstanceSource, first_seed: int):
    """One training pool per trained size, and the held-out evaluation environment at n_tasks."""
    pools = {n: _load_or_build_pool(run_dir, args, source, n, first_seed) for n in args.train_sizes}
    legacy = run_dir / POOL_CACHE  # runs from before the mixture kept the evaluation set in the pool's file
    if args.train_sizes == (args.n_tasks,) and legacy.exists():
        blob = torch.load(str(legacy), weights_only=False)
        if blob["key"] == _pool_key(args, args.n_tasks) and "eval_env" in blob:
            return pools, blob["eval_env"]
    eval_path = run_dir / f"eval_n{args.n_tasks:02d}.pt"
    eval_key = {"costs": args.costs, "predictor_path": args.predictor_path, "n": args.n_tasks,
                "eval_instances": args.eval_instances, "seed": args.seed}
    if eval_path.exists() and (blob := torch.load(str(eval_path), weights_only=False))["key"] == eval_key:
        return pools, blob["eval_env"]
    eval_env = EnvPool(source, args.n_tasks, args.eval_instances, args.eval_instances,
                       EVAL_SEED_OFFSET + args.seed * 1000).envs[0]
    torch.save({"key": eval_key, "eval_env": eval_env}, str(eval_path))
    return pools, eval_env


# --------------------------------------------------------------------------------------------------
# Rollout, GAE, update: the pieces of the loop, separately testable
# --------------------------------------------------------------------------------------------------
@dataclass
class Rollout:
    """Preallocated buffers of one iteration: T = n steps max, B episodes."""

    obs: list[PolicyInput]        # T entries, entry t holds the rows where alive[t], done tasks dropped
    actions: torch.Tensor         # long [T, B], flat joint-action index in entry t's compact input
    logprobs: torch.Tensor        # [T, B]
    rewards: torch.Tensor         # [T, B]
    values: torch.Tensor          # [T, B]
    alive: torch.Tensor           # bool [T, B], the episode had not finished before step t
    episode_cost_s: torch.Tensor  # [B]
    success: torch.Tensor         # bool [B]
    episode_return: torch.Tensor  # [B]


@torch.no_grad()
def collect_rollout(policy: AllocatorPolicy, env: BatchedRearrangementEnv, greedy: bool = False,
                    generator: torch.Generator | None = None, failure_penalty: float = 0.0) -> Rollout:
    """Run every episode of ``env`` to its end with the current policy.

    ``failure_penalty`` (per undone task) is added to the reward of a step that dead-ends."""
    t_max, b = env.n, env.batch_size
    actions = torch.zeros(t_max, b, dtype=torch.long)
    logprobs, rewards, values = (torch.zeros(t_max, b) for _ in range(3))
    alive = torch.zeros(t_max, b, dtype=torch.bool)
    obs_list: list[PolicyInput] = []
    state = env.reset()
    for t in range(t_max):
        live = ~state.finished
        if not bool(live.any()):
            break
        rows = live.nonzero().squeeze(1)
        # finished episodes and done tasks cost no compute
        obs, index = compact_observation(observation_from_state(state).index(rows))
        out = policy(obs)
        act_c, flat = select_actions(out.joint_logp, obs.mask, greedy=greedy, generator=generator)
        act_live = expand_actions(act_c, index)
        act = torch.full((b, 2), env.n, dtype=torch.long)  # finished episodes ignore their action
        act[rows] = act_live
        obs_list.append(obs)
        actions[t, rows], values[t, rows] = flat, out.value
        logprobs[t, rows] = out.joint_logp.gather(1, flat[:, None]).squeeze(1)
        alive[t] = live
        state, reward, finished = env.step(act)
        failed = live & finished & ~state.success
        undone = (~state.done).sum(1).float()
        rewards[t] = (reward - failure_penalty * undone * failed) * live
    if not bool(state.finished.all()):
        raise RuntimeError(f"episodes still running after n = {t_max} steps: the env broke its contract")
    steps = len(obs_list)
    return Rollout(obs_list, actions[:steps], logprobs[:steps], rewards[:steps], values[:steps],
                   alive[:steps], state.cost_s.clone(), state.success.clone(), rewards.sum(0))


def compute_gae(rewards: torch.Tensor, values: torch.Tensor, alive: torch.Tensor, gamma: float,
                gae_lambda: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and returns [T, B]; the value after an episode's last step is 0 (terminal)."""
    t_max = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(t_max)):
        next_alive = alive[t + 1].float() if t + 1 < t_max else torch.zeros_like(rewards[0])
        next_value = values[t + 1] if t + 1 < t_max else torch.zeros_like(rewards[0])
        delta = rewards[t] + gamma * next_value * next_alive - values[t]
        last = delta + gamma * gae_lambda * next_alive * last
        adv[t] = last * alive[t]
    return adv, adv + values


LOSS_METRICS = ("losses/value_loss", "losses/policy_loss", "losses/entropy", "losses/old_approx_kl",
                "losses/approx_kl", "losses/clipfrac", "losses/explained_variance")


def ppo_update(policy: AllocatorPolicy, optimizer: torch.optim.Optimizer, rollout: Rollout,
               args: Args, generator: torch.Generator | None = None) -> dict[str, float]:
    """Clipped PPO epochs over the live steps of ``rollout``; returns CleanRL-named metrics.

    A rollout with no live step (no episode had a legal first action: a cost model that finds
    every cell unreachable) teaches nothing: no update, NaN losses and 0 transitions."""
    if not bool(rollout.alive.any()):
        return {**dict.fromkeys(LOSS_METRICS, float("nan")), "losses/epochs": 0.0, "charts/transitions": 0.0}
    adv, returns = compute_gae(rollout.rewards, rollout.values, rollout.alive, args.gamma,
                               args.gae_lambda)
    live = rollout.alive
    # Minibatches are drawn within one decision step: the inputs of a step share their compact size.
    steps = [(rollout.obs[t], rollout.actions[t][live[t]], rollout.logprobs[t][live[t]], adv[t][live[t]],
              returns[t][live[t]], rollout.values[t][live[t]]) for t in range(live.shape[0])]
    size = int(live.sum())
    mb_size = max(1, math.ceil(size / args.num_minibatches))
    clipfracs, approx_kl, old_approx_kl = [], torch.tensor(0.0), torch.tensor(0.0)
    pg_loss = v_loss = entropy_loss = torch.tensor(0.0)
    epochs_run = 0
    for _ in range(args.update_epochs):
        epochs_run += 1
        kls, entropies, pg_losses, v_losses = [], [], [], []
        chunks = []
        for t, step in enumerate(steps):
            order = torch.randperm(step[1].shape[0], generator=generator)
            chunks += [(t, order[k:k + mb_size]) for k in range(0, order.numel(), mb_size)]
        for c in torch.randperm(len(chunks), generator=generator).tolist():
            t, idx = chunks[c]
            s_obs, s_actions, s_logprobs, s_adv, s_returns, s_values = steps[t]
            out = policy(s_obs.index(idx))
            new_logprob = out.joint_logp.gather(1, s_actions[idx, None]).squeeze(1)
            p = out.joint_logp.exp()
            entropy = -(p * out.joint_logp.clamp_min(-1e9)).sum(1)
            logratio = new_logprob - s_logprobs[idx]
            ratio = logratio.exp()
            with torch.no_grad():
                old_approx_kl = (-logratio).mean()
                approx_kl = ((ratio - 1) - logratio).mean()
                clipfracs.append(((ratio - 1.0).abs() > args.clip_coef).float().mean().item())
            mb_adv = s_adv[idx]
            if args.norm_adv and idx.numel() > 1:
                mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
            pg_loss = torch.max(-mb_adv * ratio,
                                -mb_adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)).mean()
            new_value = out.value
            if args.clip_vloss:
                v_unclipped = (new_value - s_returns[idx]) ** 2
                v_clipped = s_values[idx] + (new_value - s_values[idx]).clamp(-args.clip_coef,
                                                                              args.clip_coef)
                v_loss = 0.5 * torch.max(v_unclipped, (v_clipped - s_returns[idx]) ** 2).mean()
            else:
                v_loss = 0.5 * ((new_value - s_returns[idx]) ** 2).mean()
            entropy_loss = entropy.mean()
            kls.append(approx_kl.item())
            entropies.append(entropy_loss.item())
            pg_losses.append(pg_loss.item())
            v_losses.append(v_loss.item())
            loss = pg_loss - args.ent_coef * entropy_loss + v_loss * args.vf_coef
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(policy.parameters(), args.max_grad_norm)
            optimizer.step()
        if args.target_kl is not None and float(np.mean(kls)) > args.target_kl:
            break
    b_returns, b_values = returns[live], rollout.values[live]
    var_y = b_returns.var()
    explained_var = float("nan") if var_y == 0 else float(1 - (b_returns - b_values).var() / var_y)
    # means over the minibatches of the last epoch (minibatches differ by decision step)
    return {"losses/value_loss": float(np.mean(v_losses)), "losses/policy_loss": float(np.mean(pg_losses)),
            "losses/entropy": float(np.mean(entropies)), "losses/old_approx_kl": old_approx_kl.item(),
            "losses/approx_kl": float(np.mean(kls)), "losses/clipfrac": float(np.mean(clipfracs)),
            "losses/explained_variance": explained_var, "losses/epochs": float(epochs_run),
            "charts/transitions": float(size)}


@torch.no_grad()
def greedy_cell_costs(env: BatchedRearrangementEnv) -> torch.Tensor:
    """Cost of the per-task greedy rule (the cheapest legal cell, a pair's cost divided by its two
    tasks, as ``methods.greedy``) on every instance of ``env``, without step-back: a training-time
    yardstick. Failed episodes count as inf."""
    state = env.reset()
    n, n1 = env.n, env.n + 1
    tasks = torch.full((n1, n1), 2.0)
    tasks[n, :] -= 1
    tasks[:, n] -= 1
    tasks[n, n] = 1.0
    while not bool(state.finished.all()):
        per_task = (state.transit_s + state.transfer_s) / tasks
        flat = torch.where(state.mask, per_task, torch.inf).flatten(1).argmin(1)
        act = torch.stack([flat // n1, flat % n1], 1)
        act = torch.where(state.finished[:, None], torch.full_like(act, n), act)
        state, _, _ = env.step(act)
    return torch.where(state.success, state.cost_s, torch.full_like(state.cost_s, float("inf")))


# --------------------------------------------------------------------------------------------------
# Checkpoints, log, curve
# --------------------------------------------------------------------------------------------------
CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"      # the checkpoint of the best held-out evaluation so far (lowest ratio to greedy)
LOG = "progress.csv"
CURVE = "training_curve.png"


def rng_states() -> dict:
    """The random generators' states (torch, numpy, random): a resumed run continues their streams."""
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "random": random.getstate()}


def restore_rng(states: dict) -> None:
    """Set the generators to states saved by ``rng_states``."""
    torch.set_rng_state(states["torch"])
    np.random.set_state(states["numpy"])
    random.setstate(states["random"])


def save_checkpoint(run_dir: Path, policy: AllocatorPolicy, optimizer, args: Args,
                    counters: dict, name: str = CHECKPOINT) -> None:
    """Atomic write (tmp + rename) so an interrupted save never corrupts the resume point."""
    blob = {"config": dataclasses.asdict(policy.config), "state_dict": policy.state_dict(),
            "optimizer": optimizer.state_dict(), "args": dataclasses.asdict(args),
            "meta": dict(counters), "rng": rng_states()}
    tmp = run_dir / (name + ".tmp")
    torch.save(blob, str(tmp))
    os.replace(tmp, run_dir / name)


def append_log(run_dir: Path, row: dict) -> None:
    path = run_dir / LOG
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)


def plot_curve(run_dir: Path) -> None:
    """PNG of the training return and the held-out cost ratio to the per-task greedy rule."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = run_dir / LOG
    if not path.exists():
        return
    with path.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    episodes = [float(r["charts/episodes"]) for r in rows]
    ret = [float(r["charts/episodic_return"]) for r in rows]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    ax1.plot(episodes, ret, lw=0.8)
    ax1.set_xlabel("training episodes")
    ax1.set_ylabel("mean episodic return")
    ax1.set_title("training return (sampled actions)")
    ev = [(float(r["charts/episodes"]), float(r["eval/ratio_to_greedy"])) for r in rows
          if r.get("eval/ratio_to_greedy") not in (None, "", "nan")]
    if ev:
        ax2.plot(*zip(*ev), marker=".")
    ax2.axhline(1.0, color="grey", ls="--", lw=0.8)
    ax2.set_xlabel("training episodes")
    ax2.set_ylabel("greedy-decoding cost / greedy rule")
    args_path = run_dir / "args.json"  # a mixture's rows carry the trained size; the held-out one is n_tasks
    held_out = json.loads(args_path.read_text()).get("n_tasks", "?") if args_path.exists() else rows[-1].get("n_tasks", "?")
    ax2.set_title(f"held-out n = {held_out}")
    fig.tight_layout()
    fig.savefig(run_dir / CURVE, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------------------------------
def train(args: Args) -> Path:
    """Run (or resume) PPO; returns the path of the checkpoint."""
    torch.set_num_threads(args.threads)
    run_dir = Path(args.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = run_dir / CHECKPOINT
    resume = torch.load(str(ckpt_path), weights_only=False) if ckpt_path.exists() else None
    if resume is not None and resume["args"] != dataclasses.asdict(args):
        changed = {k for k, v in dataclasses.asdict(args).items() if resume["args"].get(k) != v}
        print(f"resuming with changed arguments: {sorted(changed)}")
    (run_dir / "args.json").write_text(json.dumps(dataclasses.asdict(args), indent=2))
    run_name = f"{args.exp_name}__{args.seed}__{int(time.time())}"

    # seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)

    source = instance_source(args.costs, args.predictor_path, args.cell_config)
    counters = {"iteration": 0, "episodes": 0, "global_step": 0, "wall_s": 0.0,
                "next_seed": args.seed * 1_000_000, "best_eval_ratio": math.inf}
    if resume is not None:
        counters.update(resume["meta"])
    pools, eval_env = _load_or_build_pools(run_dir, args, source, int(counters["next_seed"]))
    sizes = args.train_sizes
    greedy_eval = greedy_cell_costs(eval_env)
    probe = eval_env.reset()
    init = torch.load(args.init_from, weights_only=False) if resume is None and args.init_from else None
    if resume is not None or init is not None:   # the network is the checkpoint's (its sizes, its heads)
        policy = policy_from_checkpoint(resume or init)
    else:
        policy = AllocatorPolicy(policy_config(args, probe.task_features.shape[-1] + 1,
                                               probe.depot_features.shape[-1]))
    optimizer = torch.optim.Adam(policy.parameters(), lr=args.learning_rate, eps=1e-5)
    if resume is not None:
        optimizer.load_state_dict(resume["optimizer"])
        restore_rng(resume["rng"])
        print(f"resumed {ckpt_path} at iteration {counters['iteration']}")
    elif init is not None:
        print(f"initialized from {args.init_from}")

    start = time.time()
    wall0 = float(counters["wall_s"])
    while counters["iteration"] < args.total_iterations:
        if args.max_minutes and time.time() - start > args.max_minutes * 60:
            break
        it_start = time.time()
        size = sizes[counters["iteration"] % len(sizes)]
        pool = pools[size]
        policy.eval()
        rollout = collect_rollout(policy, pool.next_env(), failure_penalty=args.failure_penalty)
        policy.train()
        metrics = ppo_update(policy, optimizer, rollout, args)
        if not metrics["charts/transitions"]:
            print(f"warning: iteration {counters['iteration'] + 1}: no instance of the batch (n = {size}) "
                  "has a legal first action, nothing to learn from; check the costs (--costs, the "
                  "predictor's cell)", flush=True)
        if (counters["iteration"] + 1) % max(args.refresh_every, 1) == 0:
            pool.refresh(args.pool_refresh)
        counters["next_seed"] = max(p.next_seed for p in pools.values())
        counters["iteration"] += 1
        counters["episodes"] += args.num_envs
        counters["global_step"] += int(rollout.alive.sum())
        counters["wall_s"] = wall0 + time.time() - start
        row = {"run_name": run_name, "n_tasks": size, "iteration": counters["iteration"],
               "charts/episodes": counters["episodes"], "global_step": counters["global_step"],
               "wall_s": round(counters["wall_s"], 1),
               "charts/SPS": round(int(rollout.alive.sum()) / (time.time() - it_start), 1),
               "charts/episodic_return": rollout.episode_return.mean().item(),
               "charts/episode_cost_s": rollout.episode_cost_s.mean().item(),
               "charts/success_rate": rollout.success.float().mean().item(),
               "charts/learning_rate": optimizer.param_groups[0]["lr"], **metrics,
               "eval/cost_s": "", "eval/success_rate": "", "eval/ratio_to_greedy": ""}
        if counters["iteration"] % args.eval_every == 0:
            policy.eval()
            ev = collect_rollout(policy, eval_env, greedy=True)
            ok = ev.success & torch.isfinite(greedy_eval)
            row["eval/cost_s"] = ev.episode_cost_s.mean().item()
            row["eval/success_rate"] = ev.success.float().mean().item()
            row["eval/ratio_to_greedy"] = (ev.episode_cost_s[ok].sum() / greedy_eval[ok].sum()).item()
            # kept for export: the held-out set picks the checkpoint, the benchmark sets judge it;
            # only a policy that finishes every instance the greedy rule finishes qualifies
            finishes = bool((ev.success | ~torch.isfinite(greedy_eval)).all())
            if finishes and row["eval/ratio_to_greedy"] < counters["best_eval_ratio"]:
                counters["best_eval_ratio"] = row["eval/ratio_to_greedy"]
                save_checkpoint(run_dir, policy, optimizer, args, counters, BEST)
        append_log(run_dir, row)
        print(f"it {counters['iteration']} ep {counters['episodes']} ret {row['charts/episodic_return']:.3f} "
              f"cost {row['charts/episode_cost_s']:.2f} succ {row['charts/success_rate']:.2f} "
              f"kl {metrics['losses/approx_kl']:.4f} ent {metrics['losses/entropy']:.2f} "
              f"ev {row['eval/ratio_to_greedy']} SPS {row['charts/SPS']}", flush=True)
        if counters["iteration"] % args.checkpoint_every == 0:
            save_checkpoint(run_dir, policy, optimizer, args, counters)
            plot_curve(run_dir)
    save_checkpoint(run_dir, policy, optimizer, args, counters)
    plot_curve(run_dir)
    return ckpt_path


def _cell_hash(cell_config: str | None) -> str:
    """The hash of the cell the training costs came from, recorded in an exported checkpoint."""
    from dual_arm_sim.cell import load_cell_config

    return load_cell_config(cell_config).config_hash()


def export_policy(run_dir: str | Path, out_path: str | Path, checkpoint: str | Path | None = None) -> dict:
    """Write the run's current policy (or ``checkpoint``, a copy of one of its checkpoints, e.g. the
    one with the best held-out evaluation) as a shippable checkpoint (weights + training record,
    no optimizer state); returns the record stored as its metadata."""
    source = Path(checkpoint) if checkpoint else Path(run_dir) / CHECKPOINT
    blob = torch.load(str(source), weights_only=False)
    policy = AllocatorPolicy(PolicyConfig(**blob["config"]))
    policy.load_state_dict(blob["state_dict"])
    args = blob["args"]
    meta = {"run_dir": str(run_dir), "costs": args["costs"], "predictor_path": args["predictor_path"],
            "init_from": args["init_from"], "n_tasks": args["n_tasks"], "seed": args["seed"],
            "iterations": blob["meta"]["iteration"], "episodes": blob["meta"]["episodes"],
            "transitions": blob["meta"]["global_step"], "train_wall_s": round(blob["meta"]["wall_s"], 1),
            "checkpoint": str(source), "args": args, "cell_hash": _cell_hash(args.get("cell_config"))}
    save_policy(policy, out_path, meta)
    return meta


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["export"]:
        parser = argparse.ArgumentParser(prog="ppo export", description=export_policy.__doc__)
        parser.add_argument("--run-dir", required=True)
        parser.add_argument("--out", required=True)
        parser.add_argument("--checkpoint", default=None,
                            help="a saved checkpoint of the run to export instead of its latest")
        ns = parser.parse_args(argv[1:])
        print(json.dumps(export_policy(ns.run_dir, ns.out, ns.checkpoint), indent=1, default=str))
        return
    train(parse_args(argv))


if __name__ == "__main__":
    main()
