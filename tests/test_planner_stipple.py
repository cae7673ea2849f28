"""The stipple planner: the dimple set against i.i.d. samples, spacing, region, wheel limits, the
firing grid, determinism and the input error when the budget does not fit the spacing."""

import json
import math
from types import SimpleNamespace
from itertools import combinations

import numpy as np
import pytest
import shapely
import yaml

from ergoplan.ergodic import FourierBasis, density_coefficients, ergodic_metric, point_coefficients
from ergoplan.planners.base import UNREACHED_DIMPLE, PlanningError, problem_from_polygons, wheel_speeds
from ergoplan.planners.stipple import NOT_PLANNED, StippleSettings, keep_apart, paced_shares, plan, target_grid
from ergoplan.planners.stipple.bands import serpentine, turn_angles_rad
from ergoplan.planners.stipple.drive import Detours, RestDriver, drive_robot, step_costs
from ergoplan.planners.stipple.fleet import drive_fleet
from ergoplan.planners.stipple.placement import place
from ergoplan.planners.stipple.smooth import SmoothDriver, SmoothSettings, WindowSolver, drive_smooth
from ergoplan.planners.stipple.split import assign
from ergoplan.planners.stipple.tour import nearest_neighbour, path_length_mm, two_opt, two_opt_turns

SQUARE = [[40, 40], [460, 40], [460, 460], [40, 460]]


def ring_density(n: int = 200) -> np.ndarray:
    """A sharp ring (dense) on a faint floor: edges a band-limited plan blurs."""
    c = (np.arange(n) + 0.5) * 500 / n
    r = np.hypot(*np.meshgrid(c - 250, c - 250))
    return np.where((r > 90) & (r < 150), 1.0, 0.05)


def iid_points(density: np.ndarray, count: int, rng, region) -> np.ndarray:
    """i.i.d. samples of the density, restricted to the region (rejection), on the same grid."""
    ny, nx = density.shape
    p = (density / density.sum()).ravel()
    out = []
    while sum(len(o) for o in out) < count:
        cells = rng.choice(len(p), size=count, p=p)
        iy, ix = np.divmod(cells, nx)
        pts = np.column_stack([(ix + rng.random(count)) * 500 / nx, (iy + rng.random(count)) * 500 / ny])
        out.append(pts[shapely.contains_xy(region, pts[:, 0], pts[:, 1])])
    return np.concatenate(out)[:count]


@pytest.fixture(scope="module")
def ring():
    density = ring_density()
    problem = problem_from_polygons(500, 500, SQUARE, density=density, K=16)
    return density, problem


def test_dimple_set_beats_iid_samples_of_the_same_size(ring):
    density, problem = ring
    count = 600
    points = place(density, problem.region, 500, 500, count, 0.17).points_mm
    for K in (16, 64):
        basis = FourierBasis(K, 500, 500)
        phi = density_coefficients(density * (shapely.contains_xy(problem.region, *np.meshgrid(
            (np.arange(200) + 0.5) * 2.5, (np.arange(200) + 0.5) * 2.5))), basis)
        stipple = ergodic_metric(point_coefficients(points, basis), phi, basis)
        rng = np.random.default_rng(5)
        iid = np.mean([ergodic_metric(point_coefficients(iid_points(density, count, rng, problem.region), basis),
                                      phi, basis) for _ in range(4)])
        assert stipple < iid / 10, (K, stipple, iid)


def test_minimum_spacing_holds_by_brute_force(ring):
    density, problem = ring
    points = place(density, problem.region, 500, 500, 150, 12.0).points_mm
    least = min(math.dist(a, b) for a, b in combinations(points.tolist(), 2))
    assert least >= 12.0 - 1e-9


def test_every_dimple_is_inside_the_region(ring):
    density, problem = ring
    points = place(density, problem.region, 500, 500, 800, 0.17, clearance_mm=1.5).points_mm
    distance = shapely.distance(shapely.points(points), problem.region.boundary)
    assert shapely.contains_xy(problem.region, points[:, 0], points[:, 1]).all()
    assert distance.min() >= 1.5 - 1e-9


