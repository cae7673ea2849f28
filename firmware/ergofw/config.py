"""Robot configuration: defaults here, overrides from /config.json on the robot.

The robot model (body_diameter_mm, wheel_base_mm, max_wheel_mm_s, max_accel_mm_s2, tool_offset_mm,
dimple_rate_hz: `ergofw.contract`) must match the plan's, or the robot refuses to arm it; write
/config.json with `ergoplan robot-config PLAN --robot-id N`. Its defaults are the shipped jobs'
robot (75 mm body, 29.6 mm wheel base, 75 mm/s, 200 mm/s^2, tool at the centre, 3.9 Hz), not
required settings: a robot without a config.json still boots and answers HELLO (whose config hash
shows the mismatch), and the arm check refuses any plan made for another robot.

The wheels' calibration (`motor_tau_ms`, `wheel_gain`: `ergofw.motor.fit`) and the tool's (`tool_lead_ms`,
`cam_timeout_ms`) describe the robot too, but no plan depends on them, so they are settings, not part of
the contract: put them in the `--base` file `ergoplan robot-config` carries through.

`load(path)` merges the JSON object in path over DEFAULTS and validates it: an unknown key or a
value of the wrong type is an error that names the key, the expected type and the value found
(all problems at once). Units are in the names. Pins are ESP32-S3 GPIO numbers (XIAO labels:
D0=1, D1=2, D2=3, D3=4, D4=5, D5=6, D8=7, D9=8, D10=9; the user LED is 21, active low).
"""
import json

from ergofw import auth

DEFAULTS = {
    "robot_id": 1,
    "seed": 0,                    # run seed mixed with robot_id for the bump generator
    # robot model (the plan's must match: ergofw.contract)
    "body_diameter_mm": 75.0,
    "wheel_base_mm": 29.6,
    "max_wheel_mm_s": 75.0,
    "max_accel_mm_s2": 200.0,
    "tool_offset_mm": [0.0, 0.0],  # tool point (forward, left) of the robot centre
    # wheels (settings, not the plan's model: calibrate per robot)
    "slew_limit": True,           # wheel commands slew at max_accel_mm_s2 (bump back-off included)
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
    "dimple_rate_hz": 3.9,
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
    "backoff_ms": 150,            # straight back from the contact (the paper's protocol: 400, then the escape) ...
    "backoff_doublings": 0,       # ... doubling with each bump in a row, this many times at most (paper: 0)
    "backoff_max_ms": 1500,       # ... and on while a switch still reads closed, up to this long (0: time only)
    "backoff_mm_s": 40.0,
    "escape_ms": 800,
    "escape_mm_s": 50.0,
    "turn_rad_s": 2.0,
    "escape_from": 0,             # from this bump in a row on, the back-off is followed by a turn to a random
                                  # heading in the half plane away from the contact and an escape along it
                                  # (the paper's protocol: 1, every bump; 0: never, back off and wait only)
    "wait_max_ms": 300,           # random wait after the manoeuvre, uniform on [0, this) ... (paper: 2000)
    "wait_doublings": 3,          # ... the window doubling with each bump in a row, this many times at most
    "bump_rejoin": "schedule",    # after a bump: rejoin the plan at the "schedule" (in step with the other
                                  # robots' plans); "shift" the plan clock (rejoin where it left, the plan's
                                  # schedule delayed by the time away plus a random shift); "skip" ahead
                                  # by at most max_skip_ms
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
    "tool_driver": "pulse",       # "pulse": tool_pin held on tool_pulse_ms per dimple; "cam": tool_pin drives
                                  # the cam motor one revolution per dimple, to the index sensor (ergofw.tool)
    "tool_pin": 5,                # the tool's output (the pulse driver's input, or the cam motor's)
    "tool_active_high": True,
    "cam_motor_duty": 1.0,        # cam motor drive while turning: 1.0 a plain digital output, less: PWM
                                  # at pwm_freq_hz with this duty
    "cam_index_pin": 6,           # the cam's index sensor (XIAO D5), its edge is the impact
    "cam_index_active_low": True,  # the sensor pulls the pin low at the mark (internal pull-up, falling
                                  # edge); False: it drives it high (pull-down, rising edge)
    "bump_pins": [7, 8],          # to ground when pressed, internal pull-up; falling-edge IRQs are
                                  # scheduled on the ESP32 (soft), so a stop waits for the VM
    "bump_debounce_ms": 40,       # edges this soon after a hit are bounce; confirmed low after it
    "led_pin": 21,
    "battery_adc_pin": -1,        # ADC pin on the battery divider; -1: the board has none
    "battery_divider": 2.0,       # battery voltage / ADC pin voltage
    # link and files
    "link": "usb",                # "usb" (the USB serial port) or "tcp"
    "tcp_port": 3333,
    "wifi_ssid": "",
    "wifi_password": "",
    "store_dir": "/plans",
    "log_dir": "/logs",
    "pose_log_ms": 100,
    "log_ram_entries": 0,         # RAM log capacity in entries; 0: sized from the plan's duration
    "wdt_timeout_ms": 2000,       # hardware watchdog, fed after each good control step; 0: off
    # fleet authentication (ergofw.auth)
    "auth": "key",                # "key": state changes only from a host holding fleet_key; "open": from anyone
    "fleet_key": "",              # the fleet key, 64 hex digits (32 bytes); "" with auth "key": refuse every change
}


