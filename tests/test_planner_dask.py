"""The round's solves on a Dask cluster (2 local workers on 127.0.0.1) give the same plan as in-process,
also when a worker is killed in the middle of the run."""

import os
import signal
import time

import pytest

distributed = pytest.importorskip("distributed")

from ergoplan.planners.base import problem_from_polygons  # noqa: E402
from ergoplan.planners.ergodic import ErgodicSettings, plan  # noqa: E402

CLUSTER = dict(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None)


@pytest.fixture(scope="module")
def problem():
    return problem_from_polygons(300.0, 300.0, [[20, 20], [280, 20], [280, 280], [20, 280]], K=6,
                                 n_robots=3, duration_s=6.0, seed=1)


@pytest.fixture(scope="module")
def local_plan(problem):
    return plan(problem)


def assert_same_plan(a, b):
    assert len(a.trajectories) == len(b.trajectories)
    for x, y in zip(a.trajectories, b.trajectories):
        assert x.pose.tobytes() == y.pose.tobytes()
        assert x.dimples.tobytes() == y.dimples.tobytes()


def test_dask_cluster_plan_is_identical_to_the_local_one(problem, local_plan):
    with distributed.LocalCluster(**CLUSTER) as cluster:
        remote = plan(problem, settings=ErgodicSettings(cluster=cluster.scheduler_address))
    assert_same_plan(local_plan, remote)


def test_a_worker_killed_mid_run_does_not_change_the_plan(problem, local_plan):
    """The progress callback SIGKILLs one worker process after the second round (its Nanny restarts
    it): the pool rebuilds the lost actor and solves the round again, and the plan is byte-identical.
    Should the pool not survive, the only acceptable outcome is a clear RuntimeError, never a wrong plan."""
    started = time.monotonic()
    with distributed.LocalCluster(**CLUSTER) as cluster, \
            distributed.Client(cluster.scheduler_address, timeout="20s") as client:
        client.wait_for_workers(2, timeout=30)
        before = client.run(os.getpid)
        assert len(before) == 2
        killed = []

        def progress(done_s, total_s, metric):
            if done_s >= 2.0 - 1e-9 and not killed:
                pid = before[sorted(before)[0]]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)

        try:
            remote = plan(problem, progress=progress, settings=ErgodicSettings(cluster=cluster.scheduler_address))
        except RuntimeError as error:   # acceptable only as a clear message about the cluster
            assert killed and "Dask cluster" in str(error), error
            pytest.fail(f"the pool did not survive a killed worker: {error}")
        assert killed, "the worker was never killed"
        assert_same_plan(local_plan, remote)
        # the worker really died: its Nanny started a new process in its place (or is about to)
        client.wait_for_workers(2, timeout=30)
        after = client.run(os.getpid)
        assert killed[0] not in after.values()
    assert time.monotonic() - started < 60


def test_a_cluster_that_loses_every_worker_is_a_clear_error(problem, monkeypatch):
    """Both workers killed and not restarted: no plan, a RuntimeError that says what happened."""
    from ergoplan.planners import pool

    monkeypatch.setattr(pool.DaskPool, "WORKER_WAIT_S", 1.0)
    with distributed.LocalCluster(**CLUSTER) as cluster, \
            distributed.Client(cluster.scheduler_address, timeout="20s") as client:
        client.wait_for_workers(2, timeout=30)
        pids = client.run(os.getpid)
        killed = []

        def progress(done_s, total_s, metric):
            if done_s >= 2.0 - 1e-9 and not killed:
                for nanny in cluster.workers.values():
                    nanny.close_gracefully()        # no restart
                for pid in pids.values():
                    os.kill(pid, signal.SIGKILL)
                killed.append(True)

        # the last attempt finds no workers, or (the scheduler not yet told) builds on dying ones
        with pytest.raises(RuntimeError, match=r"the Dask cluster at \S+ failed a round 3 times in a row "
                                               r"\(lost or unreachable workers\); last error: .*(no workers|"
                                               r"could not build the solver on any worker)"):
            plan(problem, progress=progress, settings=ErgodicSettings(cluster=cluster.scheduler_address))
        assert killed


def test_unreachable_cluster_is_a_clear_error():
    problem = problem_from_polygons(300.0, 300.0, [[20, 20], [280, 20], [280, 280], [20, 280]], K=4,
                                    n_robots=2, duration_s=2.0)
    with pytest.raises(RuntimeError, match="cannot reach the Dask cluster"):
        plan(problem, settings=ErgodicSettings(cluster="tcp://127.0.0.1:9"))


def test_compile_with_an_unreachable_cluster_is_a_one_line_input_error(tmp_path, cli):
    from test_compile import short_job

    result = cli("compile", short_job(tmp_path), "-o", tmp_path / "a.plan", "--quiet",
                 "--cluster", "tcp://127.0.0.1:9")
    assert result.code == 2 and "Traceback" not in result.err
    assert "--cluster: cannot reach the Dask cluster at tcp://127.0.0.1:9" in result.err
    assert not (tmp_path / "a.plan").exists()
