"""The safe-region gate: is the tool point inside the effective safe tool region?

The region is the plan file's rings (planfile.RING_EXTERIOR / RING_HOLE): a point is inside iff
it is inside some exterior ring and inside no hole ring, each ring tested by even-odd ray
casting. `margin_mm` asks for that much clearance from every ring edge as well, so an estimate a
little off still stays inside. This is the firmware's last line of defence: the dimpler fires
only where `contains` says yes.
"""
import math
from array import array

from ergofw import planfile


class Region:
    def __init__(self, rings, margin_mm=0.0):
        self.margin_mm = margin_mm
        self._rings = []  # (kind, xs array, ys array, (xmin, ymin, xmax, ymax))
        for kind, pts in rings:
            xs = array("f", [p[0] for p in pts])
            ys = array("f", [p[1] for p in pts])
            if len(xs) < 3:
                continue
            box = (min(xs), min(ys), max(xs), max(ys))
            self._rings.append((kind, xs, ys, box))

    def __len__(self):
        return len(self._rings)

    def contains(self, x, y):
        """True iff (x, y) mm is inside the region (and at least margin_mm from its edges)."""
        inside = False
        for kind, xs, ys, box in self._rings:
            if kind == planfile.RING_EXTERIOR and not inside:
                if _in_box(box, x, y) and _in_ring(xs, ys, x, y):
                    inside = True
        if not inside:
            return False
        for kind, xs, ys, box in self._rings:
            if kind == planfile.RING_HOLE and _in_box(box, x, y) and _in_ring(xs, ys, x, y):
                return False
        if self.margin_mm > 0.0 and self.edge_distance(x, y) < self.margin_mm:
            return False
        return True

    def edge_distance(self, x, y):
        """Distance in mm from (x, y) to the nearest edge of any ring."""
        best = 1e30
        for _kind, xs, ys, _box in self._rings:
            n = len(xs)
            j = n - 1
            for i in range(n):
                d = _segment_distance(x, y, xs[j], ys[j], xs[i], ys[i])
                if d < best:
                    best = d
                j = i
        return best


def _in_box(box, x, y):
    return box[0] <= x <= box[2] and box[1] <= y <= box[3]


def _in_ring(xs, ys, x, y):
    # even-odd rule: count crossings of the ray from (x, y) towards +x
    inside = False
    n = len(xs)
    j = n - 1
    for i in range(n):
        yi = ys[i]
        yj = ys[j]
        if (yi > y) != (yj > y):
            xc = xs[i] + (y - yi) * (xs[j] - xs[i]) / (yj - yi)
            if x < xc:
                inside = not inside
        j = i
    return inside


def _segment_distance(px, py, ax, ay, bx, by):
    dx = bx - ax
    dy = by - ay
    L2 = dx * dx + dy * dy
    t = 0.0
    if L2 > 0.0:
        t = ((px - ax) * dx + (py - ay) * dy) / L2
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
    ex = ax + t * dx - px
    ey = ay + t * dy - py
    return math.sqrt(ex * ex + ey * ey)
