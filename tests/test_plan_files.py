"""Plan folder: the binary and the CSV hold the same records, the reader inverts the writer, writes are atomic."""

import json
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import box

from ergofw import planfile
from ergoplan.errors import InputError
from ergoplan.plan import RobotPlan, decode_binary, decode_csv, load_plan
from ergoplan.plan_writer import build_plan_files, make_records, write_plan_folder
from ergoplan.verify.synthetic import manifest_base


def synthetic_robot(robot_id, n=60, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.2
    pose = np.column_stack([100 + np.cumsum(rng.normal(0, 1, n)), 100 + np.cumsum(rng.normal(0, 1, n)),
                            rng.uniform(-4, 4, n)])
    records = make_records(t, pose, rng.uniform(-75, 75, n), rng.uniform(-5, 5, n), rng.random(n) > 0.3)
    dimples = np.column_stack([np.round(t[::3] * 1000), pose[::3, 0], pose[::3, 1]])
    return RobotPlan(robot_id, records, dimples)


def files_for(robots):
    region = box(10, 10, 290, 290).difference(box(140, 140, 160, 160))
    base = manifest_base(300, 300, region, K=4, step_ms=200)
    return build_plan_files(base, robots, np.ones((10, 10)), 200, region)


def test_binary_and_csv_decode_to_the_same_records():
    robot = synthetic_robot(3)
    _, files = files_for([robot])
    robot_id, step_ms, rings, from_bin = decode_binary(files["robot-3.bin"])
    from_csv = decode_csv(files["robot-3.csv"])
    assert robot_id == 3 and step_ms == 200
    assert from_bin.tobytes() == from_csv.tobytes() == robot.records.tobytes()
    assert [kind for kind, _ in rings] == [0, 1]
    # the firmware's own streaming reader agrees record by record
    import io
    reader = planfile.PlanReader(io.BytesIO(files["robot-3.bin"]))
    for i, rec in enumerate(reader):
        assert rec[0] == from_bin["t_ms"][i]
        assert np.float32(rec[1]) == from_bin["x_mm"][i] and rec[6] == from_bin["flags"][i]


def test_headings_are_wrapped_and_times_are_integer_ms():
    robot = synthetic_robot(1)
    assert np.all(np.abs(robot.records["heading_rad"]) <= np.pi + 1e-6)
    assert robot.records["t_ms"][1] == 200


def test_manifest_lists_sizes_hashes_and_a_content_plan_id(tmp_path):
    robots = [synthetic_robot(1), synthetic_robot(2, seed=1)]
    manifest, files = files_for(robots)
    again, files_again = files_for(robots)
    assert files == files_again and manifest["plan_id"] == again["plan_id"]
    changed, _ = files_for([synthetic_robot(1), synthetic_robot(2, seed=2)])
    assert changed["plan_id"] != manifest["plan_id"]
    import hashlib
    for entry in manifest["robots"]:
        for kind, f in entry["files"].items():
            assert f["bytes"] == len(files[f["name"]])
            assert f["sha256"] == hashlib.sha256(files[f["name"]]).hexdigest()
    folder = tmp_path / "t.plan"
    write_plan_folder(folder, files, {"wall_s": 1}, overwrite=False)
    plan = load_plan(folder)
    assert [r.robot_id for r in plan.robots] == [1, 2]
    assert plan.robots[1].records.tobytes() == robots[1].records.tobytes()
    np.testing.assert_allclose(plan.robots[0].dimples[:, 1:], robots[0].dimples[:, 1:], atol=5e-4)


def test_existing_folder_needs_overwrite(tmp_path):
    _, files = files_for([synthetic_robot(1)])
    folder = tmp_path / "t.plan"
    write_plan_folder(folder, files, {}, overwrite=False)
    with pytest.raises(InputError, match="already exists"):
        write_plan_folder(folder, files, {}, overwrite=False)
    write_plan_folder(folder, files, {}, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.plan"]


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch):
    _, files = files_for([synthetic_robot(1)])
    calls = {"n": 0}
    real = Path.write_bytes

    def flaky(self, data):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", flaky)
    with pytest.raises(KeyboardInterrupt):
        write_plan_folder(tmp_path / "t.plan", files, {}, overwrite=False)
    assert list(tmp_path.iterdir()) == []


def test_not_a_plan_folder_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="no manifest.json"):
        load_plan(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(InputError, match="not an ergoplan plan manifest"):
        load_plan(tmp_path)


def test_every_binary_carries_the_manifests_robot_model_and_load_plan_checks_it(tmp_path):
    manifest, files = files_for([synthetic_robot(1), synthetic_robot(2, seed=1)])
    want = np.array([75, 29.6, 75, 200, 0, 0, 3.9], np.float32)
    for name in ("robot-1.bin", "robot-2.bin"):
        assert np.array_equal(np.frombuffer(files[name], "<f4", 7, 36), want)  # header bytes 36..63
        assert planfile.decode_header(files[name]).version == 2
    folder = tmp_path / "p.plan"
    write_plan_folder(folder, files, {}, overwrite=False)
    assert len(load_plan(folder).robots) == 2
    doc = json.loads((folder / "manifest.json").read_text())
    doc["robot_model"]["wheel_base_mm"] = 60.0  # the manifest edited, the binaries not
    (folder / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(InputError) as err:
        load_plan(folder)
    assert ("robot-1.bin: its robot model is not the manifest's (wheel_base_mm: binary 29.6, manifest 60)"
            in str(err.value))