def test_split_gives_equal_counts_and_tours_beat_nearest_neighbour():
    rng = np.random.default_rng(2)
    points = rng.uniform(50, 450, (403, 2))
    parts = assign(points, np.array([[60, 60], [440, 60], [440, 440], [60, 440.0]]))
    assert sorted(len(p) for p in parts) == [100, 101, 101, 101]
    assert np.array_equal(np.sort(np.concatenate(parts)), np.arange(403))
    pts = points[parts[0]]
    nn = nearest_neighbour(pts, np.array([60.0, 60.0]))
    opt = two_opt(pts, nn)
    assert sorted(opt.tolist()) == list(range(len(pts))) and opt[0] == nn[0]
    assert path_length_mm(pts, opt) < 0.95 * path_length_mm(pts, nn)


def test_parts_in_shares_keep_their_robots_and_follow_the_shares():
    rng = np.random.default_rng(2)
    points = rng.uniform(50, 450, (800, 2))
    starts = np.array([[60, 60], [440, 60], [440, 440], [60, 440.0]])
    equal = assign(points, starts)
    shares = [1.0, 2.0, 3.0, 2.0]
    parts = assign(points, starts, shares)
    assert np.array_equal(np.sort(np.concatenate(parts)), np.arange(800))
    for part, share in zip(parts, shares):
        assert abs(len(part) - 800 * share / sum(shares)) <= 2
    for i, (a, b) in enumerate(zip(equal, parts)):         # each robot keeps the cell nearest its start
        nearest = np.argmin(np.hypot(*(starts - points[b].mean(0)).T))
        assert nearest == i and len(np.intersect1d(a, b)) > 0.4 * len(a)


def test_paced_shares_would_have_the_robots_finish_together():
    """Robot 0 fired its 40 dimples by 50 s, robot 1 30 of its 40 by 60 s (so 80 s for all): 0.8 and
    0.5 dimples a second; parts in those shares take 2 x 40 / 1.3 dimples / their rates: the same time."""
    def drive(last_s, placed):
        dimples = np.zeros((placed, 3))
        dimples[-1, 0] = last_s
        return SimpleNamespace(trajectory=SimpleNamespace(dimples=dimples), placed=placed)
    parts = [np.arange(40), np.arange(40)]
    shares = paced_shares(parts, [drive(50.0, 40), drive(60.0, 30)], 120.0)
    assert np.allclose(shares, [0.8 / 0.65, 0.5 / 0.65])
    rates = np.array([0.8, 0.5])
    finish = 80 * shares / shares.sum() / rates
    assert finish[0] == pytest.approx(finish[1])


@pytest.fixture(scope="module", params=[True, False], ids=["lanes", "rest"])
def planned(request):
    problem = problem_from_polygons(500, 500, SQUARE, density=ring_density(), K=12, n_robots=2, duration_s=20.0,
                                    start_poses=[[150, 150, 0.0], [350, 350, math.pi]])
    return problem, plan(problem, settings=StippleSettings(lanes=request.param))


def test_wheel_limits_hold_on_every_record(planned):
    problem, result = planned
    robot = problem.robot
    for tr in result.trajectories:
        wheels = wheel_speeds(tr, robot)
        assert np.abs(wheels).max() <= robot.max_wheel_speed_mm_s + 1e-9
        from_rest = np.vstack([np.zeros((1, 2)), wheels])
        assert np.abs(np.diff(from_rest, axis=0)).max() / problem.timestep_s <= robot.max_accel_mm_s2 + 1e-9


def test_dimples_are_on_the_firing_grid_inside_and_apart(planned):
    problem, result = planned
    dimples = np.concatenate([tr.dimples for tr in result.trajectories])
    assert len(dimples) > 10
    n = dimples[:, 0] * problem.rate_hz
    assert np.allclose(n, np.round(n), atol=1e-6)
    assert shapely.contains_xy(problem.region, dimples[:, 1], dimples[:, 2]).all()
    for tr in result.trajectories:
        assert len(np.unique(np.round(tr.dimples[:, 0] * problem.rate_hz))) == len(tr.dimples)
    least = min(math.dist(a, b) for a, b in combinations(dimples[:, 1:3].tolist(), 2))
    assert least >= problem.min_dimple_spacing_mm
    centres = [tr.pose[:, :2] for tr in result.trajectories]
    assert np.hypot(*(centres[0] - centres[1]).T).min() >= problem.robot.diameter_mm


def test_a_spacing_the_region_cannot_hold_is_a_planning_error(ring):
    density, problem = ring
    with pytest.raises(PlanningError, match="cannot place"):
        place(density, problem.region, 500, 500, 500, 40.0)


