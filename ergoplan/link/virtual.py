"""A virtual robot on the host: the firmware's own store, executive and link handler served over TCP.

Everything a real robot decides is decided by the same code (`ergofw.link.LinkHandler`,
`ergofw.store.PlanStore`, `ergofw.executive.Executive`, `ergofw.main.control_task`); only the hardware
is replaced, by `VirtualHardware`: wheels that drive a perfect unicycle, a tool that fires into the
as-built log, and a localization feed that reports that unicycle's pose every `fix_period_ms` (it sits
at the origin until a plan is armed, then at the plan's start pose until it runs). With
`--no-self-fix` the feed is off and the robot knows where it is only from FIX messages on its link
(a camera hub's), as a real robot does; its plant still moves under the wheel commands.

    python -m ergoplan.link.virtual --listen 127.0.0.1:0 --id 1 --store DIR [--config robot-1.json] [--no-self-fix]
                                    [--key-file fleet.key]

Authentication is the firmware's: with --key-file (or `fleet_key` in the config) it takes state changes
only from a host holding that key; with `"auth": "open"` in the config from anyone; with neither, from
no one. Each refusal is printed on stderr.

prints one line `ergoplan robot 1: listening on 127.0.0.1:PORT, store DIR` on stdout once it accepts
connections (port 0 picks a free port), and serves until interrupted (Ctrl-C, SIGTERM). `ergoplan robot`
is the same with the CLI's option parsing.

Test hooks (for the transfer tests; a real robot never does this):
    drop_after_bytes  close the first connection that brings the total received to this many bytes
    corrupt_chunks    flip a data byte of these CHUNK sequence numbers (first arrival), CRC kept: a NAK
    corrupt_stored    flip a data byte of these and fix the CRC: stored wrong, caught by COMMIT's SHA-256
    pose_out          write the plant's true pose, {"t_s" (time.monotonic()), "x_mm", "y_mm", "heading_rad"},
                      to this JSON file after every control step of a run (the hub's tests draw it)

`self_fix=False` (`--no-self-fix`) removes the plant's own fix feed: the robot then knows where it is only
from FIX messages on its link, as a real one does from the localization hub.

The firmware's clock in this process is a `StallFreeClock`: real time, but a process starved of the CPU
(a loaded host stalls it for a few hundred milliseconds now and then) freezes the robot's world for the
stall, plant and plan clock alike, instead of letting the plant drive blind; a robot has a core of its own.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ergofw import auth, clock, config, contract, link, tracking
from ergofw import executive as executive_mod
from ergofw import main as fw_main
from ergofw import protocol as P
from ergofw import store as store_mod

from ..errors import InputError

IDLE_TIMEOUT_S = 60  # as the firmware's TCP link


@dataclass
class TestHooks:
    drop_after_bytes: int | None = None
    corrupt_chunks: set[int] = field(default_factory=set)
    corrupt_stored: set[int] = field(default_factory=set)
    pose_out: Path | None = None
    battery_mv: int | None = None
    received: int = 0
    dropped: bool = False


class StallFreeClock:
    """Tick source (`ergofw.clock.set_source`): real milliseconds, except that a gap between two reads
    longer than `max_gap_ms` counts as `max_gap_ms`. The control task reads the clock every period, so a
    gap longer than a few periods is this process not being scheduled, not time a robot would have lost."""

    def __init__(self, max_gap_ms: float, real_s=time.monotonic):
        self.max_gap_ms = float(max_gap_ms)
        self._real_s = real_s
        self._last_s = real_s()
        self._ms = 0.0
        self.frozen_ms = 0.0          # real time not counted (the stalls' total), for diagnostics

    def __call__(self) -> int:
        now_s = self._real_s()
        gap_ms = max(0.0, (now_s - self._last_s) * 1000.0)
        self._last_s = now_s
        counted = min(gap_ms, self.max_gap_ms)
        self.frozen_ms += gap_ms - counted
        self._ms += counted
        return int(self._ms) & clock.TICKS_MAX


class VirtualHardware:
    """The executive's actuators, a perfect plant under them, and a fix feed from that plant."""

    def __init__(self, cfg, fix_period_ms: int = 100, self_fix: bool = True, pose_out: Path | None = None,
                 battery: int | None = None):
        self.cfg = cfg
        self.battery = battery
        self.fix_period_ms = fix_period_ms
        self.self_fix = self_fix
        self.pose_out = Path(pose_out) if pose_out else None
        self.left = self.right = 0.0
        self.pose = (0.0, 0.0, 0.0)
        self.fired = 0
        self.exe = None
        self._last_ms = None
        self._last_fix = None
        self._placed = False

    # actuators (executive.Executive's interface)
    def set_wheels(self, left, right):
        self.left, self.right = left, right

    def stop_wheels(self):
        self.left = self.right = 0.0

    def fire_tool(self, now_ms):
        self.fired += 1

    def tool_off(self):
        pass

    # main.control_task's hardware interface
    def set_led(self, on):
        pass

    def reset_cause(self):
        return None  # a process on the host has no reset cause

    def battery_mv(self):
        return self.battery  # None: no battery input, as a board without the divider

    def service(self, now_ms):
        """After each control step: move the plant, and (self_fix) feed the estimator a fix now and then."""
        exe = self.exe
        dt = 0 if self._last_ms is None else max(0, clock.ticks_diff(now_ms, self._last_ms))
        self._last_ms = now_ms
        if exe is None:
            return
        if exe.busy():
            v, w = tracking.body_speeds(self.left, self.right, self.cfg.wheel_base_mm)
            self.pose = tracking.integrate(*self.pose, v, w, dt * 0.001)
        elif exe.reader is not None and exe.state == P.S_ARMED:
            r = exe.reader.record(0)  # armed, not yet run: the robot sits where its plan starts
            self.pose = (r[1], r[2], r[3])
            self._placed = True
        if self.pose_out is not None and self._placed:
            self._write_pose()
        if self.self_fix and (self._last_fix is None
                              or clock.ticks_diff(now_ms, self._last_fix) >= self.fix_period_ms):
            self._last_fix = now_ms
            exe.on_fix(now_ms, *self.pose, 0)

    def _write_pose(self):
        x, y, th = self.pose
        tmp = self.pose_out.with_name(self.pose_out.name + ".tmp")
        tmp.write_text(json.dumps({"t_s": time.monotonic(), "x_mm": x, "y_mm": y, "heading_rad": th}))
        os.replace(tmp, self.pose_out)


