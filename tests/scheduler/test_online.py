"""Online execution: a failed joint action is masked at its real state and the run resumes there."""
import numpy as np
import pytest

from dual_arm_scheduler.methods import make_method
from dual_arm_scheduler.core.costs import EuclideanCostModel
from dual_arm_scheduler.core.online import ExecutionAborted, OnlineConfig, run_online
from dual_arm_scheduler.core.planning import ModelExecutor, StepOutcome
from dual_arm_scheduler.core.problem import sample_geometric_instance


class FailingExecutor:
    """Takes the model's word, except that the first `fail_first` joint actions fail."""

    def __init__(self, instance, model, fail_first: int):
        self.inner = ModelExecutor(instance, model)
        self.fail_first = fail_first
        self.attempts: list[tuple[tuple, tuple[int, int]]] = []
        self.calls = 0

    def execute(self, state, action):
        self.calls += 1
        self.attempts.append((state.key(), action))
        if len(self.attempts) <= self.fail_first:
            return StepOutcome(False, float('nan'), 'no_path')
        return self.inner.execute(state, action)

    def return_home(self, state):
        return self.inner.return_home(state)


@pytest.mark.parametrize('method', ['greedy', 'matching', 'exact'])
def test_failures_are_masked_and_the_run_resumes_where_it_failed(method):
    instance = sample_geometric_instance(6, seed=3)
    model = EuclideanCostModel.from_instance(instance)
    executor = FailingExecutor(instance, model, fail_first=2)
    result = run_online(instance, model, make_method(method), executor)
    assert result.success, result.reason
    assert result.step_backs == 2
    assert result.state.complete
    done = sorted(t for s in result.steps for t in (s.left_task, s.right_task) if t >= 0)
    assert done == list(range(6))
    (key0, a0), (key1, a1), (key2, a2) = executor.attempts[:3]
    assert key0 == key1 == key2, 'a failure must be retried from the same (real) state'
    assert len({a0, a1, a2}) == 3, 'a failed action is never proposed again at that state'
    assert result.total_cost_s == pytest.approx(sum(s.cost_s for s in result.steps) + result.return_home_s)
    assert result.return_home_s > 0


def test_step_back_limit_gives_an_honest_failure():
    instance = sample_geometric_instance(4, seed=1)
    model = EuclideanCostModel.from_instance(instance)
    executor = FailingExecutor(instance, model, fail_first=100)
    result = run_online(instance, model, make_method('greedy'), executor, OnlineConfig(max_step_backs=3))
    assert not result.success and 'step-back limit (3)' in result.reason
    assert result.steps == [] and result.step_backs == 4


def test_stop_request_ends_between_steps():
    instance = sample_geometric_instance(6, seed=2)
    model = EuclideanCostModel.from_instance(instance)
    executor = FailingExecutor(instance, model, fail_first=0)
    result = run_online(instance, model, make_method('greedy'), executor,
                        should_stop=lambda: len(executor.attempts) >= 2)
    assert not result.success and result.reason == 'canceled' and len(result.steps) == 2
    assert np.count_nonzero(result.state.done) >= 2


class BlockedAtExecutor(FailingExecutor):
    """Every joint action fails from the state reached after the first step (an arm resting in the
    way of everything), as long as the arms are not home."""

    def __init__(self, instance, model):
        super().__init__(instance, model, fail_first=0)
        self.blocked_done = None

    def execute(self, state, action):
        self.calls += 1
        if self.blocked_done is None and state.done.any():
            self.blocked_done = state.done.tobytes()
        if state.done.tobytes() == self.blocked_done and state.loc != (-1, -1):
            return StepOutcome(False, float('nan'), 'goal_in_collision')
        return self.inner.execute(state, action)


