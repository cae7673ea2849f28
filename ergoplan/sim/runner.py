"""One simulated run: every robot's firmware (`ergofw.executive.Executive`, unchanged) in closed loop
with its body, the camera and the other robots, in simulated integer-millisecond time.

Per physics tick (`physics_ms`): camera frames due are taken; fixes that have arrived are handed to
the firmware (`on_fix`, at their arrival time); on control ticks (every 1000 / control_hz ms) each
executive steps; then every body moves under its commanded wheel speeds and contacts are resolved
(a switch that closes is an interrupt: `BumpMonitor.hit`). Every robot gets START with the same
delay, so they begin together: each gets it once it has a localization fix (the firmware refuses
START without one), all aimed at the same instant. The run ends when every robot is done, or at the
time limit ((1 + max_overrun) x the plan's duration + 10 s), where the rest get STOP.

Each robot writes its as-built log with the firmware's own code (run.log in a per-robot folder); the
result carries the bytes, written out as `robot-<id>.log` by `write_run`.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ergofw import clock as fw_clock
from ergofw import config as fw_config
from ergofw import executive as fw_executive
from ergofw import runlog as fw_runlog
from ergofw import log as fw_log
from ergofw import protocol as fw_protocol
from ergofw import tracking

from ..errors import InputError
from ..files import atomic_write_bytes
from ..plan import Plan, robot_model
from ..plan_writer import encode_binary
from ..robot_config import robot_settings
from .conditions import Conditions
from .robot import Actuators, Body, CamActuators, MemoryStore, ReflectRecovery
from .sensors import Camera
from .world import World

LOG_NAME = "robot-{id}.log"            # as fetched from a robot (ergofw's run.log, renamed per robot)
PLACED_NAME = "robot-{id}-placed.csv"  # simulator's ground truth: where each dimple really landed


@dataclass(frozen=True)
class RobotRun:
    """What one robot did. Samples are at the control rate; times are run time (s since START's instant)."""

    robot_id: int
    t_s: np.ndarray            # (M,)
    pose: np.ndarray           # (M, 3) true centre pose
    estimate: np.ndarray       # (M, 3) the firmware's estimate
    reference: np.ndarray      # (M, 3) the plan's pose at the plan clock (nan before the first step)
    mode: np.ndarray           # (M,) ergofw.log MODE_*
    plan_t_s: np.ndarray       # (M,) plan clock
    placed: np.ndarray         # (D, 3) t_s, x_mm, y_mm: where each dimple really landed
    aimed: np.ndarray          # (D, 2) the planned tool point at the plan clock when it fired
    logged: np.ndarray         # (D, 2) the firmware's estimated tool point (as logged)
    bumps: int
    faults: int
    finished: bool
    finish_s: float
    log_bytes: bytes = field(repr=False)
    skipped_s: float = 0.0     # plan time skipped when rejoining after bumps (not dimpled)


@dataclass(frozen=True)
class SimRun:
    seed: int
    conditions: Conditions
    plan_id: str
    robots: tuple[RobotRun, ...]
    contacts: int
    duration_s: float
    frames: int


def robot_config(plan: Plan, robot_id: int, conditions: Conditions, seed: int) -> fw_config.Config:
    """The firmware settings of one simulated robot: the /config.json `ergoplan robot-config` writes for it
    (`robot_config.robot_settings`: robot id and the plan's robot model), then the twin's world
    (loc_latency_ms: its camera's latency), the robot's tool (the cam driver when the tool strikes late)
    and calibration (motor lag, wheel gains, tool lead:
    what `ergofw.motor.fit` recovers on this body, tests/test_sim_calibration.py), the run seed and
    `conditions.firmware`'s overrides (a conditions file may set another calibration to study a
    mis-calibration), in that order."""
    settings = robot_settings(plan.manifest, int(robot_id))
    settings.update({"seed": int(seed) & 0x7FFFFFFF, "loc_latency_ms": int(round(conditions.camera_latency_ms)),
                     "motor_tau_ms": float(conditions.motor_lag_ms),
                     "wheel_gain": [1.0 - float(conditions.wheel_slip)] * 2,
                     "tool_lead_ms": int(round(conditions.tool_latency_ms)),
                     "tool_driver": "cam" if conditions.tool_latency_ms > 0 else "pulse"})
    settings.update(conditions.firmware)
    try:
        return fw_config.Config(settings)
    except fw_config.ConfigError as exc:
        raise InputError(f"conditions: firmware: {exc}") from None


def plan_binary(plan: Plan, index: int) -> bytes:
    """The bytes the robot would hold: the plan folder's file when there is one (same SHA-256)."""
    robot = plan.robots[index]
    if plan.folder is not None:
        path = Path(plan.folder) / plan.manifest.robot(robot.robot_id).files["binary"].name
        if path.is_file():
            return path.read_bytes()
    return encode_binary(robot, plan.manifest.step_ms, plan.region, robot_model(plan.manifest))


def plan_duration_ms(plan: Plan) -> int:
    step = plan.manifest.step_ms
    return max(int(r.records["t_ms"][-1]) + step for r in plan.robots if len(r.records))


def simulate(plan: Plan, conditions: Conditions | None = None, seed: int = 0, progress=None,
             halt_at_s: dict[int, float] | None = None, standing=()) -> SimRun:
    """Run the plan's robots once. Deterministic for (plan, conditions, seed, halt_at_s, standing).

    halt_at_s: robot id -> run time (s after START's instant) at which that robot halts for good (it dies,
    or the fleet is stopped there for a continuation plan): STOP, its log written as of then, its body
    left standing where it is. standing: poses (x_mm, y_mm, heading_rad) of robots not in the plan that
    stand on the workpiece (a continuation's lost robot, left standing): bodies of the plan's robot model
    that never drive, seen by no camera; the robots bump into them, and contacts with them count.
    progress(done_s, total_s), if given, is called about once per simulated second."""
    halt_ms = {int(rid): int(round(1000 * t_s)) for rid, t_s in (halt_at_s or {}).items()}
    conditions = conditions or Conditions()
    root = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x5EED])
    cam_seq, *robot_seqs = root.spawn(1 + len(plan.robots))
    with tempfile.TemporaryDirectory(prefix="ergoplan-sim-") as tmp:
        robots = []
        switch_clock = fw_clock.ManualClock()   # the bump switches' edges, in simulated time
        for index, robot in enumerate(plan.robots):
            cfg = robot_config(plan, robot.robot_id, conditions, seed)
            control_ms = 1000 // cfg.control_hz
            if 1000 % cfg.control_hz or control_ms % conditions.physics_ms:
                raise InputError(f"conditions: physics_ms ({conditions.physics_ms}) must divide the control "
                                 f"period ({1000 / cfg.control_hz:g} ms)")
            rng = np.random.default_rng(robot_seqs[index])
            r0 = robot.records[0]
            x0, y0 = float(r0["x_mm"]), float(r0["y_mm"])
            if conditions.placement_error_mm:
                x0 += conditions.placement_error_mm * rng.standard_normal()
                y0 += conditions.placement_error_mm * rng.standard_normal()
            body = Body(x0, y0, float(r0["heading_rad"]), cfg.wheel_base_mm, 0.5 * cfg.body_diameter_mm,
                        cfg.tool_offset_mm,
                        conditions.motor_lag_ms, conditions.wheel_slip, conditions.slip_time_ms, rng)
            if cfg.tool_driver == "cam":   # a cam tool: its driver (as on the board) and a fake index pin
                act = CamActuators(cfg.max_wheel_mm_s, conditions.tool_latency_ms, cfg.cam_timeout_ms)
            else:
                act = Actuators(cfg.max_wheel_mm_s)
            log_dir = Path(tmp) / f"robot-{robot.robot_id}"
            log_dir.mkdir()
            exe = fw_executive.Executive(cfg, MemoryStore(plan_binary(plan, index), robot.robot_id), act,
                                         str(log_dir))
            if conditions.contact == "reflect":
                old = exe.recovery
                exe.recovery = ReflectRecovery(old.rng, old.backoff_ms, old.backoff_mm_s, old.escape_ms,
                                               old.escape_mm_s, old.turn_rad_s, old.turn_tol_rad,
                                               old.turn_timeout_ms, old.wait_max_ms, old.wait_doublings)
            exe.bumps.attach(switch_reader(body), switch_clock)
            robots.append(_Robot(robot.robot_id, cfg, body, act, exe, log_dir, rng))
            robots[-1].tool_latency_ms = int(round(conditions.tool_latency_ms))
        control_ms = 1000 // robots[0].cfg.control_hz
        cfg0 = robots[0].cfg
        still = [Body(x, y, th, cfg0.wheel_base_mm, 0.5 * cfg0.body_diameter_mm, cfg0.tool_offset_mm, 0.0, 0.0, 1.0,
                      np.random.default_rng(0)) for x, y, th in standing]
        world = World([r.body for r in robots] + still, conditions.contact,
                      [math.radians(a) for a in cfg0.bump_angles_deg], math.radians(conditions.bump_arc_deg),
                      conditions.restitution)
        camera = Camera(conditions.camera_rate_hz, conditions.camera_latency_ms, conditions.camera_jitter_ms,
                        conditions.position_noise_mm, conditions.heading_noise_rad, np.random.default_rng(cam_seq))
        start_ms = int(conditions.start_delay_ms)
        total_ms = plan_duration_ms(plan)
        limit_ms = start_ms + int(total_ms * (1.0 + conditions.max_overrun)) + 10000
        waiting = list(robots)
        dt = conditions.physics_ms
        t = 0
        next_report = 1000
        while True:
            camera.capture(t, world.bodies[:len(robots)])
            for deliver, index, x, y, th in camera.due(t):
                robots[index].exe.on_fix(deliver, x, y, th, 0)
            if waiting:
                waiting = _send_start(waiting, t, start_ms)
            if t % control_ms == 0:
                running = False
                for r in robots:
                    if r.robot_id in halt_ms and not r.halted and t - start_ms >= halt_ms[r.robot_id]:
                        r.halt(t)
                    if not r.halted:
                        r.control(t, start_ms, conditions.tool_jitter_mm)
                    running = running or (r.exe.state != fw_protocol.S_DONE and not r.halted)
                if not running or t >= limit_ms:
                    break
            for r in robots:
                r.body.step(r.act.left, r.act.right, dt, conditions.kick_decay_ms)
                if isinstance(r.act, CamActuators):
                    r.act.physics(t + dt)
                if r.impacts:
                    r.land(t + dt, start_ms, conditions.tool_jitter_mm)
            for body in still:
                body.step(0.0, 0.0, dt, conditions.kick_decay_ms)
            switch_clock.advance(dt)
            for index, switch in world.resolve(t + dt):
                if index < len(robots):
                    robots[index].exe.bumps.hit(switch)
            t += dt
            if progress is not None and t >= next_report:
                next_report += 1000
                progress(min(t, total_ms) / 1000.0, total_ms / 1000.0)
        for r in robots:
            if r.exe.state != fw_protocol.S_DONE and not r.halted:
                r.exe.stop(t)
        runs = tuple(r.result(start_ms) for r in robots)
    return SimRun(int(seed), conditions, plan.plan_id, runs, world.contacts, (t - start_ms) / 1000.0, camera.frames)


