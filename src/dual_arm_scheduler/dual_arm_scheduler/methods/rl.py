"""Test-time search with the trained allocator, and its adapter to the planning loop.

One call of ``search`` runs R = views x (greedy + K samples) rollouts of the policy on one instance in a
single batch and keeps the cheapest complete one under the cost model the method plans on (predicted
costs in the product):

- greedy decoding: the argmax of the joint-action map at every step (the paper's inference);
- sampling: K rollouts drawn from the joint distribution (POMO/attention-learn-to-route style);
- augmentation: each rollout reads the state through one of four *views* of the cell, the identity,
  the arm swap (the cell turned by pi about the vertical: left and right arms exchange roles, the
  matrix is transposed), the mirror (y -> -y), and both. The cell of ``cell.yaml`` has both symmetries,
  so every view is an equally valid input for the policy, and the views' rollouts differ. The action
  chosen in a view is mapped back, and every rollout is scored on the true costs, so a view can never
  produce an invalid schedule, only a better or worse one.

The rollouts query the cost model lazily, once per location pair they visit (``TableCache``): a
predicted matrix costs (n+1)^2 network rows, so at n = 40 the model, not the policy, dominates.

``make_rl_allocator`` wraps the search as a ``methods.common.Solver`` inside a ``PlanFollower``:
the plan is followed while the oracle accepts its actions; a failed action is masked and the rest
re-planned from the current state (the planning loop's step-back handles dead ends). With
``local_search=True`` the plan is improved by ``methods.local_search`` before it is followed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.core.problem import BASE_FEATURES, RearrangementInstance, node_features, wrap_angle
from dual_arm_scheduler.core.state import BatchedState, RearrangementState, index_loc, initial_state
from dual_arm_scheduler.learning.allocator.policy import (AllocatorPolicy, PolicyInput, compact_observation, expand_actions, load_policy,
                     observation_from_tensors, select_actions)
from dual_arm_scheduler.methods.budget import WorkBudget, waited_s

IDENTITY, SWAP, MIRROR, SWAP_MIRROR = 0, 1, 2, 3
VIEW_NAMES = ("identity", "swap", "mirror", "swap+mirror")


@dataclass(frozen=True)
class SearchConfig:
    """How hard the test-time search tries.

    samples: sampled rollouts per view (0 = greedy decoding only).
    views: how many of the four views to use (1 = no augmentation, 2 = identity + arm swap, 4 = all).
    greedy: include one greedy-decoded rollout per view.
    seed: sampling seed (the search is deterministic given it and enough time).
    threads: torch threads during the search.
    samples_per_round: sampled rollouts per view in one batch (0 = all samples in one batch).
    time_budget_s: no new round starts after this much time (0 = no limit): the identity view's
        greedy rollout always runs, the other views' while time is left, and a sampled round only
        when it is expected to end within the budget (``_round_fits``). Large n gets fewer samples,
        since a rollout there costs (n+1)^2 cost-model rows per state it visits.
    strict_budget: the other views' greedy rollouts, too, start only when they are expected to end
        within the budget (for a share of a joint budget: the portfolio's, where the time the search
        overruns is taken from the local search after it).
    """

    samples: int = 16
    views: int = 4
    greedy: bool = True
    seed: int = 0
    threads: int = 1
    samples_per_round: int = 4
    time_budget_s: float = 1.0
    strict_budget: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.views <= 4:
            raise ValueError(f"SearchConfig.views must be 1..4, got {self.views}")
        if self.samples < 0:
            raise ValueError(f"SearchConfig.samples must be >= 0, got {self.samples}")
        if self.samples == 0 and not self.greedy:
            raise ValueError("SearchConfig needs greedy=True or samples > 0: no rollout to run")

    @property
    def rollouts_per_view(self) -> int:
        return self.samples + int(self.greedy)


# ------------------------------------------------------------------------------------------------
# Views: feature transforms of the cell's symmetries
# ------------------------------------------------------------------------------------------------
def _transform_block(x: torch.Tensor, rotate: bool, mirror: bool, base: bool) -> torch.Tensor:
    """One 12-feature block [p, euler, p, euler]: turned by pi about z and/or mirrored y -> -y.

    Base blocks hold absolute poses (yaw turns with the cell); relative blocks hold differences
    (a common turn cancels in angle differences, positions still turn).
    """
    out = x.clone()
    for off in (0, 6):
        p, e = out[..., off:off + 3], out[..., off + 3:off + 6]
        if rotate:
            p[..., 0:2] = -p[..., 0:2]
            if base:
                e[..., 2] = wrap_angle(e[..., 2] + np.pi)
        if mirror:
            p[..., 1] = -p[..., 1]
            e[..., 0] = wrap_angle(-e[..., 0])
            e[..., 2] = wrap_angle(-e[..., 2])
    return out


def _transform_nodes(x: torch.Tensor, swap: bool, mirror: bool) -> torch.Tensor:
    """Node features [..., 36 (+extra)]: base block, relative-to-left block, relative-to-right block."""
    b = BASE_FEATURES
    blocks = [_transform_block(x[..., k * b:(k + 1) * b], swap, mirror, base=(k == 0)) for k in range(3)]
    if swap:
        blocks[1], blocks[2] = blocks[2], blocks[1]
    return torch.cat(blocks + [x[..., 3 * b:]], dim=-1)


def apply_view(obs: PolicyInput, view: int) -> PolicyInput:
    """The state as seen through ``view`` (see the module docstring)."""
    if view == IDENTITY:
        return obs
    swap, mirror = view in (SWAP, SWAP_MIRROR), view in (MIRROR, SWAP_MIRROR)
    task_x = _transform_nodes(obs.task_x, swap, mirror)
    depot_x = _transform_nodes(obs.depot_x, swap, mirror)
    cell_x, mask = obs.cell_x, obs.mask
    if swap:
        depot_x = depot_x.flip(1)
        cell_x = cell_x.transpose(1, 2)[..., [0, 1, 2, 3, 4, 6, 5]]  # row/column idle flags exchange
        mask = mask.transpose(1, 2)
    return PolicyInput(task_x, depot_x, obs.done, cell_x.contiguous(), mask.contiguous())


def joint_logp_from_view(joint_logp: torch.Tensor, view: int) -> torch.Tensor:
    """Map a joint distribution [B, N*N] computed in ``view`` back to the real arms."""
    if view in (SWAP, SWAP_MIRROR):
        b, nn_ = joint_logp.shape
        n1 = int(round(nn_ ** 0.5))
        return joint_logp.view(b, n1, n1).transpose(1, 2).reshape(b, nn_)
    return joint_logp


@torch.no_grad()
def policy_joint_logp(policy: AllocatorPolicy, obs: PolicyInput, views: torch.Tensor) -> torch.Tensor:
    """Joint log-probabilities [B, N*N] in real-arm coordinates, each row read through its view."""
    out = torch.empty(obs.mask.shape[0], obs.mask.shape[1] * obs.mask.shape[2])
    for v in views.unique().tolist():
        rows = (views == v).nonzero().squeeze(1)
        sub = apply_view(obs.index(rows), v)
        out[rows] = joint_logp_from_view(policy(sub).joint_logp, v)
    return out


# ------------------------------------------------------------------------------------------------
# Lazily tabulated costs of one instance
# ------------------------------------------------------------------------------------------------
@dataclass
class PairTable:
    """Everything the search needs at one location pair (tensor form: index n = home)."""

    transit_s: torch.Tensor   # [N, N]
    transfer_s: torch.Tensor  # [N, N]
    legal: torch.Tensor       # bool [N, N]: static hard rules AND model feasibility (done not applied)
    home_s: float             # return-home cost from here
    task_f: torch.Tensor      # [n, 36]
    depot_f: torch.Tensor     # [2, 36]


class TableCache:
    """Per-location-pair tables of one instance, filled on demand with one batched model call."""

    def __init__(self, instance: RearrangementInstance, model: CostModel) -> None:
        self.instance, self.model, self.n = instance, model, instance.n
        self.static = torch.as_tensor(instance.static_mask)
        self.tables: dict[tuple[int, int], PairTable] = {}
        self.model_time_s = 0.0

    def fetch(self, pairs: list[tuple[int, int]]) -> None:
        """Make sure every (left, right) tensor-form location pair is tabulated."""
        missing = sorted({p for p in pairs if p not in self.tables})
        if not missing:
            return
        t0 = time.perf_counter()
        ll = np.array([index_loc(a, self.n) for a, _ in missing])
        rr = np.array([index_loc(b, self.n) for _, b in missing])
        t_s, t_ok, f_s, f_ok = self.model.step_costs_batch(ll, rr)
        homes = [self.model.return_home(int(a), int(b)) for a, b in zip(ll, rr)]
        self.model_time_s += time.perf_counter() - t0
        for k, pair in enumerate(missing):
            legal = self.static & torch.as_tensor(np.asarray(t_ok[k], bool) & np.asarray(f_ok[k], bool))
            task_f, depot_f = node_features(self.instance, (int(ll[k]), int(rr[k])))
            home_s, home_ok = homes[k]
            self.tables[pair] = PairTable(
                torch.as_tensor(np.nan_to_num(t_s[k], nan=0.0), dtype=torch.float32),
                torch.as_tensor(np.nan_to_num(f_s[k], nan=0.0), dtype=torch.float32),
                legal, float(home_s) if home_ok else float("inf"),
                torch.as_tensor(task_f, dtype=torch.float32), torch.as_tensor(depot_f, dtype=torch.float32))


# ------------------------------------------------------------------------------------------------
# The batched search
# ------------------------------------------------------------------------------------------------
@dataclass
class SearchResult:
    """The best rollout (cell-index joint actions from the start state) and what the search saw."""

    actions: list[tuple[int, int]] | None   # best complete rollout; if none completed, the one that
                                            # got furthest (cost inf); None: not even one step
    cost_s: float                           # its cost under the model (inf when none completed)
    rollout_costs_s: np.ndarray             # [R] every rollout's cost (inf = dead end)
    rollout_views: np.ndarray               # [R] view of each rollout
    rollout_greedy: np.ndarray              # bool [R] greedy-decoded rollouts
    time_s: float
    model_time_s: float
    stats: dict = field(default_factory=dict)


def _observe(cache: TableCache, states: BatchedState, extra_mask: torch.Tensor | None
             ) -> tuple[PolicyInput, list[PairTable]]:
    """Network input of the given rows and their tables."""
    pairs = [(int(a), int(b)) for a, b in states.loc.tolist()]
    cache.fetch(pairs)
    tabs = [cache.tables[p] for p in pairs]
    done = states.done
    mask = states.mask(torch.stack([t.legal for t in tabs]))
    if extra_mask is not None:
        mask &= extra_mask
    transit = torch.where(mask, torch.stack([t.transit_s for t in tabs]), 0.0)
    transfer = torch.where(mask, torch.stack([t.transfer_s for t in tabs]), 0.0)
    obs = observation_from_tensors(torch.stack([t.task_f for t in tabs]),
                                   torch.stack([t.depot_f for t in tabs]), done, transit, transfer, mask)
    return obs, tabs


@torch.no_grad()
def search(policy: AllocatorPolicy, instance: RearrangementInstance, model: CostModel,
           config: SearchConfig = SearchConfig(), start: RearrangementState | None = None,
           first_mask: np.ndarray | None = None, cache: TableCache | None = None,
           deadline_s: float | None = None) -> SearchResult:
    """Best of views x (greedy + K samples) policy rollouts from ``start`` under ``model``'s costs.

    ``first_mask`` (bool [N, N]) further restricts the first joint action (actions that already failed
    at ``start``). Rollouts that reach a dead end (no legal action with tasks left) score inf.
    ``deadline_s`` (a ``time.perf_counter()`` instant): rollouts still under way then stop there and
    score inf too (the whole plan's deadline, from ``RLSolver.stop_by``; None: every rollout started
    runs to its end).
    """
    t0 = time.perf_counter()
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        return _search(policy, instance, model, config, start, first_mask, cache, t0, deadline_s)
    finally:
        torch.set_num_threads(prev_threads)


@dataclass
class _Rollouts:
    """A batch of rollouts run to their ends: costs (inf = dead end), actions, tasks done."""

    cost_s: torch.Tensor      # float64 [R]
    history: torch.Tensor     # long [R, n, 2], -1 after the last step
    tasks_done: torch.Tensor  # long [R]


def _run_rollouts(policy: AllocatorPolicy, cache: TableCache, start: RearrangementState,
                  first: torch.Tensor | None, views: torch.Tensor, greedy_row: torch.Tensor,
                  gen: torch.Generator, deadline_s: float | None = None) -> _Rollouts:
    """R = len(views) rollouts of the policy from ``start`` in one batch (row r read through views[r],
    greedy-decoded where greedy_row[r], else sampled). Past ``deadline_s`` (a ``time.perf_counter()``
    instant) no further step is taken: the rollouts not finished by then score inf."""
    n = cache.n
    r = views.numel()
    rows_state = BatchedState.from_states([start] * r)                              # [R] rows
    cost = torch.zeros(r, dtype=torch.float64)
    finished = torch.zeros(r, dtype=torch.bool)
    success = torch.zeros(r, dtype=torch.bool)
    history = torch.full((r, n, 2), -1, dtype=torch.long)
    for t in range(n):
        live_rows = (~finished).nonzero().squeeze(1)
        if live_rows.numel() == 0 or (deadline_s is not None and time.perf_counter() > deadline_s):
            break
        live = BatchedState(rows_state.done[live_rows], rows_state.loc[live_rows])
        obs, _ = _observe(cache, live, first if t == 0 else None)
        has_action = obs.mask.flatten(1).any(1)
        finished[live_rows[~has_action]] = True                                      # dead ends
        keep = has_action.nonzero().squeeze(1)
        if keep.numel() == 0:
            break
        rows = live_rows[keep]
        obs = obs.index(keep)
        small, index = compact_observation(obs)                                      # done tasks dropped
        joint = policy_joint_logp(policy, small, views[rows])
        act_g, _ = select_actions(joint, small.mask, greedy=True)
        act_s, _ = select_actions(joint, small.mask, greedy=False, generator=gen)
        act = expand_actions(torch.where(greedy_row[rows, None], act_g, act_s), index)  # [L, 2]
        i, j = act[:, 0], act[:, 1]
        ar = torch.arange(rows.numel())
        cost[rows] += (obs.cell_x[ar, i, j, 0] + obs.cell_x[ar, i, j, 1]).double()   # transit + transfer
        history[rows, t] = act
        stepped = torch.zeros(r, dtype=torch.bool)
        stepped[rows] = True
        actions = torch.full((r, 2), n, dtype=torch.long)
        actions[rows] = act
        rows_state = rows_state.update(actions, stepped)                              # other rows keep theirs
        complete = rows_state.done[rows].all(1)
        if bool(complete.any()):
            done_rows = rows[complete]
            pairs = [(int(a), int(b)) for a, b in rows_state.loc[done_rows].tolist()]
            cache.fetch(pairs)
            home = torch.tensor([cache.tables[p].home_s for p in pairs], dtype=torch.float64)
            cost[done_rows] += home
            success[done_rows] = torch.isfinite(home)
            finished[done_rows] = True
    total = torch.where(success, cost, torch.full_like(cost, float("inf")))
    return _Rollouts(total, history, rows_state.done.sum(1))


def _round_estimate_s(round_times: list[tuple[int, float]], rollouts: int) -> float:
    """Expected seconds of a round of ``rollouts`` batched rollouts, from the rounds run so far
    ((rollouts, seconds) each): the last round of that size; else the line through the last two
    sizes (a batch costs a fixed part per decision step plus a part per rollout); else the last
    round's time per rollout (an overestimate: a larger batch costs less per rollout)."""
    if not round_times:
        return 0.0
    same = [t for r, t in round_times if r == rollouts]
    if same:
        return same[-1]
    sizes: dict[int, float] = {r: t for r, t in round_times}
    if len(sizes) >= 2:
        (r0, t0), (r1, t1) = list(sizes.items())[-2:]
        slope = max((t1 - t0) / (r1 - r0), 0.0)
        return max(t1 + slope * (rollouts - r1), 0.0)
    r, t = round_times[-1]
    return t * rollouts / r


