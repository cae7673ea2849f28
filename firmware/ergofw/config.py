"""Robot configuration: defaults here, overrides from /config.json on the robot.

`load(path)` merges the JSON object in path over DEFAULTS and validates it: an unknown key or a
value of the wrong type is an error that names the key, the expected type and the value found
(all problems at once). Units are in the names. Pins are ESP32-S3 GPIO numbers (XIAO labels:
D0=1, D1=2, D2=3, D3=4, D4=5, D5=6, D8=7, D9=8, D10=9; the user LED is 21, active low).
"""
import json

DEFAULTS = {
    "robot_id": 1,
    "seed": 0,                    # run seed mixed with robot_id for the bump generator
    # body (match the job's robot model)
    "wheel_base_mm": 60.0,
    "max_wheel_mm_s": 100.0,
    "tool_offset_mm": [0.0, 0.0],  # tool point (forward, left) of the robot centre
    "max_accel_mm_s2": 200.0,     # wheel acceleration limit (the plan's) ...
    "slew_limit": True,           # ... at which the wheel commands slew (bump back-off included)
    "wheel_gain": [1.0, 1.0],     # ground speed per commanded wheel speed, left and right (1 - slip; ergofw.motor.fit)
    "motor_tau_ms": 60.0,         # wheel speed lag, first order (calibrate with ergofw.motor.fit; 0: no lag model)
    # control
    "control_hz": 50,
    "bandwidth_rad_s": 2.0,
    "damping": 0.7,
    "v_ref_mm_s": 30.0,
    "min_gain_fraction": 0.3,
    "slip_integral_rad_s": 0.0,   # integral action on the along/cross-track error against slip (0: off)
    "time_scaling": True,         # slow the plan clock while the wheels saturate (path kept, time lags)
    "max_catchup": 0.5,           # plan clock at most 1.5x the wall clock while behind
    "catchup_time_ms": 2000,
    "hold_slow_mm": 6.0,          # plan clock slows from this error ...
    "hold_mm": 12.0,              # ... and holds from this one
    "rejoin_mm": 15.0,            # error above which the robot drives back to the plan ...
    "rejoin_done_mm": 7.5,        # ... and within which it tracks it again
    "rejoin_speed_mm_s": 40.0,
    "rejoin_turn_gain": 3.0,
    "rejoin_timeout_ms": 15000,
    # localization
    "loc_latency_ms": 60,         # camera + radio delay added to every fix's own age
    "fix_gain": 0.3,              # share of each (predicted) fix blended in (1: take it as is)
    "loc_timeout_ms": 500,
    "require_localization": True,
    # faults
    "track_limit_mm": 40.0,
    "fault_retry_ms": 2000,
    "max_retries": 5,
    # dimpling
    "dimple_rate_hz": 2.0,
    "dimple_trigger": "position",  # "position": fire where the plan's dimples are; "clock": at the rate
    "tolerance_mm": 3.0,          # clock trigger: the tracking error within which the tool may fire
    "position_tolerance_mm": 1.5,  # position trigger: tool point to planned dimple point when firing
    "tool_min_interval_ms": 150,  # the tool fires at most this often
    "tool_lead_ms": 0,            # the tool strikes this long after the command (a cam tool): the trigger
                                  # and the gate judge the predicted impact point p + v lead
    "cam_timeout_ms": 400,        # a cam tool's revolution longer than this is a jam (F_TOOL_JAMMED)
    "makeup_slots": 96,           # planned dimples kept to make up later in the run
    "region_margin_mm": 0.0,
    "tool_pulse_ms": 60,
    # bumps (de-correlation protocol)
    "bump_angles_deg": [35.0, -35.0],   # contact direction of each switch, robot frame
    "backoff_ms": 400,
    "backoff_mm_s": 40.0,
    "escape_ms": 800,
    "escape_mm_s": 50.0,
    "turn_rad_s": 2.0,
    "wait_max_ms": 2000,          # random wait after the escape, uniform on [0, this) ...
    "wait_doublings": 2,          # ... the window doubling with each bump in a row, this many times at most
    "bump_rejoin": "shift",       # after a bump: "shift" the plan clock (rejoin where it left, the plan's
                                  # schedule delayed by the time away plus a random shift) or "skip" ahead
    "shift_max_ms": 0,            # shift: an extra random delay on rejoining, uniform on [0, this) ...
    "shift_doublings": 2,         # ... the window doubling with each bump in a row, this many times at most
    "max_skip_ms": 4000,          # skip: rejoin up to this much plan time ahead of where it left
    "shift_skip_after": 2,        # shift: from this bump in a row on, also skip a random stretch of plan ...
    "shift_skip_ms": 4000,        # ... uniform on [0, this x 2^(bumps in a row - shift_skip_after)), at most
    "shift_skip_max_ms": 30000,   # ... this (the pile-up a robot keeps rejoining into is left behind)
    "max_bump_retries": 12,       # bumps without tracking in between before the jam fault
    # pins and drivers
    "motor_left_pins": [1, 2],    # H-bridge IN1, IN2 (e.g. DRV8833)
    "motor_right_pins": [3, 4],
    "motor_invert": [False, True],
    "pwm_freq_hz": 20000,
    "min_duty": 0.08,             # duty that just overcomes static friction
    "tool_pin": 5,
    "tool_active_high": True,
    "bump_pins": [7, 8],          # to ground when pressed, internal pull-up
    "bump_hard_irq": True,        # hard interrupt: the wheels stop within microseconds
    "led_pin": 21,
    # link and files
    "link": "usb",                # "usb" (the USB serial port) or "tcp"
    "tcp_port": 3333,
    "wifi_ssid": "",
    "wifi_password": "",
    "store_dir": "/plans",
    "log_dir": "/logs",
    "pose_log_ms": 100,
}


class ConfigError(ValueError):
    pass


def _type_ok(default, value):
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, int):
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(default, list):
        return isinstance(value, list) and len(value) == len(default) and all(
            _type_ok(d, v) for d, v in zip(default, value))
    return isinstance(value, type(default))


class Config:
    """Attribute access to the merged settings: cfg.robot_id, cfg.wheel_base_mm, ..."""

    def __init__(self, overrides=None):
        values = dict(DEFAULTS)
        problems = []
        for key, value in (overrides or {}).items():
            if key not in DEFAULTS:
                problems.append("unknown setting %r (allowed: %s)" % (key, ", ".join(sorted(DEFAULTS))))
            elif not _type_ok(DEFAULTS[key], value):
                problems.append("setting %r: expected %s like %r, found %r"
                                % (key, type(DEFAULTS[key]).__name__, DEFAULTS[key], value))
            else:
                values[key] = float(value) if isinstance(DEFAULTS[key], float) else value
        if problems:
            raise ConfigError("; ".join(problems))
        for key, value in values.items():
            setattr(self, key, value)


def load(path="/config.json"):
    """Config from the JSON file at path (defaults alone if the file is missing)."""
    try:
        with open(path) as f:
            text = f.read()
    except OSError:
        return Config()
    try:
        overrides = json.loads(text)
    except ValueError as e:
        raise ConfigError("%s: not valid JSON (%s)" % (path, e))
    if not isinstance(overrides, dict):
        raise ConfigError("%s: expected a JSON object" % path)
    return Config(overrides)
