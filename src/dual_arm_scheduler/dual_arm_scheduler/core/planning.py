"""The online planning loop with step-back, the one loop every method runs in.

An *allocator* proposes a joint action from the state (task state graph: `problem.node_features`)
and the cooperative cost matrix; an *executor* plans (or executes) it. On failure the action is
masked at that state and the allocator asked again; when no legal action remains at a state (or
the allocator has none to offer), the loop reverts one step (step-back) and masks the action that
led into the dead end. Masks are keyed by the discrete state (done set, both locations), so a
failure learnt on one branch is remembered on every branch that reaches the same state; a failed
action of an executor whose outcomes depend on the locations alone (`Executor.by_locations`) is
masked at every state with those locations.

Two executors: `OracleExecutor` plans each joint action with the motion-planning oracle (the
ground truth; what the benchmark scores), `ModelExecutor` takes the cost model's word (how an
offline method turns into a plan on predicted costs without any motion planning). Running a method
with `ModelExecutor` is what `methods.plan` does; running it with `OracleExecutor` is the paper's
"plan, then execute with the motion planner, stepping back on failure".

Bounded by step-backs, executor calls and wall time; when a bound is hit, or the start state itself
is a dead end, the result says so (`success=False`, `reason`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.core.problem import CostMatrix, RearrangementInstance, cost_matrix
from dual_arm_scheduler.core.state import IDLE, RearrangementState, cell_to_task, initial_state


class PlanAbandoned(Exception):
    """Raised by an allocator that will not repair its plan (e.g. classical mTSP without repair):
    the planning run ends at once as a failure with this message as the reason."""


class Allocator(Protocol):
    """A method that picks joint actions. Cell indices: 0..n-1 task, n = idle.

    One with wall-clock budgets may also have ``count_budget_from(started_s)``: its first plan's
    budgets then count from that ``time.perf_counter()`` instant (``run_planning``'s ``started_s``).
    """

    name: str

    def reset(self, instance: RearrangementInstance, model: CostModel) -> None:
        """Start a new planning run (offline methods plan their whole sequence here or lazily)."""
        ...

    def propose(self, instance: RearrangementInstance, state: RearrangementState,
                matrix: CostMatrix) -> tuple[int, int] | None:
        """A joint action allowed by `matrix.mask` (failed actions already masked), or None
        when this allocator sees no way on from `state` (the loop then steps back)."""
        ...


@dataclass
class StepOutcome:
    """What an executor reports for one joint action (or the return home)."""

    feasible: bool
    cost_s: float
    reason: str = ""
    detail: Any = None   # JointActionPlan / MotionResult from the oracle; None from a model


class Executor(Protocol):
    """`by_locations`: an action's outcome depends on the arms' locations alone, not on which
    tasks are done (both executors here: the model's costs and the oracle's cache are keyed so).
    The loop then masks a failed action at every state with those locations, instead of at the
    one state, so no method is sent into the same failed motion again from another branch."""

    def execute(self, state: RearrangementState, action: tuple[int, int]) -> StepOutcome: ...
    def return_home(self, state: RearrangementState) -> StepOutcome: ...
    calls: int
    by_locations: bool


class ModelExecutor:
    """Takes the cost model's costs and feasibility as the truth (planning without a planner)."""

    by_locations = True

    def __init__(self, instance: RearrangementInstance, model: CostModel) -> None:
        self.instance, self.model, self.calls = instance, model, 0

    def execute(self, state: RearrangementState, action: tuple[int, int]) -> StepOutcome:
        self.calls += 1
        cm = cost_matrix(self.instance, self.model, state)
        i, j = action
        if not cm.mask[i, j]:
            return StepOutcome(False, float("nan"), "model_infeasible")
        return StepOutcome(True, float(cm.transit_s[i, j] + cm.transfer_s[i, j]))

    def return_home(self, state: RearrangementState) -> StepOutcome:
        self.calls += 1
        cost_s, ok = self.model.return_home(*state.loc)
        return StepOutcome(bool(ok), float(cost_s), "" if ok else "model_infeasible")


class OracleExecutor:
    """Plans every joint action with `dual_arm_sim.motion.MotionOracle.plan_joint_action`.

    The arms' configuration at a state is fixed by the locations (`oracle.location_q`), so results
    are cached per (locations, action): a step-back that returns to a state re-uses its plans, and
    a failure holds at every state with those locations (`by_locations`). Given `oracle_costs` (a
    `costs.OracleCostModel` over the same oracle, e.g. the model a method plans on), an action
    whose two motions that model already planned is executed with exactly those motions: the
    costs planned on and the costs measured are then the same.
    """

    by_locations = True

    def __init__(self, instance: RearrangementInstance, oracle, oracle_costs=None) -> None:
        self.instance, self.oracle, self.calls = instance, oracle, 0
        self._cache: dict[tuple, StepOutcome] = {}
        if oracle_costs is not None and getattr(oracle_costs, "oracle", None) is not oracle:
            raise ValueError("OracleExecutor: oracle_costs must wrap the same MotionOracle")
        self.oracle_costs = oracle_costs

    def _q(self, state: RearrangementState) -> np.ndarray:
        return np.concatenate([self.oracle.location_q(0, state.loc[0]), self.oracle.location_q(1, state.loc[1])])

    def execute(self, state: RearrangementState, action: tuple[int, int]) -> StepOutcome:
        n = self.instance.n
        key = (state.loc, int(action[0]), int(action[1]))
        if key not in self._cache and self.oracle_costs is not None:
            reused = self._from_oracle_costs(state, action)
            if reused is not None:
                self._cache[key] = reused
        if key not in self._cache:
            self.calls += 1
            plan = self.oracle.plan_joint_action(self._q(state), cell_to_task(action[0], n), cell_to_task(action[1], n))
            self._cache[key] = StepOutcome(bool(plan.feasible), float(plan.cost_s), plan.reason, plan)
        return self._cache[key]

    def _from_oracle_costs(self, state: RearrangementState, action: tuple[int, int]) -> StepOutcome | None:
        """The joint action as the shared oracle cost model planned it (None: it did not)."""
        from dual_arm_sim.motion import JointActionPlan

        n = self.instance.n
        transit, transfer = self.oracle_costs.cell_motions(state.loc[0], state.loc[1], *action)
        if transit is None or (transit.feasible and transfer is None):
            return None
        left, right = cell_to_task(action[0], n), cell_to_task(action[1], n)
        q_now = self._q(state)
        if not transit.feasible:
            plan = JointActionPlan(left, right, transit, None, False, transit.reason, float("nan"), q_now)
        elif not transfer.feasible:
            plan = JointActionPlan(left, right, transit, transfer, False, transfer.reason, float("nan"), q_now)
        else:
            q_end = q_now.copy()
            nj = len(q_now) // 2
            for arm, task in ((0, left), (1, right)):
                if task != IDLE:
                    q_end[arm * nj:(arm + 1) * nj] = self.oracle.preplace_q(arm, task)
            plan = JointActionPlan(left, right, transit, transfer, True, "",
                                   transit.duration_s + transfer.duration_s, q_end)
        return StepOutcome(bool(plan.feasible), float(plan.cost_s), plan.reason, plan)

    def return_home(self, state: RearrangementState) -> StepOutcome:
        key = (state.loc, "home")
        if key not in self._cache:
            self.calls += 1
            if self.oracle_costs is not None:
                res = self.oracle_costs.home_motion(*state.loc)
            else:
                res = self.oracle.plan_return_home(self._q(state))
            self._cache[key] = StepOutcome(bool(res.feasible), float(res.duration_s), res.reason, res)
        return self._cache[key]


@dataclass(frozen=True)
class PlanningConfig:
    """Bounds of one planning run.

    max_step_backs: reverts allowed before giving up.
    max_executor_calls: planner (oracle) calls allowed.
    time_limit_s: wall time of the whole run (allocator + executor).
    """

    max_step_backs: int = 200
    max_executor_calls: int = 5000
    time_limit_s: float = 120.0

    def __post_init__(self) -> None:
        if self.max_step_backs < 0 or self.max_executor_calls < 1 or self.time_limit_s <= 0:
            raise ValueError(f"PlanningConfig bounds must be positive, got {self}")


@dataclass
class ExecutedStep:
    """One joint action as executed: task indices (`IDLE = -1`), its cost and the executor's detail."""

    left_task: int
    right_task: int
    cost_s: float
    predicted_cost_s: float
    detail: Any = None


@dataclass
class Schedule:
    """A method's sequence of joint actions and what it cost; the ROS `Schedule` message's core.

    steps: (left_task, right_task) task indices, `IDLE = -1`.
    cost_s: cumulative cost as measured by the executor (oracle-measured seconds for
        `OracleExecutor`, predicted for `ModelExecutor`), return home included.
    predicted_cost_s: the same sequence's cost under the cost model the method planned on.
    planning_time_s: wall time of the whole run; allocator_time_s: the part spent querying the
        cost model and in the allocator (the method's planning time, executor time excluded).
    """

    method: str
    success: bool
    reason: str
    steps: list[tuple[int, int]]
    cost_s: float
    predicted_cost_s: float
    planning_time_s: float
    allocator_time_s: float
    step_backs: int
    planner_calls: int
    rejected_actions: int
    executed: list[ExecutedStep] = field(default_factory=list)
    return_home: Any = None

    @property
    def tasks_done(self) -> int:
        return sum((left >= 0) + (right >= 0) for left, right in self.steps)


class _Limits:
    def __init__(self, config: PlanningConfig, executor: Executor) -> None:
        self.config, self.executor, self.t0 = config, executor, time.perf_counter()

    def exceeded(self, step_backs: int) -> str:
        if step_backs > self.config.max_step_backs:
            return f"step-back limit ({self.config.max_step_backs}) reached"
        if self.executor.calls >= self.config.max_executor_calls:
            return f"planner-call limit ({self.config.max_executor_calls}) reached"
        if time.perf_counter() - self.t0 > self.config.time_limit_s:
            return f"time limit ({self.config.time_limit_s:.0f} s) reached"
        return ""


def run_planning(
    instance: RearrangementInstance,
    model: CostModel,
    allocator: Allocator,
    executor: Executor | None = None,
    config: PlanningConfig = PlanningConfig(),
    start: RearrangementState | None = None,
    banned: dict[tuple, set[tuple[int, int]]] | None = None,
    reset_allocator: bool = True,
    started_s: float | None = None,
) -> Schedule:
    """Plan a whole rearrangement online: propose, execute, mask failures, step back at dead ends.

    `model` is what the allocator sees (predicted, Euclidean or oracle costs); `executor` decides
    feasibility and measures cost (default: `ModelExecutor(instance, model)`). `start` (default:
    the initial state) and `banned` (actions already known to fail, keyed by `state.key()`) let a
    method re-plan the rest of a rearrangement; the returned steps then start at `start`.
    `started_s` (a `time.perf_counter()` instant, with `reset_allocator`): when the request for
    this plan arrived, if it then waited (for its cost tables); the allocator's wall-clock budgets
    count from it, so that the plan is answered within them all the same (`methods.budget.waited_s`).
    """
    executor = ModelExecutor(instance, model) if executor is None else executor
    n = instance.n
    limits = _Limits(config, executor)
    alloc_time = 0.0
    if reset_allocator:
        t = time.perf_counter()
        allocator.reset(instance, model)
        if started_s is not None and hasattr(allocator, "count_budget_from"):
            allocator.count_budget_from(started_s)
        alloc_time += time.perf_counter() - t
    states: list[RearrangementState] = [initial_state(instance) if start is None else start]
    taken: list[tuple[tuple[int, int], StepOutcome, float]] = []  # action, outcome, predicted cost
    banned = {k: set(v) for k, v in (banned or {}).items()}
    failed_at_locations: dict[tuple[int, int], set[tuple[int, int]]] = {}   # see Executor.by_locations
    by_locations = bool(getattr(executor, "by_locations", False))
    step_backs = rejected = 0
    reason, home = "", None

    def finish(success: bool, why: str) -> Schedule:
        steps = [(cell_to_task(a[0], n), cell_to_task(a[1], n)) for a, _, _ in taken]
        executed = [ExecutedStep(s[0], s[1], o.cost_s, p, o.detail) for s, (_, o, p) in zip(steps, taken)]
        cost = float(sum(o.cost_s for _, o, _ in taken))
        pred = float(sum(p for _, _, p in taken))
        if success:
            cost += home.cost_s
            pred += float(model.return_home(*states[-1].loc)[0])
        return Schedule(
            allocator.name, success, why, steps, cost if success else float("nan"), pred,
            time.perf_counter() - limits.t0, alloc_time, step_backs, executor.calls, rejected,
            executed, home.detail if (success and home is not None) else None,
        )

    while True:
        state = states[-1]
        why = limits.exceeded(step_backs)
        if why:
            return finish(False, why)
        dead_end = False
        if state.complete:
            home = executor.return_home(state)
            if home.feasible:
                return finish(True, "")
            reason = f"return home failed ({home.reason})"
            dead_end = True
        else:
            t = time.perf_counter()
            cm = cost_matrix(instance, model, state)  # the cost-model query counts as planning time
            alloc_time += time.perf_counter() - t
            mask = cm.mask.copy()
            for a in (*banned.get(state.key(), ()), *failed_at_locations.get(tuple(state.loc), ())):
                mask[a] = False
            if not mask.any():
                dead_end = True
            else:
                t = time.perf_counter()
                try:
                    action = allocator.propose(instance, state, CostMatrix(cm.transit_s, cm.transfer_s, mask))
                except PlanAbandoned as exc:
                    return finish(False, f"plan abandoned: {exc}")
                finally:
                    alloc_time += time.perf_counter() - t
                if action is None:
                    dead_end = True
                else:
                    action = (int(action[0]), int(action[1]))
                    if not (0 <= action[0] <= n and 0 <= action[1] <= n) or not mask[action]:
                        raise ValueError(f"allocator {allocator.name!r} proposed {action}, which the global mask forbids")
                    outcome = executor.execute(state, action)
                    if not outcome.feasible:
                        banned.setdefault(state.key(), set()).add(action)
                        if by_locations:
                            failed_at_locations.setdefault(tuple(state.loc), set()).add(action)
                        rejected += 1
                        reason = f"joint action {action} failed ({outcome.reason})"
                        continue
                    predicted = float(cm.transit_s[action] + cm.transfer_s[action])
                    taken.append((action, outcome, predicted))
                    states.append(state.update(action, outcome.cost_s))
                    continue
        if dead_end:
            if len(states) == 1:
                return finish(False, f"no feasible joint action from the start state (last failure: {reason or 'none'})")
            states.pop()
            prev_action, _, _ = taken.pop()
            banned.setdefault(states[-1].key(), set()).add(prev_action)
            step_backs += 1
