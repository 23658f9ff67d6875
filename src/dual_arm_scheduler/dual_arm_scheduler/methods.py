"""Every scheduling method by name: the classical baselines and the RL allocator, one factory.

What the scheduler node's `method` parameter, the benchmark and the demo accept. 'rl' loads the
shipped attention allocator (or `allocator_model`); 'portfolio' plans with both the allocator's
search and perfect matching + TSP and keeps the cheaper plan under the cost model
(`baselines.portfolio`); the baselines come from `baselines.make_method`. Any method may carry '+ls'
(local search on its plan under the predicted costs).
"""
from __future__ import annotations

from .baselines import BASE_METHODS, make_method
from .planning import Allocator

RL_METHOD = 'rl'
PORTFOLIO_METHOD = 'portfolio'
ALLOCATOR_METHODS = (RL_METHOD, PORTFOLIO_METHOD)  # the methods that load the RL allocator


def method_names() -> list[str]:
    """Every accepted name, in the order the README lists them."""
    bases = [*ALLOCATOR_METHODS, *BASE_METHODS]
    return bases + [f'{b}+ls' for b in bases]


def check_method(name: str) -> str:
    """The name, or ValueError listing the accepted ones."""
    if name not in method_names():
        raise ValueError(f"unknown method {name!r}: expected one of {', '.join(method_names())}")
    return name


def make_allocator(name: str, allocator_model: str = '') -> Allocator:
    """A fresh allocator of method `name` (one per planning run: allocators keep per-run state)."""
    check_method(name)
    base, _, suffix = name.partition('+')
    if base not in ALLOCATOR_METHODS:
        return make_method(name)
    from .allocator.inference import make_rl_allocator  # torch model: loaded only when asked for
    return make_rl_allocator(allocator_model or None, local_search=(suffix == 'ls'),
                             portfolio=(base == PORTFOLIO_METHOD))