def _round_fits(elapsed_s: float, estimate_s: float, greedy_round: bool, budget_s: float) -> bool:
    """Whether the next round starts: the greedy rollouts of the views start while the budget
    lasts; a sampled round only when it is expected to end within it (``_round_estimate_s``), so
    that at large n, where one round takes about as long as the budget, the search does not
    overrun it by a round."""
    if elapsed_s > budget_s:
        return False
    return greedy_round or elapsed_s + estimate_s <= budget_s


def _search(policy, instance, model, config, start, first_mask, cache, t0, deadline_s) -> SearchResult:
    n = instance.n
    cache = cache or TableCache(instance, model)
    model_time0 = cache.model_time_s
    gen = torch.Generator().manual_seed(config.seed)
    if start is None:
        start = initial_state(n)
    first = None if first_mask is None else torch.as_tensor(np.asarray(first_mask, bool))
    if bool(np.all(start.done)):
        pair = start.loc_indices()
        cache.fetch([pair])
        home_s = cache.tables[pair].home_s
        return SearchResult([], home_s, np.array([home_s]), np.zeros(1, int), np.ones(1, bool),
                            time.perf_counter() - t0, cache.model_time_s - model_time0)
    # Round 0: the greedy-decoded rollout of the identity view; round 1: those of the other views;
    # then rounds of sampled rollouts (every view), while samples remain and the time budget lasts.
    rounds: list[tuple[torch.Tensor, torch.Tensor]] = []
    all_views = torch.arange(config.views)
    if config.greedy:
        rounds.append((all_views[:1], torch.ones(1, dtype=torch.bool)))
        if config.views > 1:
            rounds.append((all_views[1:], torch.ones(config.views - 1, dtype=torch.bool)))
    per_round = config.samples if config.samples_per_round <= 0 else config.samples_per_round
    left = config.samples
    while left > 0:
        k = min(per_round, left)
        rounds.append((all_views.repeat_interleave(k), torch.zeros(config.views * k, dtype=torch.bool)))
        left -= k
    results: list[_Rollouts] = []
    views_run, greedy_run = [], []
    round_times: list[tuple[int, float]] = []   # (rollouts, seconds) of each round run
    for views, greedy_row in rounds:
        if results and config.time_budget_s > 0 and not _round_fits(
                time.perf_counter() - t0, _round_estimate_s(round_times, len(views)),
                bool(greedy_row.all()) and not config.strict_budget, config.time_budget_s):
            break
        round_t0 = time.perf_counter()
        results.append(_run_rollouts(policy, cache, start, first, views, greedy_row, gen, deadline_s))
        round_times.append((len(views), time.perf_counter() - round_t0))
        views_run.append(views)
        greedy_run.append(greedy_row)
    total = torch.cat([x.cost_s for x in results])
    history = torch.cat([x.history for x in results])
    tasks_done = torch.cat([x.tasks_done for x in results])
    if bool(torch.isfinite(total).any()):
        best = int(total.argmin())
    else:
        # Every rollout hit a dead end under the model: hand back the one that got furthest. The
        # planning loop follows it and steps back out of the dead end, masking the action that led
        # there, and the re-plan searches again (the paper's step-back).
        best = int(tasks_done.argmax())
    actions = [(int(a), int(b)) for a, b in history[best].tolist() if a >= 0] or None
    return SearchResult(actions, float(total[best]), total.numpy(), torch.cat(views_run).numpy(),
                        torch.cat(greedy_run).numpy(), time.perf_counter() - t0,
                        cache.model_time_s - model_time0,
                        {"rollouts": int(total.numel()), "rounds": len(results),
                         "pairs_tabulated": len(cache.tables)})