STIPPLE_JOB = {
    "version": 1, "name": "stipple-short",
    "workpiece": {"width_mm": 500, "height_mm": 300},
    "target": {"gradient": {"direction_deg": 0, "low": 0.2, "high": 1.0}},
    "safe_region": {"polygon": [[20, 20], [480, 20], [480, 280], [20, 280]], "holes": [], "margin_mm": 2},
    "robots": {"count": 2, "start": [[80, 150, 0], [420, 150, 180]]},
    "dimpling": {"rate_hz": 3.9, "duration_s": 30},
    "plan": {"method": "stipple", "fourier_terms": 6, "timestep_s": 0.2, "horizon_s": 2.0, "execute_s": 1.0,
             "seed": 3},
}


def write_job(tmp_path, **acceptance):
    data = json.loads(json.dumps(STIPPLE_JOB))
    if acceptance:
        data["acceptance"] = acceptance
    path = tmp_path / "stipple.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_same_job_gives_byte_identical_files_and_verify_passes(tmp_path, cli):
    job = write_job(tmp_path)
    for name in ("a.plan", "b.plan"):
        result = cli("compile", job, "-o", tmp_path / name, "--quiet")
        assert result.code == 0, result.err
    a = {p.name: p.read_bytes() for p in (tmp_path / "a.plan").iterdir() if p.is_file()}
    b = {p.name: p.read_bytes() for p in (tmp_path / "b.plan").iterdir() if p.is_file()}
    assert a.keys() == b.keys()
    assert {k for k in a if a[k] != b[k]} <= {"build.json"}
    verdict = cli("verify", tmp_path / "a.plan", "--job", job, "--json")
    checks = {c["name"]: c for c in verdict.json()["checks"]}
    assert verdict.code == 0, [c["name"] for c in checks.values() if c["status"] == "FAIL"]
    spacing = checks["coverage.dimple-spacing"]["figure"]
    strict = cli("verify", tmp_path / "a.plan", "--job", job, "--json", "--min-dimple-spacing-mm", spacing * 1.01)
    failed = [c["name"] for c in strict.json()["checks"] if c["status"] == "FAIL"]
    assert strict.code == 1 and failed == ["coverage.dimple-spacing"]


def test_budget_that_cannot_keep_the_spacing_exits_2(tmp_path, cli):
    job = write_job(tmp_path, min_dimple_spacing_mm=60)
    result = cli("compile", job, "-o", tmp_path / "c.plan", "--quiet")
    assert result.code == 2
    assert "cannot place" in result.err


def test_serpentine_bands_turn_less_than_a_two_opt_tour():
    rng = np.random.default_rng(4)
    points = rng.uniform(50, 250, (300, 2))
    order = serpentine(points, np.array([40.0, 40.0]), 0.6)
    assert sorted(order.tolist()) == list(range(300))
    distance = np.hypot(*(points - [40, 40]).T)
    assert distance[order[0]] <= np.quantile(distance, 0.05)
    tour = two_opt(points, nearest_neighbour(points, np.array([40.0, 40.0])))
    assert np.median(turn_angles_rad(points[order])) < 0.6 * np.median(turn_angles_rad(points[tour]))


def exact_arc(pose, v, w, t):
    """Independent closed form of the unicycle arc (circle about the ICR, or a straight line)."""
    x, y, th = pose
    if abs(w) < 1e-12:
        return np.array([x + v * t * math.cos(th), y + v * t * math.sin(th), th])
    r = v / w
    return np.array([x + r * (math.sin(th + w * t) - math.sin(th)), y - r * (math.cos(th + w * t) - math.cos(th)),
                     th + w * t])


@pytest.fixture(scope="module")
def smooth_run():
    problem = problem_from_polygons(500, 500, SQUARE, density=ring_density(), K=12, n_robots=1, duration_s=30.0,
                                    start_poses=[[150, 150, 0.0]])
    rng = np.random.default_rng(7)
    xs = 160 + np.cumsum(rng.uniform(6, 11, 14))
    row = np.column_stack([xs, 150 + rng.uniform(-2, 2, 14)])
    points = np.vstack([row, row[::-1] + [0, 12]])
    return problem, points, drive_smooth(problem, 0, points, WindowSolver(problem, SmoothSettings()))


