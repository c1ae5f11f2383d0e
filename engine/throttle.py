"""A periodic job allowed a share of the elapsed time: display refreshes, noise estimates.

No Blender import: the viewport's background thread uses it too.
"""

from __future__ import annotations

import time


class Throttle:
    """A periodic job (display refresh, noise estimate) allowed `budget` of the elapsed time:
    due when `interval` has passed since the last run and one more run, costing what the last
    one did, keeps its total within the budget."""

    def __init__(self, budget: float, interval: float) -> None:
        self.budget = budget
        self.interval = interval
        self.start = self.next_run = time.perf_counter()
        self.seconds = 0.0
        self.runs = 0
        self.last_cost = 0.0

    def restart(self) -> None:
        self.start = self.next_run = time.perf_counter()

    def due(self) -> bool:
        now = time.perf_counter()
        within_budget = self.seconds + self.last_cost <= self.budget * (now - self.start)
        return now >= self.next_run and within_budget

    def done(self, seconds: float) -> None:
        self.seconds += seconds
        self.runs += 1
        self.last_cost = seconds
        self.next_run = time.perf_counter() + self.interval
