"""The safe-region gate against analytic shapes, and the dimpler never firing outside."""
import math
import random

from ergofw import planfile as pf
from ergofw.dimpler import Dimpler, BLOCK_REGION
from ergofw.region import Region

# a 100 x 100 square with a 40 x 20 rectangular hole, and a separate triangle (two exteriors)
RINGS = [(pf.RING_EXTERIOR, [(0, 0), (100, 0), (100, 100), (0, 100)]),
         (pf.RING_HOLE, [(30, 40), (70, 40), (70, 60), (30, 60)]),
         (pf.RING_EXTERIOR, [(200, 0), (300, 0), (250, 80)])]


def analytic_inside(x, y):
    in_square = 0 < x < 100 and 0 < y < 100 and not (30 <= x <= 70 and 40 <= y <= 60)
    # triangle: above the base, below both slanted edges
    in_tri = y > 0 and y < 1.6 * (x - 200) and y < 1.6 * (300 - x)
    return in_square or in_tri


def test_grid_matches_analytic_shape():
    reg = Region(RINGS)
    mismatches = 0
    n = 0
    for i in range(-10, 321, 3):
        for j in range(-10, 111, 3):
            x = i + 0.37
            y = j + 0.61  # off the edges, where the answer is unambiguous
            n += 1
            if reg.contains(x, y) != analytic_inside(x, y):
                mismatches += 1
    assert n > 4000 and mismatches == 0


def test_round_trip_through_the_plan_file_keeps_the_gate():
    import io
    data = pf.encode(1, 200, RINGS, [(0, 0, 0, 0, 0, 0, 0)], (75.0, 29.6, 75.0, 200.0, 0.0, 0.0, 3.9))
    reg = Region(pf.PlanReader(io.BytesIO(data)).rings)
    rng = random.Random(2)
    for _ in range(3000):
        x, y = rng.uniform(-20, 320), rng.uniform(-20, 120)
        assert reg.contains(x, y) == analytic_inside(x, y) or min(
            abs(x - e) for e in (0, 100, 30, 70)) < 1e-3 or min(abs(y - e) for e in (0, 100, 40, 60)) < 1e-3


def test_margin_keeps_clear_of_every_edge():
    reg = Region(RINGS, margin_mm=5.0)
    assert reg.contains(50, 20) and not reg.contains(50, 37) and not reg.contains(50, 97)
    assert not reg.contains(2, 50) and reg.contains(10, 50) and not reg.contains(74, 50) and reg.contains(76, 50)
    assert abs(Region(RINGS).edge_distance(50, 30) - 10.0) < 1e-6


class Fire:
    def __init__(self):
        self.n = 0

    def __call__(self, now):
        self.n += 1


def test_dimpler_never_fires_outside_the_region():
    reg = Region(RINGS)
    rng = random.Random(4)
    fire = Fire()
    d = Dimpler(rate_hz=10.0, tolerance_mm=2.0, region=reg, fire=fire)
    fired_at = []
    x, y, th = 50.0, 20.0, 0.0
    for k in range(20000):
        th += rng.uniform(-0.3, 0.3)
        x += 3 * math.cos(th)
        y += 3 * math.sin(th)
        if not (-30 < x < 130 and -30 < y < 130):
            th += math.pi
        err = abs(rng.gauss(0, 1.5))
        before = fire.n
        d.update(k * 20, k * 20, 20, tool_on=(k // 50) % 4 != 0, error_mm=err, tool_xy=(x, y))
        if fire.n > before:
            fired_at.append((x, y, err))
    assert len(fired_at) > 500
    assert all(analytic_inside(x, y) for x, y, _ in fired_at)
    assert all(e <= 2.0 for _, _, e in fired_at)
    assert d.withheld > 0


def test_dimpler_rate_and_gates():
    reg = Region(RINGS)
    fire = Fire()
    d = Dimpler(rate_hz=5.0, tolerance_mm=1.0, region=reg, fire=fire)
    for k in range(500):  # 10 s tool on, inside, on track: 50 dimples
        d.update(k * 20, k * 20, 20, True, 0.0, (10.0, 10.0))
    assert fire.n == 50
    for k in range(500):  # tool off
        d.update(k * 20, k * 20, 20, False, 0.0, (10.0, 10.0))
    for k in range(500):  # outside: due but withheld
        d.update(k * 20, k * 20, 20, True, 0.0, (50.0, 50.0))
    assert fire.n == 50 and d.last_block == BLOCK_REGION
    for k in range(100):  # catching up at 1.5x the plan: 1.5x the rate, same spacing along the path
        d.update(k * 20, k * 20, 20, True, 0.0, (10.0, 10.0), rate=1.5)
    assert 50 + 14 <= fire.n <= 50 + 16