def test_a_real_dead_end_is_left_by_retreating_home():
    instance = sample_geometric_instance(6, seed=5)
    model = EuclideanCostModel.from_instance(instance)
    executor = BlockedAtExecutor(instance, model)
    result = run_online(instance, model, make_method('greedy'), executor, OnlineConfig(max_step_backs=200))
    assert result.success, result.reason
    retreats = [k for k, s in enumerate(result.steps) if (s.left_task, s.right_task) == (-1, -1)]
    assert len(retreats) == 1 and retreats[0] == 1, 'one retreat, right after the blocking step'
    assert result.steps[1].cost_s > 0 and result.state.complete


class AbortingExecutor(FailingExecutor):
    """The third joint action fails in a way a step-back cannot answer (ExecutionAborted)."""

    def __init__(self, instance, model, cell_moved: bool):
        super().__init__(instance, model, fail_first=0)
        self.cell_moved = cell_moved

    def execute(self, state, action):
        self.calls += 1
        if self.calls == 3:
            raise ExecutionAborted('executor error -12: transfer timed out', cell_moved=self.cell_moved)
        return self.inner.execute(state, action)


@pytest.mark.parametrize('cell_moved', [True, False])
def test_a_failure_that_moved_the_cell_or_a_refused_goal_is_never_a_step_back(cell_moved):
    """The run ends at once with the executor's message; the state stays the last one the cell was
    known in (two steps done), and the result says whether the cell moved since."""
    instance = sample_geometric_instance(6, seed=3)
    model = EuclideanCostModel.from_instance(instance)
    executor = AbortingExecutor(instance, model, cell_moved)
    result = run_online(instance, model, make_method('greedy'), executor)
    assert not result.success and result.step_backs == 0 and executor.calls == 3
    assert 'transfer timed out' in result.reason and result.reason.startswith('aborted at (')
    assert len(result.steps) == 2 and result.cell_moved_on_abort is cell_moved


class RetreatAborts(BlockedAtExecutor):
    def return_home(self, state):
        raise ExecutionAborted('executor error -4: path tolerance violated')


def test_an_abort_on_the_retreat_home_is_reported_as_such():
    instance = sample_geometric_instance(6, seed=5)
    model = EuclideanCostModel.from_instance(instance)
    result = run_online(instance, model, make_method('greedy'), RetreatAborts(instance, model),
                        OnlineConfig(max_step_backs=200))
    assert not result.success and result.cell_moved_on_abort
    assert result.reason.startswith('aborted on the retreat home: executor error -4'), result.reason


class CountingSolver:
    """A Solver (matching's) that counts how often it is asked for a plan."""

    def __init__(self, inner):
        self.inner, self.name, self.solves = inner, inner.name, 0

    def prepare(self, instance, model):
        self.inner.prepare(instance, model)

    def solve(self, start, first_mask):
        self.solves += 1
        return self.inner.solve(start, first_mask)


@pytest.mark.parametrize('repair', ['replan', 'none'])
def test_a_plan_that_goes_as_planned_is_made_once_and_followed(repair):
    """Each step that succeeds leaves the state the plan expected: no re-plan, and a method
    without repair (classical mTSP as the paper runs it) completes when nothing fails."""
    from dual_arm_scheduler.methods.common import PlanFollower
    from dual_arm_scheduler.methods.matching import MatchingSolver

    instance = sample_geometric_instance(8, seed=4)
    model = EuclideanCostModel.from_instance(instance)
    solver = CountingSolver(MatchingSolver())
    result = run_online(instance, model, PlanFollower(solver, repair=repair), ModelExecutor(instance, model))
    assert result.success, result.reason
    assert solver.solves == 1
    assert len(result.steps) >= 4
    assert result.total_cost_s == pytest.approx(result.predicted_cost_s)


def test_after_a_failure_the_method_plans_again_from_the_real_state():
    from dual_arm_scheduler.methods.common import PlanFollower
    from dual_arm_scheduler.methods.matching import MatchingSolver

    instance = sample_geometric_instance(8, seed=4)
    model = EuclideanCostModel.from_instance(instance)
    solver = CountingSolver(MatchingSolver())
    result = run_online(instance, model, PlanFollower(solver), FailingExecutor(instance, model, fail_first=1))
    assert result.success and result.step_backs == 1
    assert solver.solves == 2