class _FaultyHandler(link.LinkHandler):
    """The link handler, with the test hooks' chunk corruptions between authentication and the store
    (as a flash or RAM fault would be: the message arrived intact)."""

    def __init__(self, *args, hooks: TestHooks, **kwargs):
        super().__init__(*args, **kwargs)
        self.hooks = hooks

    def _dispatch(self, msg_id, payload):
        if msg_id == P.CHUNK and (self.hooks.corrupt_chunks or self.hooks.corrupt_stored):
            try:
                seq, offset, crc, data = P.decode_chunk(payload)
            except P.ProtocolError:
                return super()._dispatch(msg_id, payload)
            if data and seq in self.hooks.corrupt_chunks:
                self.hooks.corrupt_chunks.discard(seq)
                payload = payload[:12] + _flip(data)  # the chunk's own CRC no longer matches
            elif data and seq in self.hooks.corrupt_stored:
                self.hooks.corrupt_stored.discard(seq)
                payload = P.encode_chunk(seq, offset, _flip(data))
        return super()._dispatch(msg_id, payload)


def _flip(data: bytes) -> bytes:
    # the last byte: beyond the 40-byte header of the first chunk, so only the hash can catch it
    return data[:-1] + bytes([data[-1] ^ 0x5A])


class _CuttingReader:
    """A stream reader that ends the connection once the robot has received drop_after_bytes in all."""

    def __init__(self, reader, hooks: TestHooks):
        self.reader = reader
        self.hooks = hooks
        self.cut = False

    async def read(self, n):
        if self.cut:
            return b""
        data = await self.reader.read(n)
        h = self.hooks
        if h.drop_after_bytes is not None and not h.dropped and data:
            room = h.drop_after_bytes - h.received
            if len(data) >= room:
                h.dropped = self.cut = True
                data = data[:max(0, room)]
                h.received += len(data)
                return data or b""
        h.received += len(data)
        return data