def test_smooth_drive_passes_each_dimple_at_a_firing_instant_within_the_wheel_limits(smooth_run):
    problem, points, drive = smooth_run
    tr, robot, dt = drive.trajectory, problem.robot, problem.timestep_s
    assert drive.placed == len(points) and np.array_equal(drive.order, np.arange(len(points)))
    n = tr.dimples[:, 0] * problem.rate_hz
    assert np.allclose(n, np.round(n), atol=1e-9) and np.all(np.diff(np.round(n)) >= 1)
    wheels = wheel_speeds(tr, robot)
    assert np.abs(wheels).max() <= robot.max_wheel_speed_mm_s + 1e-9
    from_rest = np.vstack([np.zeros((1, 2)), wheels])
    assert np.abs(np.diff(from_rest, axis=0)).max() / dt <= robot.max_accel_mm_s2 + 1e-9
    pose = np.array(problem.start_poses[0])
    poses = [pose]
    for v, w in zip(tr.speed_mm_s[:-1], tr.turn_rad_s[:-1]):
        poses.append(exact_arc(poses[-1], v, w, dt))
    poses = np.array(poses)
    assert np.abs(poses[:, :2] - tr.pose[:, :2]).max() < 1e-6
    for t, x, y in tr.dimples:
        k = int(math.floor(t / dt + 1e-9))
        at = exact_arc(poses[k], tr.speed_mm_s[k], tr.turn_rad_s[k], t - k * dt)
        assert math.dist(at[:2], (x, y)) < 1e-6
    assert np.abs(tr.dimples[:, 1:3] - points).max() < 1e-6
    assert shapely.contains_xy(problem.region, tr.pose[:, 0], tr.pose[:, 1]).all()


def test_smooth_drive_needs_fewer_periods_than_rest_to_rest(smooth_run):
    problem, points, drive = smooth_run
    rest = drive_robot(problem, 0, points)
    assert rest.placed == len(points)
    assert drive.trajectory.dimples[-1, 0] < 0.8 * rest.trajectory.dimples[-1, 0]


def test_placed_dimples_that_do_not_fit_are_reported_as_unreached(planned):
    """One placement of the whole budget (no refits): what the drive cannot fit in the duration is in the
    result's `unreached`, one dimple each, and the fired dimples plus those are the placement itself
    (placed here again, independently of the planner)."""
    problem = planned[0]
    result = plan(problem, settings=StippleSettings(fit_rounds=1, lanes=False))
    budget = int(problem.duration_s * problem.rate_hz) * problem.n_robots
    placed = place(target_grid(problem), problem.region, 500, 500, budget, problem.min_dimple_spacing_mm,
                   StippleSettings().clearance_mm).points_mm
    fired = np.concatenate([tr.dimples[:, 1:3] for tr in result.trajectories])
    left = np.array([u.start_mm for u in result.unreached])
    assert result.unreached_dimples == len(result.unreached) == budget - len(fired) > 0
    assert all(u.kind == UNREACHED_DIMPLE and u.start_mm == u.end_mm and u.length_mm == 0 and u.row is None
               and u.reason == NOT_PLANNED for u in result.unreached)
    assert result.unreached_rows == 0 and result.unreached_mm == 0
    together = np.vstack([fired, left])
    assert sorted(map(tuple, np.round(together, 6))) == sorted(map(tuple, np.round(placed, 6)))
    assert f"{len(left)} placed dimples do not fit" in " ".join(result.stats.notes)


def test_compile_json_counts_the_dimples_the_stipple_could_not_plan(tmp_path, cli, monkeypatch):
    """compile --json reports the planner's own unreached dimples (the same job planned here directly),
    in the same fields as the raster's rows; one placement, no refits, so some do not fit."""
    import functools

    import ergoplan.planners.stipple as stipple
    from ergoplan.density import compile_density
    from ergoplan.job import load_job
    from ergoplan.pipeline import build_problem

    one_placement = functools.partial(plan, settings=StippleSettings(fit_rounds=1, lanes=False))
    monkeypatch.setattr(stipple, "plan", one_placement)
    job_file = write_job(tmp_path)
    result = cli("compile", job_file, "-o", tmp_path / "a.plan", "--quiet", "--json", "--no-verify")
    assert result.code == 0, result.err
    job = load_job(job_file)
    planned = one_placement(build_problem(job, compile_density(job)))
    summary = result.json()
    assert summary["unreached_dimples"] == planned.unreached_dimples > 0
    assert summary["unreached_rows"] == 0 and summary["unreached_mm"] == 0
    assert summary["dimples"] == sum(len(tr.dimples) for tr in planned.trajectories)