# ------------------------------------------------------------------------------------------------
# The planning-loop adapter
# ------------------------------------------------------------------------------------------------
REPLAN_SEARCH_BUDGET_S = 0.2   # a re-plan's search budget: re-plans repeat on every failure
PLAN_BUDGET_S = 1.5            # rl+ls: the first plan's search and local search together
DEAD_END_RETRIES = 2           # wider searches per run after a search whose every rollout dead-ended


class RLSolver:
    """``methods.common.Solver``: the search above from any state (used by ``PlanFollower``).

    The first solve of a run uses ``config``; re-plans (after an executor failure or a step-back)
    use ``replan_time_budget_s``, since they repeat on every failure the oracle reports. A search
    whose every rollout dead-ends is run once more, wider (at most ``DEAD_END_RETRIES`` per run).
    """

    budgeted = True  # ``methods.portfolio``: solve() takes the time it may use

    def __init__(self, policy: AllocatorPolicy, config: SearchConfig = SearchConfig(),
                 name: str = "rl", replan_time_budget_s: float = REPLAN_SEARCH_BUDGET_S,
                 budget: WorkBudget | None = None) -> None:
        """budget: a work budget instead of the time budgets (the samples per view at each
        instance's n: ``WorkBudget.samples_per_view``, no clock)."""
        self.policy, self.config, self.name, self.budget = policy, config, name, budget
        self.replan_config = replace(config, time_budget_s=min(config.time_budget_s, replan_time_budget_s)
                                     if config.time_budget_s > 0 else replan_time_budget_s)
        self.last: SearchResult | None = None

    def prepare(self, instance: RearrangementInstance, model: CostModel) -> None:
        if self.budget is not None:
            views = self.config.views
            self.config = replace(self.config, time_budget_s=0.0,
                                  samples=self.budget.samples_per_view(instance.n, views))
            self.replan_config = replace(self.config,
                                         samples=self.budget.samples_per_view(instance.n, views, replan=True))
        self.instance, self.model = instance, model
        self.cache = TableCache(instance, model)   # shared by every re-plan of this run
        self.solves = 0
        self.retries_left = DEAD_END_RETRIES
        self.started_s: float | None = None
        self._stop_by_s: float | None = None

    def count_budget_from(self, started_s: float) -> None:
        """The first solve's time budget counts from ``started_s`` (``budget.waited_s``) when no
        portfolio caps it (a cap is what is left of the portfolio's budget, counted already)."""
        self.started_s = started_s

    def stop_by(self, deadline_s: float) -> None:
        """The next capped solve's rollouts stop at ``deadline_s`` (``search``'s): the end of the
        whole plan's budget, handed down by the portfolio. At n = 40 one greedy rollout takes about
        as long as the share matching leaves the search, and on a first plan that waited for its
        tables nothing is left after it to absorb an overrun; matching's plan stands in for a
        rollout cut short."""
        self._stop_by_s = deadline_s

    def solve(self, start: RearrangementState, first_mask: np.ndarray,
              time_budget_s: float | None = None) -> list[tuple[int, int]] | None:
        """The search's plan from ``start``. ``time_budget_s`` (a share of a joint budget, from
        ``methods.portfolio``) caps its budget, strictly (``SearchConfig.strict_budget``), and
        then no wider search follows a dead-ended one: the portfolio's other plans stand in for
        it, within the portfolio's budget."""
        config = self.config if self.solves == 0 else self.replan_config
        waited = waited_s(self.started_s, time.perf_counter()) if self.solves == 0 else 0.0
        if time_budget_s is None and waited > 0 and config.time_budget_s > 0:
            config = replace(config, time_budget_s=max(config.time_budget_s - waited, 1e-3))
        if time_budget_s is not None:
            cap_s = time_budget_s if config.time_budget_s <= 0 else min(config.time_budget_s, time_budget_s)
            config = replace(config, time_budget_s=max(cap_s, 1e-3), strict_budget=True)  # 0: no limit
        deadline_s, self._stop_by_s = (self._stop_by_s if time_budget_s is not None else None), None
        self.solves += 1
        self.last = search(self.policy, self.instance, self.model, config, start, first_mask, self.cache,
                           deadline_s=deadline_s)
        if not np.isfinite(self.last.cost_s) and self.retries_left > 0 and time_budget_s is None:
            # Every rollout dead-ended under the model. Following the furthest one leads the planning
            # loop into the dead end, out of which it steps back one action at a time: a dead-end
            # end game can use up the step-back limit. A wider search (the first plan's budget, 4x the
            # samples and at least 16, fresh seed) finds a complete plan when the short re-plan search
            # missed one. It is bounded per run: where the end game is dead under the model it only
            # adds time.
            self.retries_left -= 1
            retry = replace(self.config, seed=self.config.seed + self.solves,
                            samples=max(4 * self.config.samples, 16))
            self.last = search(self.policy, self.instance, self.model, retry, start, first_mask, self.cache)
        return self.last.actions


