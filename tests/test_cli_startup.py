"""The CLI starts light: help pages load no heavy module; --version; the shared options' defaults."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ergofw import protocol

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

import cli_startup as bench_cli_startup  # noqa: E402
from cli_startup import HEAVY, PROBE  # noqa: E402


def _loaded(*args: str) -> tuple[str, list[str]]:
    """`ergoplan ARGS` in a fresh interpreter: its stdout and the heavy modules it left in sys.modules."""
    done = subprocess.run([sys.executable, "-c", PROBE.format(heavy=HEAVY), *args], cwd=REPO,
                          capture_output=True, text=True, check=True)
    out, _, heavy = done.stdout.rpartition("HEAVY ")
    return out, json.loads(heavy)


@pytest.mark.parametrize("args", [("--help",), ("compile", "--help"), ("run", "--help"), ("hub", "--help"),
                                  ("density", "--help"), ("verify", "--help"), ("--version",)])
def test_help_loads_no_heavy_module(args):
    out, heavy = _loaded(*args)
    assert "ergoplan" in out
    assert heavy == []


def test_plain_help_imports_no_rich_and_a_terminal_gets_the_rich_page():
    """Piped, `ergoplan --help` is click's plain text and leaves rich unimported; on a terminal (a
    pseudo-terminal here) it is typer's rich page, boxes and all, with the same commands."""
    probe = PROBE.replace("{heavy!r}", "('rich', 'typer.rich_utils')")
    plain = subprocess.run([sys.executable, "-c", probe, "--help"], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout
    text, _, loaded = plain.rpartition("HEAVY ")
    assert json.loads(loaded) == []
    assert "Commands:" in text and "compile" in text and "\u256d" not in text
    page = bench_cli_startup.run_in_terminal([sys.executable, "-m", "ergoplan.cli.main", "--help"], REPO,
                                             {**os.environ, "COLUMNS": "100"}).decode()
    assert "\u256d" in page and "Commands" in page and "compile" in page and "Commands:" not in page


def test_the_probe_sees_a_heavy_import():
    """The probe itself: a command that does run (check) loads the job code, and the probe reports it."""
    _, heavy = _loaded("check", str(REPO / "jobs" / "club.yaml"), "--json")
    assert "ergoplan.job" in heavy and "shapely" in heavy


def test_version_names_ergoplan_casadi_firmware_protocol_and_plan_format(cli):
    from importlib.metadata import version

    from ergoplan import __version__
    result = cli("--version")
    firmware = ".".join(str(n) for n in protocol.FIRMWARE_VERSION)
    assert result.code == 0
    assert result.out.strip() == (f"ergoplan {__version__} (CasADi {version('casadi')}, firmware {firmware}, "
                                  f"protocol {protocol.PROTOCOL_VERSION}, plan format {protocol.PLAN_FORMAT_VERSION})")


def test_the_cli_defaults_are_the_library_constants():
    """Defaults the light CLI modules cannot import from their heavy homes equal them."""
    from ergofw import config as fw_config
    from ergoplan.cli import hub as cli_hub
    from ergoplan.cli import options
    from ergoplan.hub.markers import DEFAULT_DICTIONARY
    from ergoplan.link.client import DEFAULT_RETRIES, DEFAULT_TIMEOUT_S
    from ergoplan.link.fleet import MAX_FIX_AGE_MS, MIN_BATTERY_MV
    from ergoplan.planners.pool import CLUSTER_ENV
    assert options.MAX_FIX_AGE_MS == MAX_FIX_AGE_MS == fw_config.DEFAULTS["loc_timeout_ms"]
    assert options.DEFAULT_TIMEOUT_S == DEFAULT_TIMEOUT_S and options.DEFAULT_RETRIES == DEFAULT_RETRIES
    assert round(options.MIN_BATTERY_V * 1000) == MIN_BATTERY_MV
    assert options.CLUSTER_ENV == CLUSTER_ENV
    assert cli_hub.DEFAULT_DICTIONARY == DEFAULT_DICTIONARY


def test_link_options_reach_the_command(tmp_path, cli):
    """--robot, --timeout and --retries arrive through the shared group: a bad value is one line, exit 2."""
    bad = cli("stop", "--robot", "1=socket://127.0.0.1:9", "--timeout", "0")
    assert bad.code == 2 and bad.err.strip() == "ergoplan: --timeout must be positive, got 0"
    bad = cli("status", "--robot", "1=socket://127.0.0.1:9", "--retries", "-1")
    assert bad.code == 2 and bad.err.strip() == "ergoplan: --retries must be 0 or more, got -1"
    help_text = cli("pause", "--help").out
    for flag in ("--robot", "--robots", "--key-file", "--timeout", "--retries", "--baud", "--json", "--quiet"):
        assert flag in help_text
