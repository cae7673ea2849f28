"""`ergoplan verify NEW --chain`: a continuation plan checked with every plan and log it continues, on the test
scene with real `ergoplan replan` output (SMC: seconds), the union's metric against a computation of its own."""

import hashlib
import io
import shutil

import numpy as np
import pytest

from ergofw import log as fwlog
from ergoplan.plan import load_plan
from ergoplan.replan import write_continuation
from ergoplan.verify.asbuilt import read_logs
from ergoplan.verify.synthetic import SCENE_SIZE_MM, scene_plan

from test_replan import partial_logs


def brute_metric(xy, target, width_mm, height_mm, K):
    """E = sum_k Lambda_k (c_k - phi_k)^2 written out point by point and cell by cell: F_k = cos(k1 pi x / W)
    cos(k2 pi y / H) / h_k, h_k = (1/sqrt 2)^(nonzero k_i), Lambda_k = (1 + |k|^2)^-1.5, phi of the
    cell-centred grid (row 0 at y = 0) normalized to integrate to 1."""
    k = np.arange(K)
    h = np.sqrt(0.5) ** ((k[:, None] > 0).astype(int) + (k[None, :] > 0).astype(int))
    c = np.zeros((K, K))
    for x, y in xy:
        c += np.outer(np.cos(k * np.pi * x / width_mm), np.cos(k * np.pi * y / height_mm))
    c /= len(xy) * h
    ny, nx = target.shape
    phi = np.zeros((K, K))
    for i in range(ny):
        y = (i + 0.5) * height_mm / ny
        for j in range(nx):
            x = (j + 0.5) * width_mm / nx
            phi += target[i, j] * np.outer(np.cos(k * np.pi * x / width_mm), np.cos(k * np.pi * y / height_mm))
    phi /= target.sum() * h
    lam = (1.0 + k[:, None] ** 2 + k[None, :] ** 2) ** -1.5
    return float(np.sum(lam * (c - phi) ** 2))


def dimples_of(folder):
    return np.concatenate([log.dimples[:, 1:3] for log in read_logs(folder).values()])


@pytest.fixture
def chain(cli, tmp_path):
    """scene.plan (two robots) -> logs (cut at 4 s) -> rest.plan (robot 2 lost; `ergoplan replan`, SMC) -> logs-1
    (rest.plan run to its end)."""
    root = tmp_path / "scene.plan"
    scene_plan(root)
    partial_logs(root, tmp_path / "logs")
    rest = tmp_path / "rest.plan"
    made = cli("replan", root, "--as-built", tmp_path / "logs", "--robots", "1", "--method", "smc", "-o", rest)
    assert made.code == 0, made.err
    partial_logs(rest, tmp_path / "logs-1", load_plan(rest).robots, cut_s=1e6)
    return tmp_path


def figures(doc):
    return {c["name"]: c for c in doc["checks"]}


def test_the_chain_as_built_against_the_job(cli, chain):
    result = cli("verify", chain / "rest.plan", "--as-built", chain / "logs-1", "--chain", "--json")
    assert result.code in (0, 1), result.err
    doc = result.json()
    root, rest = load_plan(chain / "scene.plan"), load_plan(chain / "rest.plan")
    assert [link["plan_id"] for link in doc["chain"]] == [root.plan_id, rest.plan_id]
    assert doc["chain"][0]["logs"] == str(chain / "logs") and doc["chain"][1]["parent_plan_id"] == root.plan_id
    got = figures(doc)
    assert got["chain.links"]["status"] == "pass" and got["chain.links"]["figure"] == 0
    union = np.concatenate([dimples_of(chain / "logs"), dimples_of(chain / "logs-1")])
    root_xy = np.concatenate([r.dimples[:, 1:3] for r in root.robots])
    assert got["chain.dimples"]["figure"] == pytest.approx(len(union) / len(root_xy))
    K = root.fourier_terms
    metric = brute_metric(union, root.target, SCENE_SIZE_MM, SCENE_SIZE_MM, K)
    assert got["chain.coverage.dimple-metric"]["figure"] == pytest.approx(metric, rel=1e-9)
    reference = brute_metric(root_xy, root.target, SCENE_SIZE_MM, SCENE_SIZE_MM, K)
    assert got["chain.metric-ratio"]["figure"] == pytest.approx(metric / reference, rel=1e-9)
    assert got["chain.metric-ratio"]["passed"] == (metric / reference <= doc["thresholds"]["max_as_built_ratio"])
    for name in ("chain.safety.dimples", "chain.safety.tool-path"):
        assert got[name]["status"] == "pass" and got[name]["figure"] >= 0
    # without PLAN's own logs the last link counts as planned
    planned = figures(cli("verify", chain / "rest.plan", "--chain", "--json").json())
    rest_xy = np.concatenate([r.dimples[:, 1:3] for r in rest.robots])
    union = np.concatenate([dimples_of(chain / "logs"), rest_xy])
    assert planned["chain.dimples"]["figure"] == pytest.approx(len(union) / len(root_xy))
    assert planned["chain.coverage.dimple-metric"]["figure"] == pytest.approx(
        brute_metric(union, root.target, SCENE_SIZE_MM, SCENE_SIZE_MM, K), rel=1e-9)


