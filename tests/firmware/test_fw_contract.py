"""The robot contract: model fields, the tolerance of the comparison, the config hash."""
import struct
import zlib

from ergofw import config, contract

JOBS_ROBOT = (75.0, 29.6, 75.0, 200.0, 0.0, 0.0, 3.9)


def f32(values):
    return struct.unpack("<%df" % len(values), struct.pack("<%df" % len(values), *values))


def test_model_from_config_follows_the_field_order():
    cfg = config.Config({"body_diameter_mm": 80, "wheel_base_mm": 31.5, "max_wheel_mm_s": 70,
                         "max_accel_mm_s2": 150, "tool_offset_mm": [2.5, -1.0], "dimple_rate_hz": 4.5})
    assert contract.from_config(cfg) == (80.0, 31.5, 70.0, 150.0, 2.5, -1.0, 4.5)
    assert [f[0] for f in contract.MODEL_FIELDS] == ["body_diameter_mm", "wheel_base_mm", "max_wheel_mm_s",
                                                     "max_accel_mm_s2", "tool_offset_x_mm", "tool_offset_y_mm",
                                                     "dimple_rate_hz"]


def test_defaults_are_the_jobs_robot():
    assert contract.from_config(config.Config()) == JOBS_ROBOT


def test_float32_storage_matches_and_a_real_difference_is_named_with_both_values():
    assert f32(JOBS_ROBOT) != JOBS_ROBOT  # 29.6 and 3.9 are not float32 numbers
    assert contract.mismatch(f32(JOBS_ROBOT), JOBS_ROBOT) is None
    robot = (75.0, 60.0, 100.0, 200.0, 0.0, 0.0, 3.9)
    msg = contract.mismatch(f32(JOBS_ROBOT), robot)
    assert msg == "wheel_base_mm: plan 29.6, robot 60; max_wheel_mm_s: plan 75, robot 100"
    # one quantum (0.001) apart is a mismatch; a float32 ulp (~2e-6 at 29.6) is not
    assert contract.mismatch((75.0, 29.601, 75.0, 200.0, 0.0, 0.0, 3.9), JOBS_ROBOT).startswith("wheel_base_mm")
    assert contract.mismatch((75.0, 29.6 + 4e-6, 75.0, 200.0, 0.0, 0.0, 3.9), JOBS_ROBOT) is None


def test_config_hash_is_the_crc_of_the_quantized_model():
    q = [75000, 29600, 75000, 200000, 0, 0, 3900]
    assert contract.quantized(f32(JOBS_ROBOT)) == tuple(q)
    want = zlib.crc32(struct.pack("<7i", *q))
    assert contract.model_hash(JOBS_ROBOT) == contract.model_hash(f32(JOBS_ROBOT)) == want
    assert contract.config_hash(config.Config()) == want
    assert contract.config_hash(config.Config({"wheel_base_mm": 60.0})) != want
