"""The paper's collision argument, on the kind of behaviour it is about.

The paper (Collision Handling) argues that collisions correlate the robots' velocities, that
correlated velocities bias what the robots cover, and that a random new heading in the half plane
away from the contact, drawn independently by each robot, restores convergence of the long-run
averages to the target. In a planned run the firmware rejoins its plan after a bump, so the plan,
not the bounce, decides where the dimples go; the argument is about robots whose coverage comes
from their own motion. This study runs such robots: each drives at constant speed along its heading,
turns back off the walls by specular reflection, and dimples every `dimple_spacing_mm` of travel (a
memoryless "bounce" coverage behaviour: nothing corrects what a collision does to a heading). A
little heading noise (`heading_diffusion_rad2_s`, default 0: straight lines) can be added.

Bodies and contacts are the simulator's own (`robot.Body`, `world.World`): discs that cannot
overlap, bump switches that close for contacts within their arc. The contact modes:
- `protocol`: the switch interrupt and the firmware's own recovery (`ergofw.bump.BumpMonitor`,
  `Recovery` with the robot's seeded generator: back off, turn to a heading uniform in the half
  plane away from the contact, escape, random wait); then the robot drives on along that heading.
  Dimples go on with the travel (a robot waiting or turning on the spot places none); a
  manoeuvre that reaches a wall ends there.
- `reflect`: the same manoeuvre with the mirror heading about the contact normal (deterministic).
- `elastic`: plain elastic bounces: the bodies exchange the normal component of their velocity (a
  kick that decays with the wheels' grip) and each robot keeps driving its heading.
- `ghost`: bodies pass through each other (no collisions at all), for reference.

The figure is the ergodic metric (pinned convention) of all dimples against a uniform target over
the square the robots' centres can reach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ergofw import bump, config, tracking

from ..ergodic import FourierBasis, coefficient_sums, density_coefficients, ergodic_metric
from .robot import Body
from .world import World

MODES = ("protocol", "reflect", "elastic", "ghost")
# the paper's manoeuvre, which this study is about (the firmware's default after a bump in a planned
# run is shorter and escapes nowhere: ergofw.executive, bump_rejoin "schedule")
PAPER_MANOEUVRE = {"backoff_ms": 400, "backoff_doublings": 0, "escape_from": 1, "wait_max_ms": 2000,
                   "wait_doublings": 2}


@dataclass(frozen=True)
class Study:
    """One arena and its robots; units in the names."""

    robots: int = 4
    arena_mm: float = 300.0
    diameter_mm: float = 75.0
    wheel_base_mm: float = 29.6
    speed_mm_s: float = 30.0
    heading_diffusion_rad2_s: float = 0.0
    dimple_spacing_mm: float = 15.0
    step_ms: int = 20
    fourier_terms: int = 8
    kick_decay_ms: float = 300.0
    bump_arc_deg: float = 55.0

    @property
    def reach(self) -> tuple[float, float]:
        """The interval each centre coordinate can take."""
        r = 0.5 * self.diameter_mm
        return r, self.arena_mm - r

    def basis_and_target(self) -> tuple[FourierBasis, np.ndarray]:
        basis = FourierBasis(self.fourier_terms, self.arena_mm, self.arena_mm)
        cells = 120
        c = (np.arange(cells) + 0.5) * self.arena_mm / cells
        lo, hi = self.reach
        inside = (c >= lo) & (c <= hi)
        grid = (inside[:, None] & inside[None, :]).astype(float)
        return basis, density_coefficients(grid, basis)


@dataclass(frozen=True)
class StudyRun:
    mode: str
    seed: int
    duration_s: float
    dimples: np.ndarray        # (D, 3) t_s, x_mm, y_mm
    bumps: int                 # switch closures that started a manoeuvre
    contacts: int              # contact onsets between bodies

    def metric(self, study: Study, until_s: float | None = None) -> float:
        basis, phi = study.basis_and_target()
        d = self.dimples if until_s is None else self.dimples[self.dimples[:, 0] <= until_s]
        return ergodic_metric(coefficient_sums(d[:, 1:], basis) / len(d), phi, basis)


def run_study(study: Study, mode: str, seed: int, duration_s: float) -> StudyRun:
    """The robots of `study` for duration_s in contact mode `mode`; deterministic for (study, mode, seed)."""
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {', '.join(MODES)}, found {mode!r}")
    cfg = config.Config(PAPER_MANOEUVRE)
    rng = np.random.default_rng([int(seed), 0xDEC0])
    lo, hi = study.reach
    r = 0.5 * study.diameter_mm
    starts: list[tuple[float, float]] = []
    while len(starts) < study.robots:           # random start poses, bodies apart
        p = tuple(rng.uniform(lo, hi, 2))
        if all(math.hypot(p[0] - q[0], p[1] - q[1]) > 2 * r + 2.0 for q in starts):
            starts.append(p)
    bodies, monitors, recoveries, headings = [], [], [], []
    angles = [math.radians(a) for a in cfg.bump_angles_deg]
    for i, (x, y) in enumerate(starts):
        th = float(rng.uniform(-math.pi, math.pi))
        bodies.append(Body(x, y, th, study.wheel_base_mm, r, (0.0, 0.0), 0.0, 0.0, 1000.0, rng))
        monitors.append(bump.BumpMonitor(angles, lambda: None))
        gen = bump.robot_rng(i + 1, seed)
        rec_cls = bump.Recovery if mode != "reflect" else _reflect_recovery()
        recoveries.append(rec_cls(gen, cfg.backoff_ms, cfg.backoff_mm_s, cfg.escape_ms, cfg.escape_mm_s,
                                  cfg.turn_rad_s, wait_max_ms=cfg.wait_max_ms,
                                  wait_doublings=cfg.wait_doublings))
        headings.append(th)
    world = World(bodies, mode, angles, math.radians(study.bump_arc_deg), 1.0)
    dt = study.step_ms
    noise = math.sqrt(2.0 * study.heading_diffusion_rad2_s * dt * 0.001) if study.heading_diffusion_rad2_s else 0.0
    dimples = []
    since = [0.0] * study.robots
    spacing = study.dimple_spacing_mm
    bumps = 0
    steps = int(round(duration_s * 1000.0 / dt))
    for s in range(steps):
        now = s * dt
        for i, body in enumerate(bodies):
            rec = recoveries[i]
            contact = monitors[i].take()
            if contact is not None:
                rec.start(contact, body.th)
                bumps += 1
            if rec.active():
                v, w = rec.step(dt, body.th)
                if not rec.active():
                    headings[i] = body.th      # drive on along the heading the manoeuvre ended on
            else:
                if noise:
                    headings[i] = tracking.wrap_angle(headings[i] + noise * float(rng.standard_normal()))
                v = study.speed_mm_s
                w = 4.0 * tracking.wrap_angle(headings[i] - body.th)
            v, w = tracking.saturate(v, w, study.wheel_base_mm, 4.0 * study.speed_mm_s)
            left, right = tracking.wheel_speeds(v, w, study.wheel_base_mm)
            x0, y0 = body.x, body.y
            body.step(left, right, dt, study.kick_decay_ms)
            _walls(body, headings, i, lo, hi, rec)
            since[i] += math.hypot(body.x - x0, body.y - y0)
            if since[i] >= spacing:
                since[i] -= spacing
                dimples.append((now * 0.001, body.x, body.y))
        for i, switch in world.resolve(now + dt):
            monitors[i].hit(switch)
        for i, body in enumerate(bodies):     # the push-apart may have moved a body into a wall
            body.x = min(hi, max(lo, body.x))
            body.y = min(hi, max(lo, body.y))
    return StudyRun(mode, int(seed), duration_s, np.array(dimples, float).reshape(-1, 3), bumps, world.contacts)


def _walls(body: Body, headings: list[float], i: int, lo: float, hi: float, rec) -> None:
    """Specular reflection of the centre and of the direction of travel at the walls. A manoeuvre
    that reaches a wall ends there (the robot drives on along the reflected direction)."""
    if lo <= body.x <= hi and lo <= body.y <= hi:
        return
    th = body.th
    if rec.phase == bump.P_BACKOFF:
        th = tracking.wrap_angle(th + math.pi)     # it was driving backwards
    rec.phase = bump.P_IDLE
    c, s = math.cos(th), math.sin(th)
    if body.x < lo or body.x > hi:
        body.x = 2 * lo - body.x if body.x < lo else 2 * hi - body.x
        c = -c
    if body.y < lo or body.y > hi:
        body.y = 2 * lo - body.y if body.y < lo else 2 * hi - body.y
        s = -s
    body.x = min(hi, max(lo, body.x))
    body.y = min(hi, max(lo, body.y))
    headings[i] = math.atan2(s, c)
    body.th = headings[i]       # the reflection is part of the behaviour: turn on the spot


def _reflect_recovery():
    from .robot import ReflectRecovery

    return ReflectRecovery
