"""The planners' arc-inside test (planners/arc_inside.py) against dense sampling of each arc."""

from __future__ import annotations

import numpy as np
from shapely.geometry import Polygon

from ergoplan.planners.arc_inside import arc_sagitta_mm, arcs_inside
from ergoplan.planners.base import exact_signed_distance
from ergoplan.planners.kinematics import step_pose

REGION = Polygon([(0, 0), (100, 0), (100, 60), (60, 60), (60, 100), (0, 100)],    # an L, with a hole
                 [[(20, 20), (35, 20), (35, 35), (20, 35)]])
BASE_MM, DT_S = 29.6, 0.2


def random_arcs(count: int, seed: int):
    """Arcs of the robot centre from random poses near the region's edges under random wheel speeds:
    starts, ends (n, 2), lengths, turns (n,) and dense samples along each (n, 201, 2)."""
    rng = np.random.default_rng(seed)
    starts = rng.uniform(-5, 105, (count, 2))
    poses = np.column_stack([starts, rng.uniform(-np.pi, np.pi, count)])
    wheels = rng.uniform(-75, 75, (count, 2))
    straight = rng.random(count) < 0.3
    wheels[straight, 1] = wheels[straight, 0]
    fractions = np.linspace(0.0, 1.0, 201)
    samples = np.stack([step_pose(poses, wheels * f, DT_S, BASE_MM)[:, :2] for f in fractions], axis=1)
    v, w = 0.5 * wheels.sum(axis=1), (wheels[:, 1] - wheels[:, 0]) / BASE_MM
    return starts, samples[:, -1], np.abs(v) * DT_S, w * DT_S, samples


def decide(starts, ends, lengths, turns):
    d = exact_signed_distance(REGION, np.vstack([starts, ends]))
    return arcs_inside(REGION.boundary, starts, ends, d[:len(starts)], d[len(starts):], lengths, turns)


def test_an_admitted_arc_never_leaves_the_region():
    starts, ends, lengths, turns, samples = random_arcs(1500, 1)
    inside = decide(starts, ends, lengths, turns)
    least = exact_signed_distance(REGION, samples.reshape(-1, 2)).reshape(samples.shape[:2]).min(axis=1)
    assert np.all(least[inside] >= -1e-9)
    # not vacuous: many admitted, some of them only by the chord (ends without room), many refused
    room = np.minimum(exact_signed_distance(REGION, starts), exact_signed_distance(REGION, ends)) >= 0.5 * lengths
    assert inside.sum() > 500 and (inside & ~room).sum() > 25 and (~inside).sum() > 100


def test_straight_steps_are_decided_exactly_and_curved_ones_within_the_sagitta():
    """A straight step is admitted exactly when it stays inside (the samples, L / 200 apart, decide
    it where they keep farther than that inside, or reach outside); a curved one whenever its samples
    keep farther than twice its sagitta (plus half their spacing) from the boundary."""
    starts, ends, lengths, turns, samples = random_arcs(1500, 2)
    inside = decide(starts, ends, lengths, turns)
    least = exact_signed_distance(REGION, samples.reshape(-1, 2)).reshape(samples.shape[:2]).min(axis=1)
    straight = np.abs(turns) < 1e-12
    clear = (least > lengths / 200) | (least < -1e-6)
    assert np.array_equal(inside[straight & clear], least[straight & clear] > 0)
    sagitta = arc_sagitta_mm(lengths, turns)
    roomy = ~straight & (least > 2 * sagitta + lengths / 400)
    assert roomy.sum() > 250 and inside[roomy].all()


def test_the_sagitta_is_the_arc_bulge_beyond_its_chord():
    _, ends, lengths, turns, samples = random_arcs(500, 3)
    starts = samples[:, 0]
    chord = ends - starts
    norm = np.hypot(*chord.T)
    moving = norm > 1e-6
    rel = samples[moving] - starts[moving, None]
    unit = chord[moving] / norm[moving, None]
    offsets = np.abs(rel[..., 0] * unit[:, None, 1] - rel[..., 1] * unit[:, None, 0])
    assert np.allclose(offsets.max(axis=1), arc_sagitta_mm(lengths, turns)[moving], rtol=1e-4, atol=1e-9)