def switch_reader(body: Body):
    """pressed(index) -> bool for the firmware's BumpMonitor: the body's switches as the world left
    them (the monitor reads a pin back to confirm a contact, and holds it until it reads open)."""
    return lambda index: bool((body.pressed >> index) & 1)


def _send_start(waiting: list, t: int, start_ms: int) -> list:
    """START (aimed at start_ms) to each robot that accepts it now; the ones still waiting for a fix.
    A robot that still refuses at start_ms is an error, as `ergoplan start` would refuse the fleet."""
    still = []
    for r in waiting:
        code = r.exe.start(t, start_ms - t)
        if code == fw_protocol.E_NO_FIX and t < start_ms:
            still.append(r)
        elif code:
            raise InputError(f"robot {r.robot_id}: START refused at {t} ms: {r.exe.refusal} "
                             f"(start_delay_ms {start_ms} too short for the camera?)")
    return still


class _Robot:
    """One robot in the loop: its body, actuators, executive and what it recorded."""

    def __init__(self, robot_id, cfg, body, act, exe, log_dir, rng):
        self.robot_id = robot_id
        self.cfg = cfg
        self.body = body
        self.act = act
        self.exe = exe
        self.log_dir = log_dir
        self.rng = rng
        self.samples: list[tuple] = []
        self.placed: list[tuple] = []
        self.aimed: list[tuple] = []
        self.bumps_seen = 0
        self.finish_ms = None
        self.impacts: list[tuple] = []   # (impact ms, aim) of dimples fired whose tool has not struck yet
        self.tool_latency_ms = 0
        self.halted = False

    def halt(self, now_ms: int) -> None:
        """STOP for good: wheels and tool off (the body stays where it is), the log written."""
        if self.exe.state != fw_protocol.S_DONE:
            self.exe.stop(now_ms)
        self.halted = True

    def control(self, now_ms: int, start_ms: int, tool_jitter_mm: float) -> None:
        exe = self.exe
        if exe.state == fw_protocol.S_DONE:
            if self.finish_ms is None:
                self.finish_ms = now_ms
            return
        fired = len(self.act.fired)
        exe.step(now_ms)
        if exe.state not in (fw_protocol.S_RUNNING, fw_protocol.S_DONE):
            return
        b = self.body
        ref = exe.ref
        if ref is not None:
            rx, ry, rth = ref[0], ref[1], ref[2]
        else:
            rx = ry = rth = math.nan
        ex, ey, eth = exe.estimator.pose()
        self.samples.append((now_ms - start_ms, b.x, b.y, b.th, ex, ey, eth, rx, ry, rth, exe.mode,
                             exe.plan_clock.t_ms))
        if len(self.act.fired) > fired:
            aim = getattr(exe.dimpler, "aim", None)    # position trigger: the planned dimple it fired at
            if aim is None:
                ox, oy = self.cfg.tool_offset_mm
                aim = tracking.tool_point(rx, ry, rth, ox, oy)
            self.impacts.append((now_ms + self.tool_latency_ms, aim))
            self.land(now_ms, start_ms, tool_jitter_mm)
        if exe.state == fw_protocol.S_DONE and self.finish_ms is None:
            self.finish_ms = now_ms

    def land(self, now_ms: int, start_ms: int, tool_jitter_mm: float) -> None:
        """Dimples whose tool strikes by now_ms land at the true tool point (plus jitter)."""
        while self.impacts and self.impacts[0][0] <= now_ms:
            _, aim = self.impacts.pop(0)
            tx, ty = self.body.tool_point()
            if tool_jitter_mm:
                tx += tool_jitter_mm * self.rng.standard_normal()
                ty += tool_jitter_mm * self.rng.standard_normal()
            self.placed.append(((now_ms - start_ms) / 1000.0, tx, ty))
            self.aimed.append(aim)

    def result(self, start_ms: int) -> RobotRun:
        path = Path(self.log_dir) / fw_runlog.LOG_FILE
        data = path.read_bytes() if path.is_file() else b""
        log = fw_log.decode_log(data) if data else None
        s = np.array(self.samples, dtype=float).reshape(-1, 12)
        logged = np.array([(d[1], d[2]) for d in log.dimples], float).reshape(-1, 2) if log else np.zeros((0, 2))
        bumps = sum(1 for e in log.events if e[1] == fw_log.EV_BUMP) if log else 0
        faults = sum(1 for e in log.events if e[1] == fw_log.EV_FAULT) if log else 0
        finished = self.finish_ms is not None
        return RobotRun(
            robot_id=self.robot_id, t_s=s[:, 0] / 1000.0, pose=s[:, 1:4], estimate=s[:, 4:7], reference=s[:, 7:10],
            mode=s[:, 10].astype(int), plan_t_s=s[:, 11] / 1000.0,
            placed=np.array(self.placed, float).reshape(-1, 3), aimed=np.array(self.aimed, float).reshape(-1, 2),
            logged=logged, bumps=bumps, faults=faults, finished=finished,
            finish_s=((self.finish_ms - start_ms) / 1000.0) if finished else math.nan, log_bytes=data,
            skipped_s=self.exe.rejoin.skipped_ms / 1000.0)


def write_run(run: SimRun, folder: Path) -> list[Path]:
    """The as-built logs (`robot-<id>.log`, the firmware's format) and the ground-truth dimples."""

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for r in run.robots:
        path = folder / LOG_NAME.format(id=r.robot_id)
        atomic_write_bytes(path, r.log_bytes)
        written.append(path)
        lines = ["t_ms,x_mm,y_mm"] + [f"{int(round(t * 1000))},{x:.4f},{y:.4f}" for t, x, y in r.placed]
        atomic_write_bytes(folder / PLACED_NAME.format(id=r.robot_id), ("\n".join(lines) + "\n").encode())
    return written