def sampled_centres(problem, tr, per_step: int = 16) -> np.ndarray:
    """Centres (steps * per_step + 1, 2) along the exact arcs of a trajectory's held commands."""
    dt = problem.timestep_s
    out = [tr.pose[0, :2]]
    for k in range(len(tr.pose) - 1):
        for s in range(1, per_step + 1):
            out.append(exact_arc(tr.pose[k], tr.speed_mm_s[k], tr.turn_rad_s[k], dt * s / per_step)[:2])
    return np.array(out)


def least_centre_gap(problem, trajectories) -> float:
    centres = [sampled_centres(problem, tr) for tr in trajectories]
    return min(float(np.hypot(*(a - b).T).min()) for a, b in combinations(centres, 2))


@pytest.fixture(scope="module")
def crossing():
    """Two robots whose tours cross: robot 1's ends at the crossing, robot 2's runs through it."""
    problem = problem_from_polygons(500, 500, SQUARE, density=np.ones((50, 50)), K=6, n_robots=2, duration_s=60.0,
                                    start_poses=[[100, 250, 0.0], [250, 100, math.pi / 2]])
    tours = [np.column_stack([np.linspace(150, 250, 6), np.full(6, 250.0)]),
             np.column_stack([np.full(13, 250.0), np.linspace(130, 370, 13)])]
    return problem, tours


def test_crossing_tours_collide_when_driven_alone(crossing):
    problem, tours = crossing
    alone = [drive_robot(problem, i, tour).trajectory for i, tour in enumerate(tours)]
    assert least_centre_gap(problem, alone) < problem.robot.diameter_mm


@pytest.mark.parametrize("drive", ["rest", "smooth"])
def test_crossing_tours_keep_the_separation_when_driven_as_a_fleet(crossing, drive):
    problem, tours = crossing
    if drive == "rest":
        drivers = [RestDriver(problem, i, tour) for i, tour in enumerate(tours)]
    else:
        solver = WindowSolver(problem, SmoothSettings())
        drivers = [SmoothDriver(problem, i, tour, solver) for i, tour in enumerate(tours)]
    drives = drive_fleet(problem, drivers)
    trajectories = [d.trajectory for d in drives]
    assert least_centre_gap(problem, trajectories) >= problem.separation_mm - 1e-6
    assert min(d.placed for d in drives) >= 3         # each works until the other is in its way
    for d, tour in zip(drives, tours):
        assert np.abs(d.trajectory.dimples[:, 1:3] - tour[d.order]).max() < 1e-6


def test_a_standoff_is_broken_by_one_robot_making_way(crossing):
    """Robots 1 and 2 each stop short of the crossing, blocked by the other standing there (before: 3 of 6
    and 4 of 13 planned, both stuck till the end); the first to find itself blocked twice while the robot
    in its way stands still drives back to its start, so both tours are planned whole, apart at every
    1/16 of a step along the exact arcs."""
    problem, tours = crossing
    drives = drive_fleet(problem, [RestDriver(problem, i, tour) for i, tour in enumerate(tours)])
    assert [d.placed for d in drives] == [6, 13] and all(d.dropped == 0 for d in drives)
    for d, tour in zip(drives, tours):
        assert sorted(d.order.tolist()) == list(range(len(tour)))
        assert np.abs(d.trajectory.dimples[:, 1:3] - tour[d.order]).max() < 1e-6
    assert least_centre_gap(problem, [d.trajectory for d in drives]) >= problem.separation_mm - 1e-6
    starts = np.array(problem.start_poses)[:, :2]
    def made_way(gap_mm):                             # away, home again, then away once more
        home = np.flatnonzero(gap_mm < 1e-6)
        return any((gap_mm[:k] > 50).any() and (gap_mm[k:] > 50).any() for k in home)
    assert any(made_way(np.hypot(*(d.trajectory.pose[:, :2] - s).T)) for d, s in zip(drives, starts))


