"""Robots without communication in the twin: a bump must not throw them out of step and jam them.

The scene is a stretch of a real no-communication plan (club, 900 s, planner seed 1: records of
t = 470-530 s, tests/data/nocomm-club-470s.csv): each robot covers the whole sheet, the four pass
within 80 mm of each other most of the time, and at 480.8 s robots 1 and 3 are planned 57 mm apart
(bodies 75 mm): a forced contact. Their plans keep clear of each other only on their common schedule.
"""

from pathlib import Path

import numpy as np
import pytest

from ergoplan.sim.conditions import Conditions
from ergoplan.sim.runner import simulate
from ergoplan.sim.synthetic import PAPER_ROBOT, plan_from_trajectories

SCENE = Path(__file__).resolve().parent / "data" / "nocomm-club-470s.csv"
# the firmware's bump handling before the schedule rejoin (bench/nocomm.py's "before")
BEFORE = {"bump_rejoin": "shift", "escape_from": 1, "backoff_ms": 400, "backoff_doublings": 0,
          "wait_max_ms": 2000, "wait_doublings": 2, "shift_skip_after": 2}


@pytest.fixture(scope="module")
def club_scene():
    rows = np.loadtxt(SCENE, delimiter=",", comments="#")
    trajectories, tool_on = [], []
    for rid in (1, 2, 3, 4):
        r = rows[rows[:, 0] == rid]
        trajectories.append((r[:, 1], r[:, 2:5], r[:, 5], r[:, 6]))
        tool_on.append(r[:, 7] > 0.5)
    return plan_from_trajectories(trajectories, 500.0, 500.0, tool_on=tool_on, robot=PAPER_ROBOT)


def _figures(plan, firmware, seed):
    run = simulate(plan, Conditions(firmware=firmware), seed)
    planned = sum(len(r.dimples) for r in plan.robots)
    return (sum(r.finished for r in run.robots), sum(r.bumps for r in run.robots),
            sum(len(r.placed) for r in run.robots) / planned)


def test_the_scene_has_its_contact_on_schedule(club_scene):
    """An independent look at the plan: bodies overlap in the plan once (robots 1 and 3 near 10.8 s)."""
    pos = np.stack([np.stack([r.records["x_mm"], r.records["y_mm"]], 1) for r in club_scene.robots]).astype(float)
    d = np.hypot(*(pos[0] - pos[2]).T)
    t = club_scene.robots[0].records["t_ms"] / 1000.0
    assert d.min() < 60.0 and 10.0 < t[np.argmin(d)] < 11.5


def test_a_bump_no_longer_throws_the_robots_out_of_step(club_scene):
    """Before: the shifted schedule and the random-heading escape leave the robots out of the step their
    plans keep clear on; in this crowd every robot then bumps again and again (measured, twin seeds 1
    and 2: 30 and 34 bumps, 48 and 57 % of the dimples placed). Now: back in step after the contact,
    all four finish with nearly every dimple placed (2 bumps, 99 %)."""
    fin, bumps, placed = _figures(club_scene, BEFORE, 1)
    assert bumps > 25 and placed < 0.7
    fin, bumps, placed = _figures(club_scene, {}, 1)
    assert fin == 4 and bumps <= 6 and placed >= 0.97
