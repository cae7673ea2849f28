"""The manifest type: one reader and one writer of manifest.json, mirroring its schema, that give back the
bytes they read (a compiled plan's, a continuation's with its added fields)."""

import json

import pytest

from ergoplan.errors import InputError
from ergoplan.files import schema_text
from ergoplan.manifest import (_ORDER, _REQUIRED, PLAN_ID_EXCLUDED, Manifest, RobotModelEntry, parse_manifest,
                               read_manifest)
from ergoplan.plan import load_plan
from ergoplan.verify.synthetic import scene_plan

SCHEMA = json.loads(schema_text("plan-manifest.schema.json"))


def test_the_type_has_every_field_of_the_schema_and_requires_what_it_requires():
    assert set(SCHEMA["properties"]) == set(_ORDER) | set(PLAN_ID_EXCLUDED)
    # acceptance and metrics: required of a written plan, optional for the partial manifests of tests
    assert set(SCHEMA["required"]) - set(PLAN_ID_EXCLUDED) - {"acceptance", "metrics"} == set(_REQUIRED)
    model = SCHEMA["properties"]["robot_model"]["properties"]
    assert list(model) == list(RobotModelEntry.__dataclass_fields__)


def test_reading_and_writing_a_manifest_gives_back_its_bytes(tmp_path):
    written = scene_plan(tmp_path / "p")
    text = (tmp_path / "p" / "manifest.json").read_text()
    again = read_manifest(tmp_path / "p")
    assert again == written and again.to_json_text() == text
    assert again.width_mm == 300.0 and again.fourier_terms == 8 and again.robot_ids == [1, 2]
    assert again.planned_dimples == sum(json.loads(text)["robots"][i]["dimples"] for i in range(2))
    assert load_plan(tmp_path / "p").manifest == written


def test_a_continuation_manifest_round_trips_with_its_added_fields(tmp_path):
    base = scene_plan(tmp_path / "p")
    content = base.with_fields(parent_plan_id="0123456789abcdef", continues_logs=[{"robot": 1}],
                               continuation={"robots": [1]}, method="smc")
    document = content.to_json_dict()
    keys = list(document)
    assert keys[keys.index("solver") + 1:] == ["parent_plan_id", "continues_logs", "continuation", "robots", "target"]
    assert document["method"] == "smc" and content.extra["continuation"] == {"robots": [1]}
    text = content.to_json_text()
    assert parse_manifest(text, "m").to_json_text() == text


def test_a_manifest_without_a_field_readers_need_is_one_clear_error(tmp_path):
    document = scene_plan(tmp_path / "p").to_json_dict()
    del document["robot_model"]["wheel_base_mm"]
    with pytest.raises(InputError, match="robot_model.wheel_base_mm missing"):
        Manifest.from_json_dict(document)
    document["format_version"] = 99
    with pytest.raises(InputError, match="format_version 99 is not known"):
        parse_manifest(json.dumps(document), "x/manifest.json")