# (key, lowest, highest) allowed; None: no bound on that side. Zero in a divisor or a rate
# would crash or freeze the control step, so those are refused at boot.
RANGES = (
    ("robot_id", 0, 65535), ("wheel_base_mm", 1.0, None), ("max_wheel_mm_s", 1.0, None),
    ("control_hz", 1, 200), ("bandwidth_rad_s", 0.01, None), ("damping", 0.01, None),
    ("v_ref_mm_s", 0.1, None), ("min_gain_fraction", 0.0, 1.0), ("max_catchup", 0.0, None),
    ("catchup_time_ms", 1, None), ("hold_slow_mm", 0.0, None), ("hold_mm", 0.0, None),
    ("rejoin_mm", 0.0, None), ("rejoin_speed_mm_s", 0.0, None), ("rejoin_timeout_ms", 1, None),
    ("loc_latency_ms", 0, 10000), ("fix_gain", 0.0, 1.0), ("loc_timeout_ms", 1, None),
    ("track_limit_mm", 0.1, None), ("fault_retry_ms", 0, None), ("max_retries", 0, None),
    ("dimple_rate_hz", 0.01, 1000.0), ("tolerance_mm", 0.0, None), ("region_margin_mm", 0.0, None),
    ("tool_pulse_ms", 1, 10000), ("backoff_ms", 0, None), ("escape_ms", 0, None),
    ("turn_rad_s", 0.01, None), ("wait_max_ms", 0, None), ("wait_doublings", 0, 16),
    ("max_skip_ms", 0, None), ("max_bump_retries", 0, None), ("pwm_freq_hz", 1, 40000000),
    ("min_duty", 0.0, 1.0), ("bump_debounce_ms", 0, 1000), ("tcp_port", 1, 65535),
    ("pose_log_ms", 1, None), ("log_ram_entries", 0, None), ("wdt_timeout_ms", 0, None),
    ("max_accel_mm_s2", 1.0, None), ("motor_tau_ms", 0.0, 10000.0), ("slip_integral_rad_s", 0.0, None),
    ("rejoin_done_mm", 0.0, None), ("position_tolerance_mm", 0.0, None), ("tool_min_interval_ms", 0, None),
    ("tool_lead_ms", 0, 10000), ("cam_timeout_ms", 1, None), ("makeup_slots", 0, 4096),
    ("shift_max_ms", 0, None), ("escape_from", 0, None), ("backoff_doublings", 0, 16),
    ("backoff_max_ms", 0, None), ("shift_doublings", 0, 16), ("shift_skip_after", 1, None),
    ("shift_skip_ms", 0, None), ("shift_skip_max_ms", 0, None), ("cam_motor_duty", 0.01, 1.0),
    ("cam_index_pin", 0, 48),
)
LINKS = ("usb", "tcp")
DIMPLE_TRIGGERS = ("position", "clock")
BUMP_REJOINS = ("shift", "skip", "schedule")
TOOL_DRIVERS = ("pulse", "cam")
AUTH_MODES = ("key", "open")


class ConfigError(ValueError):
    pass


def _range_problems(values):
    problems = []
    for key, lo, hi in RANGES:
        v = values[key]
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            problems.append("setting %r: expected %s..%s, found %r"
                            % (key, "-inf" if lo is None else lo, "inf" if hi is None else hi, v))
    if values["link"] not in LINKS:
        problems.append("setting 'link': expected one of %s, found %r" % (", ".join(LINKS), values["link"]))
    for key, allowed in (("dimple_trigger", DIMPLE_TRIGGERS), ("bump_rejoin", BUMP_REJOINS),
                         ("tool_driver", TOOL_DRIVERS)):
        if values[key] not in allowed:
            problems.append("setting %r: expected one of %s, found %r" % (key, ", ".join(allowed), values[key]))
    if values["auth"] not in AUTH_MODES:
        problems.append("setting 'auth': expected one of %s, found %r" % (", ".join(AUTH_MODES), values["auth"]))
    if values["fleet_key"]:
        try:
            auth.parse_key(values["fleet_key"])
        except auth.KeyFormatError as e:
            problems.append("setting 'fleet_key': %s" % e)  # the key itself is never echoed
    return problems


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
        if not problems:
            problems = _range_problems(values)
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
