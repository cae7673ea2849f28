"""Files people type and flags they give: NaN and infinity, YAML bombs, YAML 1.2 numbers, huge files."""

import json
import math
import time

import pytest
import yaml

from ergoplan import safeyaml
from ergoplan.errors import InputError
from ergoplan.link.fleet import load_robots_file
from ergoplan.sim.conditions import load_conditions

from test_job import BASE


def _job(tmp_path, text, name="j.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _base_text(**dimpling):
    data = json.loads(json.dumps(BASE))
    data["dimpling"].update(dimpling)
    return yaml.safe_dump(data, sort_keys=False)


@pytest.mark.parametrize("spelling", [".nan", ".NaN", ".inf", "-.inf", "+.Inf"])
@pytest.mark.parametrize("field", ["rate_hz", "duration_s"])
def test_nan_and_infinity_in_a_job_name_the_field(tmp_path, cli, field, spelling):
    text = _base_text().replace(f"{field}: {BASE['dimpling'][field]}", f"{field}: {spelling}")
    assert spelling in text
    result = cli("check", _job(tmp_path, text))
    assert result.code == 2
    assert f"dimpling.{field}: expected a finite number" in result.err
    assert "Traceback" not in result.err and result.err.count("\n") >= 1


def test_nan_in_a_list_is_located_by_line(tmp_path, cli):
    text = _base_text().replace("  - - 60\n", "  - - .nan\n", 1)
    assert ".nan" in text
    result = cli("check", _job(tmp_path, text))
    line = next(i + 1 for i, row in enumerate(text.splitlines()) if ".nan" in row)
    assert result.code == 2 and f"j.yaml:{line}:" in result.err and "robots.start[0][0]" in result.err


def test_yaml_1_2_numbers():
    got = safeyaml.load("a: 1e6\nb: 1.0e12\nc: 3\nd: .5\ne: -2.5E-3\nf: 1.\ng: 0x10\nh: '1e6'\ni: 12e\n")
    assert got == {"a": 1e6, "b": 1e12, "c": 3, "d": 0.5, "e": -2.5e-3, "f": 1.0, "g": 16, "h": "1e6", "i": "12e"}
    assert isinstance(got["a"], float) and isinstance(got["c"], int)
    assert math.isnan(safeyaml.load("x: .nan")["x"]) and safeyaml.load("x: -.inf")["x"] == -math.inf


def test_an_exponent_duration_is_a_number_in_a_job(tmp_path, cli):
    result = cli("check", _job(tmp_path, _base_text(duration_s="1.0e12").replace("'1.0e12'", "1.0e12")))
    assert result.code == 2
    assert "dimpling.duration_s: 1000000000000.0 is greater than the maximum" in result.err
    result = cli("check", _job(tmp_path, _base_text().replace("duration_s: 10", "duration_s: 1e1")), "--json")
    assert result.code == 0, result.err
    assert result.json()["duration_s"] == 10


def test_a_billion_laughs_is_refused_at_once(tmp_path, cli):
    rows = ['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for prev, name in zip("abcdefgh", "bcdefghi"):
        rows.append(f"{name}: &{name} [{', '.join(['*' + prev] * 9)}]")
    started = time.monotonic()
    result = cli("check", _job(tmp_path, "\n".join(rows) + "\n"))
    assert time.monotonic() - started < 5
    assert result.code == 2 and "YAML aliases (*a) are not allowed" in result.err and "j.yaml:2:" in result.err


def test_an_oversized_job_file_is_refused(tmp_path, cli):
    text = _base_text() + "#" * (safeyaml.MAX_BYTES + 1) + "\n"
    result = cli("check", _job(tmp_path, text))
    assert result.code == 2 and "more than the 1048576 bytes" in result.err


@pytest.mark.parametrize("suffix, text", [(".yaml", "noise_mm: .nan\n"), (".json", '{"noise_mm": NaN}'),
                                          (".json", '{"firmware": {"fix_gain": Infinity}}')])
def test_nan_in_a_conditions_file(tmp_path, suffix, text):
    path = tmp_path / ("c" + suffix)
    path.write_text(text)
    with pytest.raises(InputError, match="expected a finite number"):
        load_conditions(path)


@pytest.mark.parametrize("load, aliased", [(load_conditions, "a: &x 1\nnoise_mm: *x\n"),
                                           (load_robots_file, "1: &p socket://127.0.0.1:3331\n2: *p\n")])
def test_conditions_and_fleet_files_with_aliases_or_too_large(tmp_path, load, aliased):
    path = tmp_path / "file.yaml"
    path.write_text(aliased)
    with pytest.raises(InputError, match="aliases"):
        load(path)
    path.write_text("#" * (safeyaml.MAX_BYTES + 1))
    with pytest.raises(InputError, match="bytes"):
        load(path)


@pytest.mark.parametrize("args", [("compile", "JOB", "--duration", "nan"), ("compile", "JOB", "--duration=inf"),
                                  ("stop", "--robot", "1=socket://127.0.0.1:9", "--timeout", "-inf")])
def test_nonfinite_flags_exit_2(tmp_path, cli, args):
    job = _job(tmp_path, _base_text())
    result = cli(*[str(job) if a == "JOB" else a for a in args])
    assert result.code == 2 and "expected a finite number" in result.err
    assert not list(tmp_path.glob("*.plan*"))


def test_nonfinite_paths_finds_keys_and_nested_values():
    data = {"a": [1.0, float("nan"), {"b": float("inf")}], float("-inf"): 2, "c": 3}
    found = safeyaml.nonfinite_paths(data)
    assert ("a", 1) in found and ("a", 2, "b") in found and len(found) == 3
