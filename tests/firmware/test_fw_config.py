import json

import pytest

from ergofw import config


def test_defaults_and_overrides(tmp_path):
    p = tmp_path / "config.json"
    p.write_text(json.dumps({"robot_id": 3, "bandwidth_rad_s": 3, "bump_pins": [9, 10]}))
    cfg = config.load(str(p))
    assert cfg.robot_id == 3 and cfg.bandwidth_rad_s == 3.0 and isinstance(cfg.bandwidth_rad_s, float)
    assert cfg.bump_pins == [9, 10] and cfg.damping == config.DEFAULTS["damping"]
    assert config.load(str(tmp_path / "missing.json")).robot_id == 1


def test_every_problem_reported_at_once():
    with pytest.raises(config.ConfigError) as e:
        config.Config({"robot_idd": 3, "damping": "high", "bump_pins": [1]})
    msg = str(e.value)
    assert "robot_idd" in msg and "'damping'" in msg and "'high'" in msg and "bump_pins" in msg
