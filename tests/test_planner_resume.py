"""Checkpoint and resume: a run interrupted between rounds and resumed ends with the same plan."""

from __future__ import annotations

import numpy as np
import pytest

from ergoplan.planners import ergodic
from ergoplan.planners.base import PlanningError, problem_from_polygons

from planner_helpers import SQUARE


class Interrupted(Exception):
    pass


def _problem(duration_s=8.0, comm="full"):
    return problem_from_polygons(500, 500, SQUARE, K=6, n_robots=3, duration_s=duration_s, communication=comm,
                                 start_poses=[[150, 150, 0], [350, 150, 1.5], [250, 350, 3.0]])


def _interrupt_after(seconds):
    def progress(done_s, total_s, metric):
        if done_s >= seconds:
            raise Interrupted
    return progress


def _same(a, b):
    for ta, tb in zip(a.trajectories, b.trajectories):
        for name in ("pose", "speed_mm_s", "turn_rad_s", "tool_on", "dimples"):
            assert getattr(ta, name).tobytes() == getattr(tb, name).tobytes(), name
    assert a.stats.solves == b.stats.solves and a.stats.failures == b.stats.failures
    assert np.array_equal(a.dimple_coefficients, b.dimple_coefficients)


def test_resumed_run_is_identical_to_an_uninterrupted_one(tmp_path):
    problem = _problem()
    whole = ergodic.plan(problem)
    path = str(tmp_path / "run.checkpoint")
    settings = ergodic.ErgodicSettings(checkpoint=path, checkpoint_every_s=0.0)
    with pytest.raises(Interrupted):
        ergodic.plan(problem, progress=_interrupt_after(3.0), settings=settings)
    saved = ergodic.load_checkpoint(path, ergodic.run_fingerprint(problem, settings))
    assert saved.rnd == 3                       # the last finished round, not the start
    resumed = ergodic.plan(problem, settings=ergodic.ErgodicSettings(checkpoint=path, resume=True))
    _same(whole, resumed)


def test_resume_twice_and_on_two_workers(tmp_path):
    """Interrupted twice, resumed on a different worker count each time: still the same plan."""
    problem = _problem(comm="none")
    whole = ergodic.plan(problem)
    path = str(tmp_path / "run.checkpoint")
    with pytest.raises(Interrupted):
        ergodic.plan(problem, progress=_interrupt_after(2.0),
                     settings=ergodic.ErgodicSettings(checkpoint=path, checkpoint_every_s=0.0))
    with pytest.raises(Interrupted):
        ergodic.plan(problem, progress=_interrupt_after(5.0),
                     settings=ergodic.ErgodicSettings(checkpoint=path, checkpoint_every_s=0.0, resume=True,
                                                      workers=2))
    resumed = ergodic.plan(problem, settings=ergodic.ErgodicSettings(checkpoint=path, resume=True))
    _same(whole, resumed)


def test_checkpoint_of_another_job_is_refused(tmp_path):
    path = str(tmp_path / "run.checkpoint")
    with pytest.raises(Interrupted):
        ergodic.plan(_problem(), progress=_interrupt_after(2.0),
                     settings=ergodic.ErgodicSettings(checkpoint=path, checkpoint_every_s=0.0))
    with pytest.raises(PlanningError, match="different job"):
        ergodic.plan(_problem(duration_s=9.0), settings=ergodic.ErgodicSettings(checkpoint=path, resume=True))
    with pytest.raises(PlanningError, match="no checkpoint"):
        ergodic.plan(_problem(), settings=ergodic.ErgodicSettings(checkpoint=str(tmp_path / "none"), resume=True))
