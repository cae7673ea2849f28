"""Trials on a Dask cluster (2 local worker processes on 127.0.0.1): the same results as in this process."""

import math
import os
from concurrent.futures import ThreadPoolExecutor

import pytest

distributed = pytest.importorskip("distributed")

from ergoplan.sim import trials as trials_module  # noqa: E402
from ergoplan.sim.conditions import Conditions  # noqa: E402
from ergoplan.sim.synthetic import plan_from_trajectories, wander_trajectory  # noqa: E402
from ergoplan.sim.trials import ClusterError, ordered_map, run_trials  # noqa: E402

WAIT_S = 90.0       # every wait on the cluster is bounded by this
UNREACHABLE = "tcp://127.0.0.1:9"


def bounded(function, *args, **kwargs):
    """function(*args, **kwargs) in a thread, failing the test if it takes longer than WAIT_S."""
    with ThreadPoolExecutor(1) as pool:
        return pool.submit(function, *args, **kwargs).result(timeout=WAIT_S)


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as local_cluster, \
            distributed.Client(local_cluster.scheduler_address, timeout="20s") as client:
        client.wait_for_workers(2, timeout=30)
        yield local_cluster.scheduler_address


@pytest.fixture(scope="module")
def plan_folder(tmp_path_factory):
    """Two robots wandering for 10 s in their halves of a 500 mm sheet (a plan folder like compile's)."""
    folder = tmp_path_factory.mktemp("plans") / "apart.plan"
    plan_from_trajectories([(t[:51], p[:51], v[:51], w[:51]) for t, p, v, w in
                            (wander_trajectory((120, 250, 0.3), 10, (40, 40, 230, 460), seed=1),
                             wander_trajectory((380, 250, 2.5), 10, (270, 40, 460, 460), seed=2))],
                           500, 500, folder=folder)
    return folder


@pytest.fixture
def no_env_cluster(monkeypatch):
    monkeypatch.delenv("ERGOPLAN_CLUSTER", raising=False)


def test_trials_on_the_cluster_equal_the_local_ones(cluster, plan_folder, tmp_path, no_env_cluster):
    local = run_trials(plan_folder, Conditions(), range(3), tmp_path / "local", workers=1)
    seen = []
    remote = bounded(run_trials, plan_folder, Conditions(), range(3), tmp_path / "remote", workers=1,
                     progress=lambda done, total: seen.append((done, total)), cluster=cluster)
    assert remote.to_dict() == local.to_dict()
    assert seen == [(1, 3), (2, 3), (3, 3)]
    for seed in range(3):       # and the workers wrote the same as-built logs
        names = sorted(p.name for p in (tmp_path / "local" / f"trial-{seed}").iterdir())
        assert names == sorted(p.name for p in (tmp_path / "remote" / f"trial-{seed}").iterdir())
        for name in names:
            assert (tmp_path / "local" / f"trial-{seed}" / name).read_bytes() == \
                (tmp_path / "remote" / f"trial-{seed}" / name).read_bytes()


def test_ordered_map_keeps_the_order_and_follows_the_environment(cluster, monkeypatch):
    args = list(range(20))
    assert bounded(ordered_map, math.factorial, args, None, cluster=cluster) == [math.factorial(a) for a in args]
    # ERGOPLAN_CLUSTER sends the work there; a task on a worker never sees it (it would send its own
    # work to the busy cluster)
    monkeypatch.setenv("ERGOPLAN_CLUSTER", cluster)
    assert bounded(ordered_map, os.getenv, ["ERGOPLAN_CLUSTER"], 1) == [None]
    assert os.environ["ERGOPLAN_CLUSTER"] == cluster


def test_unreachable_cluster_is_a_clear_error(plan_folder, monkeypatch, no_env_cluster):
    monkeypatch.setattr(trials_module, "CONNECT_TIMEOUT_S", 2.0)
    with pytest.raises(ClusterError, match=f"cannot reach the Dask cluster at {UNREACHABLE}"):
        bounded(run_trials, plan_folder, Conditions(), range(2), cluster=UNREACHABLE)


def test_cli_trials_on_the_cluster(cli, cluster, plan_folder, tmp_path, no_env_cluster):
    local = cli("simulate", plan_folder, "-o", tmp_path / "local", "--trials", "2", "--workers", "1", "--json")
    assert local.code == 0, local.err
    remote = bounded(cli, "simulate", plan_folder, "-o", tmp_path / "remote", "--trials", "2", "--cluster",
                     cluster, "--json")
    assert remote.code == 0, remote.err
    strip = lambda doc: {k: v for k, v in doc.items() if k != "logs"}  # noqa: E731
    assert strip(remote.json()) == strip(local.json())


def test_cli_unreachable_cluster_is_one_line_and_exit_2(cli, plan_folder, tmp_path, monkeypatch):
    monkeypatch.setattr(trials_module, "CONNECT_TIMEOUT_S", 2.0)
    monkeypatch.setenv("ERGOPLAN_CLUSTER", UNREACHABLE)     # the option's environment variable
    result = bounded(cli, "simulate", plan_folder, "-o", tmp_path / "out", "--trials", "2")
    assert result.code == 2
    lines = [line for line in result.err.splitlines() if line.startswith("ergoplan:")]
    assert len(lines) == 1 and f"cannot reach the Dask cluster at {UNREACHABLE}" in lines[0], result.err
    assert "Traceback" not in result.err


@pytest.mark.slow
def test_paper_experiment_on_the_cluster_equals_the_local_run(cluster, tmp_path, no_env_cluster):
    """Each case plans in its worker (on local solver processes, though Dask workers are daemonic)
    and never on the cluster itself: the same plans (plan ids) and figures as a local run. The figures
    agree to the last bits only: Dask workers run BLAS on one thread (its Nanny's default), this
    process on all cores, and a metric's matrix product sums in another order (with BLAS on one
    thread here too they are identical)."""
    from ergoplan.sim.experiment import run_paper

    local = run_paper(tmp_path / "local", trials=1, duration_s=2.0, workers=2, keep_logs=False)
    remote = bounded(run_paper, tmp_path / "remote", trials=1, duration_s=2.0, keep_logs=False, cluster=cluster)
    assert len(remote["rows"]) == len(local["rows"]) == 4
    for r, l in zip(remote["rows"], local["rows"]):
        assert r.keys() == l.keys()
        for key in r.keys() - {"compile_s", "simulate_s"}:
            if isinstance(l[key], float):
                assert r[key] == pytest.approx(l[key], rel=1e-12, abs=1e-15, nan_ok=True), key
            else:
                assert r[key] == l[key], key