def test_a_three_link_chain_counts_every_link(cli, chain):
    """rest.plan's own continuation (as `run --on-fault replan` writes it: the earlier dimples as history):
    three plans, two log folders, every dimple placed under each."""
    partial_logs(chain / "rest.plan", chain / "logs-1b", load_plan(chain / "rest.plan").robots, cut_s=3.0)
    shutil.rmtree(chain / "logs-1")
    write_continuation(chain / "rest.plan", chain / "logs-1b", chain / "last.plan", [1],
                       earlier_xy=dimples_of(chain / "logs"), method="smc")
    doc = cli("verify", chain / "last.plan", "--chain", "--json").json()
    assert [link["logs"] for link in doc["chain"]] == [str(chain / "logs"), str(chain / "logs-1b"), None]
    got = figures(doc)
    assert got["chain.links"]["passed"]
    last = load_plan(chain / "last.plan")
    union = np.concatenate([dimples_of(chain / "logs"), dimples_of(chain / "logs-1b")]
                           + [r.dimples[:, 1:3] for r in last.robots])
    assert got["chain.coverage.dimple-metric"]["figure"] == pytest.approx(
        brute_metric(union, last.target, SCENE_SIZE_MM, SCENE_SIZE_MM, last.fourier_terms), rel=1e-9)


def test_replan_by_hand_of_a_continuation_takes_the_whole_chain_as_the_supervisor_does(cli, chain):
    """`ergoplan replan rest.plan` (itself a continuation): the dimples placed under scene.plan are history and
    robot 2, left out there, stands where its log ends: the same plan, to the byte, as write_continuation
    given both by hand (what `run --on-fault replan` gives it from its run folder)."""
    partial_logs(chain / "rest.plan", chain / "logs-1b", load_plan(chain / "rest.plan").robots, cut_s=3.0)
    made = cli("replan", chain / "rest.plan", "--as-built", chain / "logs-1b", "--method", "smc",
               "-o", chain / "by-hand.plan", "--json")
    assert made.code == 0, made.err
    robot_2 = read_logs(chain / "logs")[2]
    write_continuation(chain / "rest.plan", chain / "logs-1b", chain / "given.plan", None,
                       earlier_xy=dimples_of(chain / "logs"), method="smc", standing_poses=[robot_2.poses[-1, 1:4]])
    for name in sorted(p.name for p in (chain / "given.plan").iterdir()):
        assert (chain / "by-hand.plan" / name).read_bytes() == (chain / "given.plan" / name).read_bytes(), name
    history_only = cli("replan", chain / "rest.plan", "--as-built", chain / "logs-1b", "--method", "smc",
                       "--lifted", "-o", chain / "lifted.plan")
    assert history_only.code == 0, history_only.err
    differs = [p.name for p in (chain / "given.plan").iterdir()
               if (chain / "lifted.plan" / p.name).read_bytes() != p.read_bytes()]
    assert differs, "robot 2 standing made no difference: the test would not see it missing"


