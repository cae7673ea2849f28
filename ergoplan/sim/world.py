"""Bodies that touch: circle contacts between robots, the bump switches they close, elastic kicks.

Every physics step, overlapping discs are pushed apart along the line of centres (each by half the
overlap: equal masses, no penetration). A robot's switch i closes while a contact's direction in the
robot frame is within `bump_arc_deg` of `bump_angles_deg[i]`; a switch closing is an interrupt
(`BumpMonitor.hit`) in `protocol` mode. In `elastic` mode an approaching pair instead exchanges the
normal component of its relative velocity (restitution e): dv_i = -(1 + e)/2 (v_rel . n) n.
"""

from __future__ import annotations

import math

from ergofw import tracking

CONTACT_SLACK_MM = 0.05   # discs this close count as touching (after the push-apart)


class World:
    def __init__(self, bodies, mode: str, switch_angles_rad, bump_arc_rad: float, restitution: float):
        self.bodies = bodies
        self.mode = mode
        self.switch_angles_rad = list(switch_angles_rad)
        self.bump_arc_rad = bump_arc_rad
        self.restitution = restitution
        self.touching: set[tuple[int, int]] = set()
        self.contacts = 0            # contact onsets (pairs that start touching)
        self.contact_log: list[tuple[int, int, int]] = []   # (t_ms, i, j) of each onset

    def resolve(self, now_ms: int) -> list[tuple[int, int]]:
        """Push overlapping bodies apart; returns (robot index, switch index) of switches that just closed."""
        if self.mode == "ghost":
            return []
        bodies = self.bodies
        n = len(bodies)
        pressed = [0] * n
        now_touching = set()
        for i in range(n):
            bi = bodies[i]
            for j in range(i + 1, n):
                bj = bodies[j]
                dx, dy = bi.x - bj.x, bi.y - bj.y
                reach = bi.radius_mm + bj.radius_mm
                if abs(dx) > reach + 1.0 or abs(dy) > reach + 1.0:
                    continue
                d = math.hypot(dx, dy)
                if d > reach + CONTACT_SLACK_MM:
                    continue
                if d < 1e-9:
                    dx, dy, d = 1.0, 0.0, 1.0
                nx, ny = dx / d, dy / d          # from j to i
                if d < reach:
                    push = 0.5 * (reach - d)
                    bi.x += push * nx
                    bi.y += push * ny
                    bj.x -= push * nx
                    bj.y -= push * ny
                now_touching.add((i, j))
                if (i, j) not in self.touching:
                    self.contacts += 1
                    self.contact_log.append((now_ms, i, j))
                if self.mode == "elastic":
                    vi, vj = bi.velocity(), bj.velocity()
                    vn = (vi[0] - vj[0]) * nx + (vi[1] - vj[1]) * ny
                    if vn < 0.0:  # approaching
                        k = 0.5 * (1.0 + self.restitution) * vn
                        bi.kick[0] -= k * nx
                        bi.kick[1] -= k * ny
                        bj.kick[0] += k * nx
                        bj.kick[1] += k * ny
                pressed[i] |= self._switches(math.atan2(-ny, -nx) - bi.th)
                pressed[j] |= self._switches(math.atan2(ny, nx) - bj.th)
        self.touching = now_touching
        closed = []
        for i, body in enumerate(bodies):
            new = pressed[i] & ~body.pressed
            body.pressed = pressed[i]
            for s in range(len(self.switch_angles_rad)):
                if new & (1 << s):
                    closed.append((i, s))
        return closed if self.mode in ("protocol", "reflect") else []

    def _switches(self, contact_robot_rad: float) -> int:
        mask = 0
        for s, angle in enumerate(self.switch_angles_rad):
            if abs(tracking.wrap_angle(contact_robot_rad - angle)) <= self.bump_arc_rad:
                mask |= 1 << s
        return mask
