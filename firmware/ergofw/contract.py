"""The robot contract: what a plan assumes of the robot that runs it, in one place for host and robot.

A plan (format 2) carries the robot model it was planned for as MODEL_FIELDS, in this order, each a
float32 in the plan header. The robot's own values are the same names in its config (`ergofw.config`;
tool_offset_mm is a [forward, left] list there and two fields here). A plan is armed only if every
field matches; `mismatch` says which does not.

Tolerance: values are compared after rounding to MODEL_QUANTUM of their unit (1 um, 1 um/s, 1 um/s^2,
1 mHz), so float32 storage (29.6 is stored as 29.6000004) and a float32 JSON parse on the robot
never cause a refusal, while any difference a person would write (29.6 against 29.61) does.

`model_hash` is the CRC-32 of the quantized values (int32, little-endian, in field order): the
robot reports `config_hash(cfg)` in HELLO_REPLY and the host compares it with the hash of the plan's
model, before START, without knowing the robot's values.
"""
import struct

from ergofw import planfile

# (field name, config key, index in a list setting or -1)
MODEL_FIELDS = (
    ("body_diameter_mm", "body_diameter_mm", -1),
    ("wheel_base_mm", "wheel_base_mm", -1),
    ("max_wheel_mm_s", "max_wheel_mm_s", -1),
    ("max_accel_mm_s2", "max_accel_mm_s2", -1),
    ("tool_offset_x_mm", "tool_offset_mm", 0),
    ("tool_offset_y_mm", "tool_offset_mm", 1),
    ("dimple_rate_hz", "dimple_rate_hz", -1),
)
MODEL_COUNT = planfile.MODEL_COUNT
MODEL_QUANTUM = 0.001
HASH_FMT = "<7i"


def from_config(cfg):
    """The robot's model as a tuple in MODEL_FIELDS order, from its config."""
    out = []
    for _name, key, index in MODEL_FIELDS:
        value = getattr(cfg, key)
        out.append(float(value[index] if index >= 0 else value))
    return tuple(out)


def quantized(model):
    """The model's values as integer multiples of MODEL_QUANTUM."""
    return tuple(int(round(float(v) / MODEL_QUANTUM)) for v in model)


def model_hash(model):
    """CRC-32 (unsigned) of the quantized model: equal hashes mean a matching model."""
    return planfile.crc32(struct.pack(HASH_FMT, *quantized(model)))


def config_hash(cfg):
    """model_hash of the robot's own model (what HELLO_REPLY reports)."""
    return model_hash(from_config(cfg))


def _g(value):
    return "%g" % value


def mismatch(plan_model, robot_model, names=("plan", "robot")):
    """None if the models match, else "field: plan A, robot B" for every field that differs (names: the
    two sides' words)."""
    problems = []
    qp = quantized(plan_model)
    qr = quantized(robot_model)
    for i in range(MODEL_COUNT):
        if qp[i] != qr[i]:
            problems.append("%s: %s %s, %s %s" % (MODEL_FIELDS[i][0], names[0], _g(plan_model[i]), names[1],
                                                   _g(robot_model[i])))
    if not problems:
        return None
    return "; ".join(problems)
