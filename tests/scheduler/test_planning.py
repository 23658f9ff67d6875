"""The planning loop: failures injected into the executor are recovered by masking and step-back."""
from __future__ import annotations

import numpy as np
import pytest

from dual_arm_scheduler.methods import make_method, plan
from dual_arm_scheduler.core.costs import EuclideanCostModel
from dual_arm_scheduler.core.planning import ModelExecutor, PlanningConfig, StepOutcome, run_planning
from dual_arm_scheduler.core.problem import cost_matrix, sample_geometric_instance, step
from dual_arm_scheduler.core.state import RearrangementState, initial_state, task_to_cell


class FailingExecutor:
    """Failure injection: a real executor that reports chosen joint actions as planner failures.

    `fail(state, action) -> bool` decides; the rest goes to the wrapped executor."""

    def __init__(self, inner, fail):
        self.inner, self.fail, self.failed = inner, fail, []

    @property
    def calls(self):
        return self.inner.calls

    def execute(self, state: RearrangementState, action):
        if self.fail(state, action):
            self.inner.calls += 1
            self.failed.append((state.key(), action))
            return StepOutcome(False, float("nan"), "no_path")
        return self.inner.execute(state, action)

    def return_home(self, state):
        return self.inner.return_home(state)


def make(n, seed):
    inst = sample_geometric_instance(n, seed)
    return inst, EuclideanCostModel.from_instance(inst)


def replay(inst, model, steps):
    state = initial_state(inst)
    states = [state]
    for left, right in steps:
        state = step(inst, model, state, (task_to_cell(left, inst.n), task_to_cell(right, inst.n))).state
        states.append(state)
    return states


@pytest.mark.parametrize("method", ["greedy", "exact", "matching"])
def test_failed_action_is_masked_and_replanned(method):
    inst, model = make(6, 1)
    free = plan(method, inst, model)
    first = (task_to_cell(free.steps[0][0], 6), task_to_cell(free.steps[0][1], 6))
    # the method's favourite first action fails in the "motion planner"
    ex = FailingExecutor(ModelExecutor(inst, model), lambda s, a: not s.done.any() and a == first)
    sched = run_planning(inst, model, make_method(method), ex)
    assert sched.success and sched.rejected_actions == 1
    assert (task_to_cell(sched.steps[0][0], 6), task_to_cell(sched.steps[0][1], 6)) != first
    assert replay(inst, model, sched.steps)[-1].complete


@pytest.mark.parametrize("method", ["greedy", "exact", "matching+ls"])
def test_dead_end_is_recovered_by_step_back(method):
    inst, model = make(6, 2)
    free = plan(method, inst, model)
    states = replay(inst, model, free.steps)
    trap = states[2].key()  # the state after the method's second step: everything fails there
    ex = FailingExecutor(ModelExecutor(inst, model), lambda s, a: s.key() == trap)
    sched = run_planning(inst, model, make_method(method), ex)
    assert sched.success, sched.reason
    assert sched.step_backs >= 1
    assert all(s.key() != trap for s in replay(inst, model, sched.steps))
    legal_at_trap = int(cost_matrix(inst, model, states[2]).mask.sum())
    # greedy tries every legal action before stepping back; a plan follower may give up earlier
    assert 1 <= len(ex.failed) <= legal_at_trap
    if method == "greedy":
        assert len(ex.failed) == legal_at_trap


def test_return_home_failure_steps_back():
    inst, model = make(3, 3)

    class HomeFails(FailingExecutor):
        def return_home(self, state):
            if state.loc == self.bad_loc:
                return StepOutcome(False, float("nan"), "no_path")
            return self.inner.return_home(state)

    free = plan("exact", inst, model)
    ex = HomeFails(ModelExecutor(inst, model), lambda s, a: False)
    ex.bad_loc = replay(inst, model, free.steps)[-1].loc
    sched = run_planning(inst, model, make_method("exact"), ex)
    assert sched.success and sched.step_backs >= 1
    assert replay(inst, model, sched.steps)[-1].loc != ex.bad_loc


def test_limits_give_an_honest_failure():
    inst, model = make(5, 4)
    everything_fails = FailingExecutor(ModelExecutor(inst, model), lambda s, a: True)
    sched = run_planning(inst, model, make_method("greedy"), everything_fails)
    assert not sched.success and "start state" in sched.reason and "no_path" in sched.reason
    assert np.isnan(sched.cost_s) and sched.rejected_actions > 0
    # a trap after every first step: step-backs exhaust the bound
    ex = FailingExecutor(ModelExecutor(inst, model), lambda s, a: int(s.done.sum()) >= 1)
    sched = run_planning(inst, model, make_method("greedy"), ex, PlanningConfig(max_step_backs=3))
    assert not sched.success and "step-back limit" in sched.reason and sched.step_backs == 4
    sched = run_planning(inst, model, make_method("greedy"), ex, PlanningConfig(max_executor_calls=10))
    assert not sched.success and "planner-call limit" in sched.reason


def test_mask_violation_by_an_allocator_is_an_error():
    inst, model = make(3, 5)

    class Bad:
        name = "bad"

        def reset(self, instance, model):
            pass

        def propose(self, instance, state, matrix):
            return (3, 3)  # both idle: never legal

    with pytest.raises(ValueError, match="global mask forbids"):
        run_planning(inst, model, Bad())


class ScriptedAllocator:
    """Proposes the first action of `script` the mask allows at the state's (done count, locations),
    recording the mask it was shown; None (a dead end) when the script has nothing allowed."""

    name = "scripted"

    def __init__(self, script):
        self.script, self.seen = script, []

    def reset(self, instance, model):
        pass

    def propose(self, instance, state, matrix):
        key = (int(np.sum(state.done)), tuple(int(x) for x in state.loc))
        self.seen.append((key, matrix.mask.copy()))
        return next((a for a in self.script.get(key, ()) if matrix.mask[a]), None)


@pytest.mark.parametrize("by_locations", [True, False])
def test_a_failure_is_masked_at_every_state_with_the_same_locations_when_the_executor_says_so(by_locations):
    """Left arm: task 0 (the right idle), then task 1 fails from there; after the step-back it
    reaches the same locations by task 3 then task 0. An executor whose outcomes depend on the
    locations alone has task 1 masked there too; another executor has it tried again."""
    inst, model = make(4, 3)
    n = inst.n
    idle = n
    assert inst.reachable[0, [0, 1, 3]].all()
    script = {(0, (-1, -1)): [(0, idle), (3, idle)], (1, (0, -1)): [(1, idle)], (1, (3, -1)): [(0, idle)],
              (2, (0, -1)): [(1, idle)]}
    alloc = ScriptedAllocator(script)
    inner = ModelExecutor(inst, model)
    inner.by_locations = by_locations
    ex = FailingExecutor(inner, lambda s, a: tuple(s.loc) == (0, -1) and a == (1, idle))
    ex.by_locations = by_locations
    run_planning(inst, model, alloc, ex, PlanningConfig(max_step_backs=20))
    at_second_visit = [mask for key, mask in alloc.seen if key == (2, (0, -1))]
    assert at_second_visit, "the script did not reach (0, -1) a second time"
    assert cost_matrix(inst, model, replay(inst, model, [(3, -1), (0, -1)])[-1]).mask[1, idle]
    assert bool(at_second_visit[0][1, idle]) is (not by_locations)
    assert len(ex.failed) == (1 if by_locations else 2)
