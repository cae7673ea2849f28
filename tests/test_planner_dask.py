"""The round's solves on a Dask cluster (2 local workers on 127.0.0.1) give the same plan as in-process."""

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from ergoplan.planners.base import problem_from_polygons  # noqa: E402
from ergoplan.planners.ergodic import ErgodicSettings, plan  # noqa: E402


def test_dask_cluster_plan_is_identical_to_the_local_one():
    problem = problem_from_polygons(300.0, 300.0, [[20, 20], [280, 20], [280, 280], [20, 280]], K=6,
                                    n_robots=3, duration_s=6.0, seed=1)
    local = plan(problem)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        remote = plan(problem, settings=ErgodicSettings(cluster=cluster.scheduler_address))
    for a, b in zip(local.trajectories, remote.trajectories):
        assert a.pose.tobytes() == b.pose.tobytes()
        assert a.dimples.tobytes() == b.dimples.tobytes()


def test_unreachable_cluster_is_a_clear_error():
    problem = problem_from_polygons(300.0, 300.0, [[20, 20], [280, 20], [280, 280], [20, 280]], K=4,
                                    n_robots=2, duration_s=2.0)
    with pytest.raises(RuntimeError, match="cannot reach the Dask cluster"):
        plan(problem, settings=ErgodicSettings(cluster="tcp://127.0.0.1:9"))
