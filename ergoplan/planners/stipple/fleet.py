"""Plan the fleet's moves in time order: each robot decides its next move when its last one ends, against
the paths the others have planned so far (traffic.py), so no robot is planned wholly before another.

A robot whose moves are all blocked stays where it is and tries again a record later while another
robot is moving, else when the next robot decides (nothing it could meet changes before); it is done
when it has nothing left or no robot can change its way any more.
"""

from __future__ import annotations

from typing import Protocol

from ..base import PlanningProblem
from .drive import Drive
from .traffic import Traffic


class Driver(Protocol):
    index: int          # the robot
    j: int              # the record of its next decision
    done: bool

    def decide(self, traffic: Traffic) -> bool: ...      # plans a move (True) or stays at rest (False)

    def result(self) -> Drive: ...


def drive_fleet(problem: PlanningProblem, drivers: list[Driver], traffic: Traffic | None = None) -> list[Drive]:
    """Every driver's Drive, decided in time order (ties by robot index); separation kept by `traffic`."""
    traffic = Traffic(problem) if traffic is None else traffic
    steps = problem.steps
    while True:
        active = [d for d in drivers if not d.done and d.j < steps]
        if not active:
            break
        driver = min(active, key=lambda d: (d.j, d.index))
        if driver.decide(traffic) or driver.done:
            continue
        others = [d for d in drivers if d is not driver]
        if any(traffic.moving_until[d.index] > driver.j for d in others):
            driver.j += 1
            continue
        pending = [d.j for d in others if not d.done and d.j < steps]
        if not pending:
            driver.done = True
        else:
            driver.j = max(driver.j + 1, min(pending))
    return [d.result() for d in drivers]
