"""Escape for a robot the receding horizon leaves standing with its tool on.

A 2 s horizon sees the deficit, not the way to it: a robot whose deficit lies across a keep-out presses
against the keep-out, where the barrier and the path bound (a step at most twice the distance to the
boundary) hold it to a crawl, and it stamps the same spot for minutes (suite-7-09-photo, history gain
10: 100 s at one point, metric 0.17 against 6.9e-4; suite-7-08-gradient: two robots 10 s against one
keep-out at the run's end, 2.1e-3 against 2.0e-4 twenty seconds before). When a robot's tool point has
gone less than `escape_stand_mm` (between the rounds' ends) in `escape_stand_s` with the tool on, it
escapes: the shortest path in the region
(free_space.Space, tool clearance) to the point of the largest coverage deficit (the band-limited
target minus the known coverage: the collective with full communication, its own without; discounted
by the path's length, so that robots held in different places do not all head for one), and for
at most `escape_s` its target is a point `lead_mm` ahead along that path (P = -F(g): the NLP drives the
horizon's tool points onto g), so the barrier and every check stay as they are. The escape ends at
the path's end or its time, and the robot is watched again from then on.

The state (recent positions, routes, their last rounds) is part of the run state, so a resumed run
escapes exactly as an uninterrupted one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..ergodic import FourierBasis, axis_cosines, coefficient_sums
from .base import PlanningProblem
from .ergodic_settings import ErgodicSettings
from .free_space import Space


@dataclass
class EscapeState:
    """Per robot: tool points at the ends of the last rounds (N, W, 2; NaN before the first), the
    escape route (waypoints, or None) and the last round it may run."""

    recent: np.ndarray
    routes: list
    until: np.ndarray
    count: int = 0             # escapes started in the run

    @classmethod
    def initial(cls, n_robots: int, window_rounds: int) -> "EscapeState":
        return cls(np.full((n_robots, window_rounds, 2), np.nan), [None] * n_robots,
                   np.full(n_robots, -1, dtype=int))


def deficit_at(points_mm: np.ndarray, phi: np.ndarray, coverage: np.ndarray, basis: FourierBasis) -> np.ndarray:
    """The band-limited coverage deficit sum_k (phi_k - c_k) F_k at points (m, 2), up to a positive factor."""
    cx = axis_cosines(points_mm[:, 0], basis.K, basis.width_mm)
    cy = axis_cosines(points_mm[:, 1], basis.K, basis.height_mm)
    return np.einsum("mi,ij,mj->m", cx, (phi - coverage) / basis.h_k, cy)


def point_along(route: np.ndarray, point: np.ndarray, lead_mm: float) -> tuple[np.ndarray, float]:
    """The point lead_mm along the polyline `route` past its point nearest to `point`, and how far
    the route goes on past that nearest point."""
    a, b = route[:-1], route[1:]
    seg = b - a
    length = np.hypot(*seg.T)
    t = np.clip(np.einsum("ij,ij->i", point - a, seg) / np.maximum(length ** 2, 1e-12), 0.0, 1.0)
    nearest = np.argmin(np.hypot(*(a + t[:, None] * seg - point).T))
    start = np.concatenate([[0.0], np.cumsum(length)])
    at = start[nearest] + t[nearest] * length[nearest]
    goal = min(at + lead_mm, start[-1])
    k = min(int(np.searchsorted(start, goal, side="right")) - 1, len(seg) - 1)
    frac = (goal - start[k]) / max(length[k], 1e-12)
    return a[k] + min(frac, 1.0) * seg[k], start[-1] - at


class Escapes:
    """Watches the robots' tool points round by round and gives an escaping robot its point target."""

    def __init__(self, problem: PlanningProblem, settings: ErgodicSettings, state: EscapeState | None):
        p = self.problem = problem
        self.on = settings.escape_stand_s > 0
        self.stand_mm = settings.escape_stand_mm
        self.window = max(2, int(math.ceil(settings.escape_stand_s / p.execute_s)) + 1)
        self.rounds = max(1, int(math.ceil(settings.escape_s / p.execute_s)))
        self.lead_mm = 0.6 * p.robot.max_wheel_speed_mm_s * p.horizon_s
        self.reach_mm = 0.5 * p.robot.max_wheel_speed_mm_s * settings.escape_s
        self.state = state or EscapeState.initial(p.n_robots, self.window)
        self._space = None

    def space(self) -> Space:
        if self._space is None:
            self._space = Space(self.problem, 0.5)
        return self._space

    def offset(self, i: int, tool_mm: np.ndarray) -> np.ndarray | None:
        """The NLP's P for robot i escaping, else None: a point target up to lead_mm ahead on its route,
        the farthest in straight view of the tool (halving the lead), so it never pulls across the
        keep-out the route goes round."""
        route = self.state.routes[i]
        if route is None:
            return None
        lead = self.lead_mm
        goal, _ = point_along(route, tool_mm, lead)
        while lead > 5.0 and not self.space().clear(np.asarray(tool_mm, float), goal, 0.0):
            lead *= 0.5
            goal, _ = point_along(route, tool_mm, lead)
        return -coefficient_sums(goal[None], self.problem.basis)

    def observe(self, rnd: int, tools_mm: np.ndarray, tool_on: np.ndarray, coverage) -> None:
        """After round rnd: record the tool points (N, 2); end escapes that arrived or ran out; start one
        for each robot that stood with its tool on (coverage(i): the coefficients it knows)."""
        if not self.on:
            return
        s = self.state
        s.recent = np.concatenate([s.recent[:, 1:], tools_mm[:, None, :]], axis=1)
        for i in range(self.problem.n_robots):
            if s.routes[i] is not None:
                _, left_mm = point_along(s.routes[i], tools_mm[i], 0.0)
                if rnd >= s.until[i] or left_mm < 0.5 * self.lead_mm:
                    s.routes[i] = None
                    s.recent[i] = np.nan
                continue
            gone_mm = np.sum(np.hypot(*np.diff(s.recent[i], axis=0).T))      # NaN until the window is full
            if tool_on[i] and gone_mm <= self.stand_mm:
                s.routes[i] = self.route(tools_mm[i], coverage(i))
                s.until[i] = rnd + self.rounds
                s.recent[i] = np.nan
                s.count += s.routes[i] is not None

    def route(self, tool_mm: np.ndarray, coverage: np.ndarray) -> np.ndarray | None:
        """The shortest path in the region from the tool point to the largest coverage deficit, each
        deficit discounted by exp(-path length / reach_mm) (reach_mm: half the escape's drive at full
        speed), so robots held in different places head for the deficits near them, not all for one;
        None when there is none."""
        space = self.space()
        if len(space.free_xy) == 0:
            return None
        p = self.problem
        source = space.attach(tool_mm)
        if source is None:
            return None
        dist, pred = space.shortest(source)
        length = dist[space.free_nodes]
        reachable = np.isfinite(length)
        if not reachable.any():
            return None
        deficit = deficit_at(space.free_xy[reachable], np.asarray(p.phi_k, float), coverage, p.basis)
        score = np.maximum(deficit, 0.0) * np.exp(-length[reachable] / self.reach_mm)
        target = int(np.flatnonzero(reachable)[int(np.argmax(score))])
        if not score.max() > 0:
            return None
        node = int(space.free_nodes[target])
        route = np.array(space.path(np.asarray(tool_mm, float), space.free_xy[target], pred, node))
        return route if len(route) >= 2 and np.hypot(*(route[-1] - route[0])) > self.stand_mm else None
