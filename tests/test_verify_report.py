"""`verify --report DIR`: the pictures and report.html are written and show what they should."""

import re

import pytest

from ergoplan.verify import run_checks, write_report
from ergoplan.verify.synthetic import scene_plan

PNGS = {"density.png", "paths.png", "safety.png", "metric.png", "heterogeneity.png", "coverage.png"}


@pytest.fixture(scope="module")
def failing_report(tmp_path_factory):
    """The scene with an impossible metric threshold, reported through the real command (drawn once:
    matplotlib takes a few seconds)."""
    from clirunner import run_cli

    root = tmp_path_factory.mktemp("report")
    scene_plan(root / "p", acceptance={"max_ergodic_metric": 1e-6})
    result = run_cli("verify", root / "p", "--report", root / "out")
    return root, result


def test_cli_report_writes_every_picture_and_an_html_that_shows_them(failing_report):
    root, result = failing_report
    assert result.code == 1
    assert "report:" in result.err
    written = {p.name for p in (root / "out").glob("*.png")}
    assert written == PNGS
    for name in PNGS:
        assert (root / "out" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (root / "out" / "report.html").read_text()
    assert set(re.findall(r"src='([^']+)'", text)) == PNGS
    assert "FAILED: coverage.dimple-metric" in text
    for check in run_checks(root / "p").checks:
        assert check.name in text


def test_a_report_without_pictures_still_has_the_table(tmp_path, failing_report):
    root, _ = failing_report
    (root / "p" / "target-density.npy").write_bytes(b"")   # no target: integrity fails, nothing to draw
    report = run_checks(root / "p")
    out = write_report(report, tmp_path / "r")
    assert not list((tmp_path / "r").glob("*.png"))
    assert "integrity.target" in out.read_text() and "FAILED" in out.read_text()