_POLICY_CACHE: dict[str, tuple[AllocatorPolicy, dict]] = {}


def default_model_path() -> Path:
    """The shipped allocator checkpoint."""
    from dual_arm_scheduler.paths import shipped_model

    return shipped_model("allocator.pt")


def _cached(path: str | Path | None) -> tuple[AllocatorPolicy, dict]:
    key = str(Path(path) if path else default_model_path())
    if key not in _POLICY_CACHE:
        _POLICY_CACHE[key] = load_policy(key)
    return _POLICY_CACHE[key]


def load_cached_policy(path: str | Path | None = None) -> AllocatorPolicy:
    """Load (once per process) the allocator at ``path`` (default: the shipped one)."""
    return _cached(path)[0]


def allocator_cell_warning(path: str | Path | None, cell_hash: str) -> str | None:
    """The warning to log when the allocator at ``path`` was trained on another cell's costs
    (``learning.cell_binding.check_allocator_cell``: allowed, but said), else None."""
    from dual_arm_scheduler.learning.cell_binding import check_allocator_cell

    return check_allocator_cell(Path(path) if path else default_model_path(), _cached(path)[1], cell_hash)


def rl_allocator(policy: AllocatorPolicy, config: SearchConfig = SearchConfig(),
                 local_search: bool = False, plan_budget_s: float = PLAN_BUDGET_S,
                 portfolio: bool = False, budget: WorkBudget | None = None):
    """``policy`` as a planning-loop allocator: search, follow the plan, re-plan after failures.

    ``local_search=True`` improves each plan with ``methods.local_search`` (name 'rl+ls') within
    one budget with the search: the first plan takes ``plan_budget_s`` in all (the search at most
    ``config.time_budget_s`` of it), a re-plan 0.1 s more than its search.

    ``portfolio=True`` (name 'portfolio', 'portfolio+ls') plans every time with both the search and
    perfect matching + TSP and keeps the plan cheaper under the cost model
    (``methods.portfolio``); the local search, within the same budget, improves the winner.

    ``budget`` (a ``methods.budget.WorkBudget``) replaces every wall-clock budget above by fixed
    amounts: the search's samples, the local search's moves; no clock decides anything.
    """
    from dual_arm_scheduler.methods.common import PlanFollower
    from dual_arm_scheduler.methods.local_search import LocalSearchConfig, LocalSearchSolver, work_budgeted
    from dual_arm_scheduler.methods.matching import MatchingSolver
    from dual_arm_scheduler.methods.portfolio import PortfolioConfig, PortfolioSolver

    inf = float("inf")
    solver = RLSolver(policy, config, budget=budget)
    if portfolio:
        budgets = PortfolioConfig(time_budget_s=inf, replan_budget_s=inf) if budget is not None else \
            PortfolioConfig(time_budget_s=config.time_budget_s if config.time_budget_s > 0 else inf,
                            replan_budget_s=REPLAN_SEARCH_BUDGET_S)
        # matching first: when no plan completes under the model its partial plan is the fallback,
        # which re-planning repairs step by step, while the search's is a rollout into a dead end
        # (on a loaded machine, where the search affords only its greedy rollout, following that
        # one used up the step-back limit on a Panda-cell instance that matching alone solves)
        solver = PortfolioSolver([MatchingSolver(), solver], budgets, name="portfolio")
    if local_search:
        if budget is not None:
            ls = work_budgeted(budget)
        else:
            ls = LocalSearchConfig(time_budget_s=plan_budget_s, replan_budget_s=REPLAN_SEARCH_BUDGET_S + 0.1,
                                   joint_budget=True)
        solver = LocalSearchSolver(solver, ls)
    return PlanFollower(solver, repair="replan", name=solver.name)


def make_rl_allocator(path: str | Path | None = None, local_search: bool = False,
                      config: SearchConfig = SearchConfig(), plan_budget_s: float = PLAN_BUDGET_S,
                      portfolio: bool = False, budget: WorkBudget | None = None):
    """The RL methods of ``methods.make_allocator``: the checkpoint at ``path`` (default: shipped)."""
    return rl_allocator(load_cached_policy(path), config, local_search, plan_budget_s, portfolio, budget)
