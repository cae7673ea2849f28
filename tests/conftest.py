"""Shared fixtures: a CLI runner that calls the real entry point."""

import pytest

from clirunner import run_cli


@pytest.fixture
def cli():
    return run_cli
