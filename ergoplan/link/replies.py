"""What a robot says back, as the host reads it: its HELLO (`Hello`), an upload's outcome
(`UploadResult`), the names of its states and error codes, and the error a refusal or a silence
becomes (`LinkError`, exit 4). `client.RobotClient` asks; this module only names the answers."""

from __future__ import annotations

from dataclasses import dataclass

from ergofw import auth
from ergofw import protocol as P

from ..errors import RobotError

STATE_NAMES = {P.S_IDLE: "idle", P.S_ARMED: "armed", P.S_WAITING: "waiting", P.S_RUNNING: "running",
               P.S_DONE: "done", P.S_FAULT: "fault", P.S_PAUSED: "paused", P.S_ABORTED: "aborted"}


class LinkError(RobotError):
    """The robot refused a request or did not answer in time (exit 4); `code` is a protocol.E_* or 0."""

    def __init__(self, message: str, code: int = 0):
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class Hello:
    """The robot's HELLO_REPLY, and the round trip it took. fix_age_ms, reset_cause and battery_mv are
    None where the robot has none (no fix since boot, no machine.reset_cause(), no battery input)."""

    fw_version: tuple[int, int, int]
    protocol_version: int
    robot_id: int
    state: int
    faults: int
    plan_id: str
    rtt_s: float
    config_hash: int = 0
    fix_age_ms: int | None = None
    reset_cause: int | None = None
    battery_mv: int | None = None
    auth_mode: int | None = None   # auth.MODE_*, None from a robot before protocol 3
    auth_refusals: int = 0         # requests the robot refused as unauthenticated since boot

    @property
    def auth_name(self) -> str | None:
        return None if self.auth_mode is None else auth.MODE_NAMES.get(self.auth_mode, f"mode {self.auth_mode}")

    @property
    def state_name(self) -> str:
        return STATE_NAMES.get(self.state, f"state {self.state}")

    @property
    def busy(self) -> bool:
        return self.state in (P.S_WAITING, P.S_RUNNING, P.S_FAULT, P.S_PAUSED)

    @property
    def reset_name(self) -> str | None:
        if self.reset_cause is None:
            return None
        return P.RESET_NAMES.get(self.reset_cause, f"cause {self.reset_cause}")

    def to_json(self) -> dict:
        return {"firmware": ".".join(map(str, self.fw_version)), "protocol": self.protocol_version,
                "robot_id": self.robot_id, "state": self.state_name, "faults": self.faults,
                "plan_id": self.plan_id, "rtt_ms": round(self.rtt_s * 1000, 2),
                "config_hash": f"{self.config_hash:08x}", "fix_age_ms": self.fix_age_ms,
                "reset_cause": self.reset_name,
                "battery_v": None if self.battery_mv is None else self.battery_mv / 1000,
                "auth": self.auth_name, "auth_refusals": self.auth_refusals}


@dataclass(frozen=True)
class UploadResult:
    robot_id: int
    plan_id: str
    skipped: bool
    size: int                # bytes in the plan file
    bytes_sent: int          # chunk data bytes sent, retransmissions included (0 when skipped)
    retries: int             # requests sent again after a timeout or a bad-CRC NAK
    resumes: int             # reconnections after a dropped link


def error_name(code: int) -> str:
    """The protocol's name for an E_* code."""
    return P.ERROR_NAMES.get(code, f"error {code}")