def test_tour_directions_are_chosen_for_the_fewest_close_records():
    """Three robots, two directions each: the choice is the combination with the fewest records at which
    two robots come within near_mm, counted here point by point over every combination, not the one
    whose single closest record is farthest (robot 1's direction 1 stays 90 mm from robot 0 throughout,
    direction 0 passes it once at 50 mm)."""
    rng = np.random.default_rng(3)

    def option(centres):
        return (None, SimpleNamespace(trajectory=SimpleNamespace(pose=np.column_stack([centres, np.zeros(len(centres))]))))
    still = np.zeros((12, 2))
    once = np.tile([500.0, 0.0], (12, 1))
    once[5] = [50.0, 0.0]
    options = [[option(still)], [option(once), option(np.tile([90.0, 0.0], (12, 1)))],
               [option(rng.uniform(-200, 200, (12, 2))), option(rng.uniform(-200, 200, (12, 2)))]]

    def close(choice):
        paths = [options[i][c][1].trajectory.pose[:, :2] for i, c in enumerate(choice)]
        return sum(math.dist(a[k], b[k]) < 100.0 for a, b in combinations(paths, 2) for k in range(12))
    everything = {(0, c1, c2): close((0, c1, c2)) for c1 in (0, 1) for c2 in (0, 1)}
    choice, count = keep_apart(options, 100.0)
    assert count == min(everything.values()) == everything[choice]
    assert choice[1] == 0


def test_a_tour_that_counts_turns_drives_through_sooner():
    problem = problem_from_polygons(500, 500, SQUARE, density=np.ones((50, 50)), K=6, n_robots=1, duration_s=120.0,
                                    start_poses=[[50, 50, 0.0]])
    rng = np.random.default_rng(1)
    points, start = rng.uniform(50, 250, (75, 2)), np.array([50.0, 50.0])
    tour = two_opt(points, nearest_neighbour(points, start))
    turn_cost, length_cost = step_costs(problem)
    turned = two_opt_turns(points, tour, start, turn_cost, length_cost)
    assert sorted(turned.tolist()) == list(range(75)) and turned[0] == tour[0]

    def cost(order):                                   # point by point: turns between lines, hops
        path = [start] + [points[k] for k in order]
        total = 0.0
        for u, v, w in zip(path, path[1:], path[2:]):
            angle = math.acos(np.clip(np.dot(v - u, w - v) / (np.linalg.norm(v - u) * np.linalg.norm(w - v)), -1, 1))
            total += float(turn_cost(min(angle, math.pi - angle)))
        return total + sum(float(length_cost(math.dist(v, w))) for v, w in zip(path[1:], path[2:]))
    assert cost(turned) < 0.95 * cost(tour)
    alone = [drive_robot(problem, 0, points[order]) for order in (tour, turned)]
    assert all(d.placed == 75 for d in alone)
    assert alone[1].trajectory.dimples[-1, 0] < 0.95 * alone[0].trajectory.dimples[-1, 0], [d.trajectory.dimples[-1, 0] for d in alone]


def test_a_dimple_behind_a_keep_out_is_reached_by_a_detour_inside_the_region():
    wall = [[200, 120], [300, 120], [300, 380], [200, 380]]
    problem = problem_from_polygons(500, 500, SQUARE, holes=[wall], density=np.ones((50, 50)), K=6,
                                    duration_s=60.0, start_poses=[[100, 250, 0.0]])
    tour = np.array([[150.0, 250.0], [350.0, 250.0], [350.0, 300.0]])
    chords_only = drive_robot(problem, 0, tour)
    assert chords_only.placed == 1                      # every chord from (150, 250) crosses the wall
    detoured = drive_robot(problem, 0, tour, Detours(problem))
    assert detoured.placed == 3 and detoured.dropped == 0
    assert np.abs(detoured.trajectory.dimples[:, 1:3] - tour[detoured.order]).max() < 1e-6
    centres = sampled_centres(problem, detoured.trajectory)
    assert shapely.contains_xy(problem.region, centres[:, 0], centres[:, 1]).all()
    wheels = wheel_speeds(detoured.trajectory, problem.robot)
    assert np.abs(wheels).max() <= problem.robot.max_wheel_speed_mm_s + 1e-9
    assert np.abs(np.diff(wheels, axis=0)).max() <= problem.robot.max_accel_mm_s2 * problem.timestep_s + 1e-9
