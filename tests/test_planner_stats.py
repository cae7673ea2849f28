"""The solver statistics record: counts add up field by field, and the manifest gets every count (and
nothing else), in the shape the plan-manifest schema allows."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jsonschema

from ergoplan.planners.stats import COUNTS, SolverStats

SCHEMA = json.loads((Path(__file__).resolve().parent.parent / "schemas" / "plan-manifest.schema.json").read_text())


def test_records_add_field_by_field():
    a = SolverStats(solves=3, iterations=20, retries=1, fallbacks_stop=1, wall_s=0.5, notes=("a",))
    b = SolverStats(solves=2, failures=1, iterations=9, separation_repairs=2, wall_s=0.25, notes=("b",))
    total = a + b
    for field in dataclasses.fields(SolverStats):
        assert getattr(total, field.name) == getattr(a, field.name) + getattr(b, field.name)
    assert total.mean_iterations == 29 / 5


def test_the_manifest_entry_is_every_count_and_fits_the_schema():
    stats = SolverStats(solves=7, failures=1, wall_s=12.5, iterations=40, fallbacks_shift=1, notes=("n",))
    entry = stats.manifest_entry()
    assert set(entry) == set(COUNTS) == {f.name for f in dataclasses.fields(SolverStats)} - {"wall_s", "notes"}
    assert entry["solves"] == 7 and entry["iterations"] == 40 and entry["fallbacks_shift"] == 1
    jsonschema.validate(entry, SCHEMA["properties"]["solver"])
    assert set(SCHEMA["properties"]["solver"]["properties"]) == set(COUNTS)