def parse_listen(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise InputError(f"--listen {text!r}: expected HOST:PORT, e.g. 127.0.0.1:3333 (port 0: any free port)")
    return host.strip("[]"), int(port)


def load_config(robot_id: int, config_path: Path | None, key_file: Path | None = None) -> config.Config:
    """The robot's settings from config_path over the defaults; key_file (a fleet key file) sets fleet_key."""
    overrides = {}
    if config_path is not None:
        try:
            overrides = json.loads(Path(config_path).read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{config_path}: cannot read a JSON object: {exc}") from None
        if not isinstance(overrides, dict):
            raise InputError(f"{config_path}: expected a JSON object of settings")
        if overrides.get("robot_id", robot_id) != robot_id:
            raise InputError(f"{config_path}: robot_id {overrides['robot_id']} differs from --id {robot_id}")
    overrides["robot_id"] = robot_id
    # the virtual robot's plant has no motor lag and no slip: a robot calibrated on it (ergofw.motor.fit)
    # has motor_tau_ms 0 and unit wheel gains (a config file may set others)
    overrides.setdefault("motor_tau_ms", 0.0)
    if key_file is not None:
        from .fleet import load_key_file

        overrides["fleet_key"] = load_key_file(key_file).hex()
    try:
        return config.Config(overrides)
    except config.ConfigError as exc:
        raise InputError(f"{config_path}: {exc}") from None


async def serve_robot(host: str, port: int, robot_id: int, store_dir: Path, log_dir: Path | None = None,
                      cfg: config.Config | None = None, hooks: TestHooks | None = None, announce=print,
                      stop_event: asyncio.Event | None = None, self_fix: bool = True) -> None:
    """Run one virtual robot until stop_event is set (or the task is cancelled); self_fix: feed its own
    localization fixes (else only FIX messages on the link locate it)."""
    cfg = cfg or load_config(robot_id, None)
    hooks = hooks or TestHooks()
    store_dir = Path(store_dir)
    log_dir = Path(log_dir) if log_dir else store_dir / "logs"
    store_dir.mkdir(parents=True, exist_ok=True)
    log_dir.mkdir(parents=True, exist_ok=True)
    store = store_mod.PlanStore(str(store_dir), robot_id, contract.from_config(cfg))
    hw = VirtualHardware(cfg, self_fix=self_fix, pose_out=hooks.pose_out, battery=hooks.battery_mv)
    exe = executive_mod.Executive(cfg, store, hw, str(log_dir))
    hw.exe = exe
    guard = auth.from_config(cfg, log=lambda line: print(line, file=sys.stderr, flush=True))
    handler = _FaultyHandler(robot_id, store, exe, board=hw, guard=guard, hooks=hooks)

    async def client(reader, writer):
        try:
            await link.serve(_CuttingReader(reader, hooks), writer, handler, idle_timeout_s=IDLE_TIMEOUT_S)
        except (asyncio.TimeoutError, ConnectionError, OSError):
            pass

    stop_event = stop_event or asyncio.Event()
    server = await asyncio.start_server(client, host, port)
    tasks = [asyncio.create_task(fw_main.control_task(exe, hw, 1000 // cfg.control_hz)),
             asyncio.create_task(fw_main.log_flush_task(exe))]
    bound = server.sockets[0].getsockname()
    announce(f"ergoplan robot {robot_id}: listening on {host}:{bound[1]}, store {store_dir}"
             + ("" if self_fix else ", fixes from the link only") + f", auth {auth.MODE_NAMES[guard.mode]}")
    try:
        await stop_event.wait()
    finally:
        server.close()
        for task in tasks:
            task.cancel()
        exe.stop(clock.ticks_ms())
        exe.close_plan()


def run(host: str, port: int, robot_id: int, store_dir: Path, log_dir: Path | None = None,
        config_path: Path | None = None, hooks: TestHooks | None = None, self_fix: bool = True,
        key_file: Path | None = None) -> None:
    """Serve in the foreground until Ctrl-C or SIGTERM (blocking)."""
    cfg = load_config(robot_id, config_path, key_file)
    clock.set_source(StallFreeClock(2 * (1000 // cfg.control_hz)))

    def announce(line):
        sys.stdout.write(line + "\n")
        sys.stdout.flush()

    async def main():
        stop_event = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                loop.add_signal_handler(sig, stop_event.set)
            except (NotImplementedError, RuntimeError, ValueError):
                pass
        try:
            await serve_robot(host, port, robot_id, store_dir, log_dir, cfg, hooks, announce, stop_event, self_fix)
        except OSError as exc:
            raise InputError(f"--listen {host}:{port}: {exc.strerror or exc}") from None

    asyncio.run(main())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ergoplan.link.virtual", description=__doc__.splitlines()[0])
    parser.add_argument("--listen", default="127.0.0.1:3333")
    parser.add_argument("--id", type=int, required=True, dest="robot_id")
    parser.add_argument("--store", required=True, type=Path)
    parser.add_argument("--log-dir", type=Path)
    parser.add_argument("--config", type=Path)
    parser.add_argument("--key-file", type=Path, help="the fleet key file (sets fleet_key)")
    parser.add_argument("--no-self-fix", action="store_true", help="no own localization feed: FIX messages only")
    parser.add_argument("--drop-after-bytes", type=int)
    parser.add_argument("--corrupt-chunk", type=int, action="append", default=[])
    parser.add_argument("--corrupt-stored", type=int, action="append", default=[])
    parser.add_argument("--pose-out", type=Path)
    parser.add_argument("--battery-mv", type=int, help="report this battery voltage in HELLO (default: no battery input)")
    args = parser.parse_args(argv)
    try:
        host, port = parse_listen(args.listen)
        run(host, port, args.robot_id, args.store, args.log_dir, args.config,
            TestHooks(args.drop_after_bytes, set(args.corrupt_chunk), set(args.corrupt_stored), args.pose_out,
                      args.battery_mv),
            not args.no_self_fix, args.key_file)
    except InputError as exc:
        sys.stderr.write(f"ergoplan: {exc}\n")
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
