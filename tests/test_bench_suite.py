"""The suite's target table and merge: each verdict against the figures written out by hand, and a
later run's row replacing an earlier one's."""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import suite  # noqa: E402


def row(job, method, K, K2, K64, tv):
    return {"job": job, "method": method, "metric_K": K, "metric_2K": K2, "metric_64": K64, "tv": tv,
            "wall_s": 1.0, "dimples": 10, "least_spacing_mm": 1.0, "outside": 0, "min_separation_mm": None,
            "duration_s": 60.0}


ROWS = [row("j", "ergodic-full", 1e-4, 2e-4, 3e-4, 0.10), row("j", "smc-full", 3.5e-4, 4e-4, 5e-4, 0.20),
        row("j", "iid", 5e-4, 1.5e-4, 6e-4, 0.05), row("j", "stipple", 2e-4, 2e-4, 2.5e-4, 0.06)]
GATED = [row("j", "ergodic-full+gate", 2e-5, 1e-4, 2.6e-4, 0.07), row("j", "smc-full+gate", 4e-5, 9e-5, 4e-4, 0.08)]


def test_targets_read_each_rule_off_the_figures():
    cells = [c.strip() for c in suite.targets(ROWS, "j").strip("|").split("|")][1:]
    assert cells[0].startswith("yes (3.50x)")            # SMC 3.5x above ergodic at K
    assert cells[1].startswith("no")                      # ergodic 2e-4 at 2K, i.i.d. 1.5e-4
    assert cells[2] == cells[3] == "—"                    # no gated runs
    assert cells[4] == "no (0.060 vs iid 0.050)"          # i.i.d. has the lower TV
    assert cells[5] == "yes (2.50e-04 vs ergodic-full 3.00e-04)"


def test_gated_targets_compare_the_gated_plans():
    cells = [c.strip() for c in suite.targets(ROWS + GATED, "j").strip("|").split("|")][1:]
    assert cells[0].startswith("yes (3.50x)")            # as planned, unchanged
    assert cells[2].startswith("no (2.00x)")              # gated SMC 4e-5 over gated ergodic 2e-5
    assert cells[3] == "yes (1.00e-04 vs 1.50e-04)"      # gated ergodic below i.i.d. at 2K
    assert cells[5] == "yes (2.50e-04 vs ergodic-full+gate 2.60e-04)"   # the gated plans count as others


def test_merge_keeps_the_later_run_of_a_job_and_method(tmp_path):
    job = {"name": "j", "kind": "text", "width_mm": 100, "height_mm": 100, "robots": 1, "duration_s": 60.0,
           "K": 8, "keepouts": 0, "path": "j.yaml"}
    args = {"seed": 7, "jobs": 1, "only": "", "max_duration": 0.0, "methods": "", "out": str(tmp_path)}
    first, second = tmp_path / "a.json", tmp_path / "b.json"
    first.write_text(json.dumps({"args": args, "jobs": [job], "rows": ROWS}))
    newer = row("j", "stipple", 1e-4, 1e-4, 1e-4, 0.01)
    second.write_text(json.dumps({"args": args, "jobs": [job], "rows": [newer]}))
    namespace = argparse.Namespace(out=str(tmp_path / "out"), merge="")
    assert suite.merge([first, second], tmp_path / "out", namespace) == 0
    merged = json.loads((tmp_path / "out" / "suite.json").read_text())["rows"]
    assert [r["method"] for r in merged] == ["ergodic-full", "smc-full", "iid", "stipple"]
    assert merged[-1]["metric_64"] == 1e-4
    assert "| j | yes (3.50x) | no" in (tmp_path / "out" / "suite.md").read_text()