def test_a_dimple_placed_in_the_keep_out_under_an_earlier_link_fails_the_chain(cli, tmp_path):
    """The root's log holds one dimple in the middle of the keep-out ([138, 172]^2: 12 mm from its edge);
    the continuation's own plan is safe, the chain is not, and says where."""
    root = tmp_path / "scene.plan"
    scene_plan(root)
    logs = tmp_path / "logs"
    partial_logs(root, logs)
    path = logs / "robot-2.log"
    log = fwlog.decode_log(path.read_bytes())
    buf = io.BytesIO()
    writer = fwlog.LogWriter(buf, 2, hashlib.sha256((root / "robot-2.bin").read_bytes()).digest())
    for p in log.poses:
        writer.pose(p[0], p[1], p[2], p[3], p[4])
    writer.dimple(int(log.poses[-1][0]), 150.0, 150.0)
    writer.flush()
    path.write_bytes(buf.getvalue())
    assert cli("replan", root, "--as-built", logs, "--robots", "1", "--method", "smc", "-o", tmp_path / "rest.plan").code == 0
    result = cli("verify", tmp_path / "rest.plan", "--chain", "--json")
    assert result.code == 1
    got = figures(result.json())
    assert got["safety.dimples"]["passed"]
    bad = got["chain.safety.dimples"]
    assert not bad["passed"] and bad["figure"] == pytest.approx(-12.0, abs=1e-6)
    assert bad["where"]["robots"] == [2] and load_plan(root).plan_id in bad["where"]["note"]


def test_a_missing_or_mismatched_link_is_one_line_exit_2(cli, chain, tmp_path):
    def refused(*args):
        result = cli("verify", *args)
        assert result.code == 2 and result.err.count("\n") == 1 and "Traceback" not in result.err, result.err
        return result.err

    assert "not a continuation plan" in refused(chain / "scene.plan", "--chain")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (chain / "scene.plan").rename(elsewhere / "scene.plan")
    assert "is not beside it; name its folder with --link" in refused(chain / "rest.plan", "--chain")
    named = cli("verify", chain / "rest.plan", "--link", elsewhere / "scene.plan", "--json")
    assert named.code in (0, 1) and figures(named.json())["chain.links"]["passed"]
    other = tmp_path / "other.plan"
    scene_plan(other, step_ms=200)
    assert "not a plan or log folder of this chain" in refused(chain / "rest.plan", "--link", elsewhere / "scene.plan",
                                                               "--link", other)
    (elsewhere / "kept").mkdir()
    (chain / "logs").rename(elsewhere / "kept" / "logs")  # beside neither plan (beside the parent it would be found)
    err = refused(chain / "rest.plan", "--link", elsewhere / "scene.plan")
    assert "the logs it continues from (robot-1.log, robot-2.log) are not beside it" in err
    log = elsewhere / "kept" / "logs" / "robot-1.log"
    log.write_bytes(log.read_bytes()[:-1])
    err = refused(chain / "rest.plan", "--link", elsewhere / "scene.plan", "--link", elsewhere / "kept" / "logs")
    assert f"{log}: not the log" in err and "changed since the replan" in err


def test_a_continuation_is_verified_as_a_chain_by_default_and_alone_with_no_chain(cli, chain, tmp_path):
    """Without a flag, verify of a continuation checks its chain (what a shop verifies is the workpiece);
    --no-chain checks the plan alone; moved away from its parent, the default is a one-line error (exit 2)
    naming the missing plan, and --no-chain still verifies it."""
    by_default = figures(cli("verify", chain / "rest.plan", "--json").json())
    assert "chain.coverage.dimple-metric" in by_default
    alone = cli("verify", chain / "rest.plan", "--no-chain", "--json")
    assert alone.code in (0, 1) and not any(name.startswith("chain.") for name in figures(alone.json()))
    root = figures(cli("verify", chain / "scene.plan", "--json").json())
    assert not any(name.startswith("chain.") for name in root)          # not a continuation: no chain
    moved = tmp_path / "elsewhere" / "rest.plan"
    moved.parent.mkdir()
    shutil.copytree(chain / "rest.plan", moved)
    lost = cli("verify", moved)
    assert lost.code == 2 and "the plan it continues" in lost.err and "--link" in lost.err
    assert len(lost.err.strip().splitlines()) == 1
    assert cli("verify", moved, "--no-chain").code in (0, 1)
