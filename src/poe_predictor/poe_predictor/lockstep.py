"""Open-loop rollouts run side by side, so that the experts' neighbour searches are batched.

A rollout is written as a generator: whenever a step needs conditional densities (Eqs.
5.21-5.23) it yields its requests, a list of (ConditionalKDE, Y (F, K)), and is sent back one list
of WeightedSamples per request; its return value is its result. run_in_lockstep advances many
rollouts together and answers, per round, all rows asked of one KDE with one condition_many call:
one k-d tree query for all of them, whose fixed cost is most of a single point's (about 55 us
here) and which finds the tree's nodes still in cache. Each row's conditional is the one a query
of that row alone gives, so a rollout's result does not depend on which rollouts run beside it.
"""

from __future__ import annotations

from collections.abc import Generator
from typing import Any

import numpy as np

from poe_predictor.kde import ConditionalKDE, WeightedSamples

Array = np.ndarray
Requests = list[tuple[ConditionalKDE, Array]]
Rollout = Generator[Requests, list[list[WeightedSamples]], Any]


def run_in_lockstep(rollouts: list[Rollout]) -> list[Any]:
    """The return values of the rollout generators, advanced together (module docstring)."""
    results: list[Any] = [None] * len(rollouts)
    pending: dict[int, Requests] = {}

    def advance(i: int, answer: list[list[WeightedSamples]] | None) -> None:
        try:
            pending[i] = rollouts[i].send(answer)
        except StopIteration as stop:
            results[i] = stop.value
            pending.pop(i, None)

    for i in range(len(rollouts)):
        advance(i, None)
    while pending:
        answers = {i: [None] * len(requests) for i, requests in pending.items()}
        batches: dict[int, tuple[ConditionalKDE, list[tuple[int, int, Array]]]] = {}
        for i, requests in pending.items():
            for j, (kde, y) in enumerate(requests):
                batches.setdefault(id(kde), (kde, []))[1].append((i, j, y))
        for kde, rows in batches.values():
            conditionals = kde.condition_many(np.concatenate([y for _, _, y in rows]))
            start = 0
            for i, j, y in rows:
                answers[i][j] = conditionals[start : start + len(y)]
                start += len(y)
        for i, answer in answers.items():
            advance(i, answer)
    return results


def run_alone(rollout: Rollout) -> Any:
    """One rollout's return value (run_in_lockstep of one)."""
    return run_in_lockstep([rollout])[0]
