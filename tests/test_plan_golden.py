"""Plans stay byte-identical through refactors: the shipped jobs, compiled for a few seconds with each
planner, against the digests recorded in tests/data/plan_digests.json (see tests/golden.py)."""

import json

import pytest

from golden import CASES, DIGESTS, case_name, compile_digests

RECORDED = json.loads(DIGESTS.read_text())


def test_every_case_has_recorded_digests():
    assert sorted(RECORDED) == sorted(case_name(j, m) for j, m, _ in CASES)


@pytest.mark.parametrize("job,method,duration_s", CASES, ids=[case_name(j, m) for j, m, _ in CASES])
def test_shipped_job_compiles_to_the_recorded_bytes(job, method, duration_s, tmp_path, cli):
    digests = compile_digests(job, method, duration_s, tmp_path, cli)
    recorded = RECORDED[case_name(job, method)]
    assert digests.keys() == recorded.keys()
    changed = sorted(name for name in digests if digests[name] != recorded[name])
    assert not changed, f"{case_name(job, method)}: {changed} differ from the recorded plan"
