"""The order of one band: a lawnmower through its segments (stop, turn in place, cross to the next
row's end, turn; or an L along one row and across, around a hole's corner), and where no such link is
clear a tool-off transit along the shortest grid path in the region to the nearest unvisited segment.
Links and transits are checked densely against the region."""

from __future__ import annotations

import math

import numpy as np

from .rows import Frame, Segment
from .run import Move
from ..free_space import Space


class Router:
    """Orders the segments of bands in one free space and row frame (caching where segment ends
    attach to the transit grid)."""

    def __init__(self, space: Space, frame: Frame, tool_offset_mm: tuple[float, float]):
        self.space = space
        self.frame = frame
        self.offset = np.array(tool_offset_mm)
        self._attach: dict[tuple[int, bool], int | None] = {}

    def centre_for(self, tool_xy: np.ndarray, heading: float) -> np.ndarray:
        """The robot's centre that puts the tool at `tool_xy` facing `heading`."""
        c, s = math.cos(heading), math.sin(heading)
        ox, oy = self.offset
        return tool_xy - np.array([c * ox - s * oy, s * ox + c * oy])

    def segment_end(self, seg: Segment, forward: bool, entry: bool) -> np.ndarray:
        """Centre position at a segment's entry or exit for the given travel direction."""
        at_a = (forward and entry) or (not forward and not entry)
        tool = self.frame.xy(seg.u_a if at_a else seg.u_b, seg.r)
        return self.centre_for(tool, self.frame.heading(forward))

    def sweep(self, band: list[int], direction: int, rows: list[list[Segment]], start_centre: np.ndarray,
              s: float) -> tuple[list[Move], list[Segment]]:
        """Lawnmower through the band's segments; transits where the sweep cannot continue in a line.
        Returns the moves and the segments that no clear path reaches."""
        if not band:
            return [], []
        in_band = set(band)
        unvisited = {g.index: g for j in band for g in rows[j]}
        by_row = {j: rows[j] for j in band}
        moves: list[Move] = []
        cur = np.asarray(start_centre, float)
        cur_seg, cur_fwd = None, True
        step = direction
        first_row = next((j for j in band if rows[j]), None)
        while unvisited:
            nxt = None
            if cur_seg is not None:
                for d in (step, -step):
                    j = cur_seg.row + d
                    if j not in in_band:
                        continue
                    exit_u = cur_seg.u_b if cur_fwd else cur_seg.u_a
                    fwd = not cur_fwd
                    best = None
                    for g in by_row[j]:
                        if g.index not in unvisited:
                            continue
                        entry_u = g.u_a if fwd else g.u_b
                        overlap = min(g.u_b, cur_seg.u_b) - max(g.u_a, cur_seg.u_a)
                        if overlap <= 0 or abs(entry_u - exit_u) > 0.5 * g.length + 2 * s:
                            continue
                        if best is None or abs(entry_u - exit_u) < best[0]:
                            best = (abs(entry_u - exit_u), g)
                    if best is not None:
                        entry = self.segment_end(best[1], fwd, True)
                        link = self.link(cur, entry)
                        if link is not None:
                            nxt = (best[1], fwd)
                            step = d
                            moves.append(Move("path", points=link))
                            break
            if nxt is None:
                candidates = [g for g in unvisited.values() if cur_seg is not None or g.row == first_row] \
                    or list(unvisited.values())
                found = self.transit(cur, candidates)
                if found is None and cur_seg is None:
                    found = self.transit(cur, list(unvisited.values()))
                if found is None:
                    return moves, sorted(unvisited.values(), key=lambda g: g.index)
                g, fwd, points = found
                moves.append(Move("path", points=points))
                nxt = (g, fwd)
                # keep sweeping the way that has an unvisited neighbour row
                for d in (step, -step):
                    if any(o.index in unvisited and o is not g for o in by_row.get(g.row + d, [])):
                        step = d
                        break
            g, fwd = nxt
            moves.append(Move("row", segment=g, forward=fwd))
            del unvisited[g.index]
            cur_seg, cur_fwd = g, fwd
            cur = self.segment_end(g, fwd, False)
        return moves, []

    def link(self, a: np.ndarray, b: np.ndarray) -> list[np.ndarray] | None:
        """A clear connection between neighbouring rows' ends: straight, or an L along one row and
        across (around the corner of a hole or a concave edge); None if neither is clear."""
        sp = self.space
        if sp.clear(a, b, sp.reach):
            return [a, b]
        ax = self.frame.axis
        for corner in (np.where(np.arange(2) == ax, b, a), np.where(np.arange(2) == ax, a, b)):
            if sp.clear(a, corner, sp.reach) and sp.clear(corner, b, sp.reach):
                return [a, corner, b]
        return None

    def transit(self, cur: np.ndarray, candidates: list[Segment]):
        """Nearest (by path in the region) entry among the candidates' ends, and the path to it:
        (segment, forward, centres), or None when no clear path reaches any."""
        sp = self.space
        ends = []
        for g in candidates:
            for fwd in (True, False):
                ends.append((g, fwd, self.segment_end(g, fwd, True)))
        # a straight clear line to the nearest end needs no grid
        d_line = [float(np.hypot(*(e - cur))) for _, _, e in ends]
        source = sp.attach(cur)
        if source is None:
            for k in np.argsort(d_line, kind="stable"):
                if sp.clear(cur, ends[k][2], sp.reach):
                    return ends[k][0], ends[k][1], [cur, ends[k][2]]
            return None
        dist, pred = sp.shortest(source)
        src_xy = sp.node_xy(source)
        best = None
        for k, (g, fwd, e) in enumerate(ends):
            if best is not None and d_line[k] >= best[0]:
                continue
            if sp.clear(cur, e, sp.reach):
                cost, via = d_line[k], None
            else:
                node = self.attach_end(e, g, fwd)
                if node is None or not np.isfinite(dist[node]):
                    continue
                cost = float(np.hypot(*(src_xy - cur))) + dist[node] + float(np.hypot(*(sp.node_xy(node) - e)))
                via = node
            if best is None or cost < best[0] - 1e-9:
                best = (cost, k, via)
        if best is None:
            return None
        _, k, via = best
        g, fwd, e = ends[k]
        points = [cur, e] if via is None else sp.path(cur, e, pred, via)
        return g, fwd, points

    def attach_end(self, point: np.ndarray, g: Segment, fwd: bool) -> int | None:
        """The grid node a segment's entry end attaches to (computed once per end)."""
        key = (g.index, fwd)
        if key not in self._attach:
            self._attach[key] = self.space.attach(point)
        return self._attach[key]
