"""The localization hub against the renderer's ground truth and analytic homographies.

Poses: robots drawn at random poses on 1280 x 720 frames (perspective, blur, noise) are located to
within 0.5 mm and 0.5 degrees; the homography fitted to the board's markers equals the renderer's
own projection; lens distortion from an OpenCV calibration file is undone. CLI: the board, the
calibration file, FIX messages on a loopback link, and one-line errors (exit 2) for bad input.
"""

import json
import socket
import struct
import threading
import time

import cv2
import numpy as np
import pytest

from ergofw import protocol as P
from ergoplan.hub import calibration as calib
from ergoplan.hub.markers import Detector, corner_board
from ergoplan.hub.pose import MarkerMount, Pose, robot_pose, wrap_rad
from ergoplan.hub.render import RobotLook, demo_renderer
from ergoplan.hub.track import Tracker

cv2.setNumThreads(1)


def random_poses(rng, ids, width_mm, height_mm, spacing_mm=110.0):
    """Non-overlapping robots: one per cell of a grid, jittered, any heading."""
    cols = int(width_mm // spacing_mm)
    cells = rng.permutation(cols * int(height_mm // spacing_mm))[:len(ids)]
    out = {}
    for rid, cell in zip(ids, cells):
        cx = (cell % cols + 0.5) * width_mm / cols
        cy = (cell // cols + 0.5) * height_mm / int(height_mm // spacing_mm)
        out[rid] = Pose(cx + rng.uniform(-12, 12), cy + rng.uniform(-12, 12), rng.uniform(-np.pi, np.pi))
    return out


def pose_errors(renderer, calibration, frames, ids, rng, mount=MarkerMount()):
    """(position errors mm, heading errors deg, missed) over frames of robots at random poses."""
    detector = Detector()
    err_mm, err_deg, missed = [], [], 0
    w, h = renderer.board.width_mm, renderer.board.height_mm
    for _ in range(frames):
        truth = random_poses(rng, ids, w, h)
        image = renderer.render({rid: (RobotLook(rid, mount=mount), p) for rid, p in truth.items()})
        found = detector.detect(image)
        for rid, p in truth.items():
            if rid not in found:
                missed += 1
                continue
            q = robot_pose(found[rid], calibration, mount)
            err_mm.append(np.hypot(q.x_mm - p.x_mm, q.y_mm - p.y_mm))
            err_deg.append(np.degrees(abs(wrap_rad(q.heading_rad - p.heading_rad))))
    return np.array(err_mm), np.array(err_deg), missed


def fitted(renderer, intrinsics=None):
    image = renderer.render({})
    return calib.fit(Detector().detect(image), renderer.board, renderer.camera.image_size, intrinsics)


@pytest.mark.parametrize("blur_px, noise", [(0.8, 4.0), (1.3, 8.0)])
def test_rendered_poses_are_within_half_a_millimetre_and_half_a_degree(blur_px, noise):
    # 500 x 500 mm sheet on 1280 x 720: 1.35 px/mm, a 40 mm marker is 54 px (6.8 px per cell)
    renderer = demo_renderer(500, 500, blur_sigma_px=blur_px, noise_level=noise, seed=3)
    cal = fitted(renderer)
    err_mm, err_deg, missed = pose_errors(renderer, cal, 12, list(range(1, 13)), np.random.default_rng(7))
    print(f"\nblur {blur_px} px, noise {noise}: {len(err_mm)} poses, {missed} missed; position median "
          f"{np.median(err_mm):.3f} max {err_mm.max():.3f} mm; heading median {np.median(err_deg):.3f} "
          f"max {err_deg.max():.3f} deg")
    assert missed == 0
    assert err_mm.max() < 0.5 and err_deg.max() < 0.5
    assert np.median(err_mm) < 0.15 and np.median(err_deg) < 0.1


def test_marker_offset_and_turn_are_undone():
    renderer = demo_renderer(500, 500, seed=4)
    mount = MarkerMount((12.0, -6.0), np.pi / 2)   # marker ahead and right of the centre, turned left
    err_mm, err_deg, missed = pose_errors(renderer, fitted(renderer), 4, list(range(1, 9)),
                                          np.random.default_rng(2), mount)
    assert missed == 0 and err_mm.max() < 0.5 and err_deg.max() < 0.5


def test_the_fitted_homography_is_the_renderers_projection():
    renderer = demo_renderer(500, 500, seed=5)
    cal = fitted(renderer)
    grid = np.stack(np.meshgrid(np.linspace(0, 500, 11), np.linspace(0, 500, 11)), -1).reshape(-1, 2)
    mapped = calib.apply_homography(cal.homography, renderer.camera.project_mm(grid))
    assert np.abs(mapped - grid).max() < 0.25   # over the whole sheet, corners far outside the markers
    assert cal.markers_used == 4 and cal.rms_mm < 0.1


def test_fit_recovers_an_exact_homography_from_exact_corners():
    board = corner_board(400, 300, 30)
    h_true = np.array([[1.9, 0.12, 40.0], [-0.05, -2.1, 700.0], [1e-4, -2e-4, 1.0]])  # mm -> px
    corners = {i: calib.apply_homography(h_true, board.corners_mm(i)) for i in board.markers}
    cal = calib.fit(corners, board, (1280, 720))
    inv = np.linalg.inv(h_true)
    assert np.allclose(cal.homography, inv / inv[2, 2], atol=1e-9)
    assert cal.rms_mm < 1e-4   # cv2.findHomography refines in single precision


def test_lens_distortion_is_undone_from_an_opencv_calibration_file(tmp_path):
    distortion = [-0.22, 0.06, 0.0, 0.0, 0.0]
    renderer = demo_renderer(500, 500, seed=6, distortion=distortion)
    path = tmp_path / "camera.yaml"
    calib.write_intrinsics(path, renderer.camera.intrinsics)
    assert "camera_matrix" in path.read_text()
    intrinsics = calib.load_intrinsics(path)
    assert np.allclose(intrinsics.distortion, distortion)
    ids = list(range(1, 9))
    with_lens = pose_errors(renderer, fitted(renderer, intrinsics), 4, ids, np.random.default_rng(1))
    without = pose_errors(renderer, fitted(renderer), 4, ids, np.random.default_rng(1))
    assert with_lens[2] == 0 and with_lens[0].max() < 0.5 and with_lens[1].max() < 0.5
    assert without[0].max() > 2.0   # the same frames, read as if the lens were perfect


@pytest.mark.parametrize("follow", [True, False])
def test_the_tracker_finds_what_the_full_frame_finds(follow):
    """Followed markers (predicted, refined, their cells read) and markers found in windows are as
    close to the truth as markers found in the whole frame."""
    renderer = demo_renderer(500, 500, seed=8)
    rng = np.random.default_rng(3)
    ids = list(range(1, 5))
    truth = random_poses(rng, ids, 500, 500)
    tracker = Tracker(Detector(), ids, full_every=100, follow=follow)
    for k in range(5):   # moves of 2 mm (2.7 px) and 2 degrees between frames: 60 mm/s at 30 Hz
        truth = {rid: Pose(p.x_mm + 1.6, p.y_mm - 1.2, p.heading_rad + 0.035) for rid, p in truth.items()}
        image = renderer.render({rid: (RobotLook(rid), p) for rid, p in truth.items()})
        tracked = tracker.detect(image)
        full = Detector().detect(image)
        assert set(tracked) == set(ids)
        for rid in ids:
            exact = renderer.camera.project_mm(renderer.marker_corners_mm(RobotLook(rid), truth[rid]))
            assert np.abs(tracked[rid] - exact).max() < 0.3 and np.abs(full[rid] - exact).max() < 0.3
            if not follow:   # the same detection; refinement rounds end when every marker in the call settles
                assert np.abs(tracked[rid] - full[rid]).max() < 0.05
    assert tracker.full_frames == 1 and tracker.tile_searches == 0   # the first frame only
    # without a velocity yet (the second frame) a 2.7 px jump can defeat following: a window finds those
    assert tracker.followed + tracker.window_searches == 16
    assert tracker.followed >= (12 if follow else 0)


# ------------------------------------------------------------------ CLI

def test_board_png_is_at_scale_and_calibrates_exactly(cli, tmp_path):
    png, cal_file = tmp_path / "board.png", tmp_path / "hub.json"
    result = cli("hub-calibrate", "--board-out", png, "--width-mm", 300, "--height-mm", 200,
                 "--px-per-mm", 3, "--frame", png, "-o", cal_file, "--json")
    assert result.code == 0, result.err
    image = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    assert image.shape == (600, 900)
    cal = calib.load(cal_file)
    # a pixel centre (u, v) of the printed board is workpiece ((u + 0.5) / 3, 200 - (v + 0.5) / 3)
    px = np.array([[0.0, 0.0], [899.0, 599.0], [450.0, 300.0]])
    expect = np.column_stack([(px[:, 0] + 0.5) / 3, 200 - (px[:, 1] + 0.5) / 3])
    assert np.abs(cal.to_mm(px) - expect).max() < 0.05
    assert result.json()["markers_used"] == 4 and not list(tmp_path.glob(".*"))


def test_calibration_from_a_rendered_frame(cli, tmp_path):
    renderer = demo_renderer(500, 500, seed=9)
    frame = tmp_path / "frame.png"
    cv2.imwrite(str(frame), renderer.render({}))
    out = tmp_path / "hub.json"
    result = cli("hub-calibrate", "--frame", frame, "-o", out, "--width-mm", 500, "--height-mm", 500, "--json")
    assert result.code == 0, result.err
    cal = calib.load(out)
    grid = np.array([[50.0, 50.0], [250.0, 250.0], [450.0, 100.0]])
    assert np.abs(cal.to_mm(renderer.camera.project_mm(grid)) - grid).max() < 0.2
    assert json.loads(out.read_text())["format"] == calib.FORMAT


class FixRecorder:
    """A loopback robot stand-in that records the FIX messages it receives; it serves one connection
    after another, and `drop_after` closes each connection after that many fixes."""

    def __init__(self, drop_after: int | None = None):
        self.server = socket.create_server(("127.0.0.1", 0))
        self.server.settimeout(10.0)
        self.port = self.server.getsockname()[1]
        self.drop_after = drop_after
        self.fixes = []
        self.connections = 0
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        while True:
            try:
                conn, _ = self.server.accept()
            except OSError:
                return
            self.connections += 1
            conn.settimeout(10.0)
            decoder = P.FrameDecoder()
            got = 0
            with conn:
                while self.drop_after is None or got < self.drop_after:
                    try:
                        data = conn.recv(4096)
                    except OSError:
                        break
                    if not data:
                        break
                    for msg_id, payload in decoder.feed(data):
                        if msg_id == P.FIX:
                            self.fixes.append(P.decode_fix(payload))
                            got += 1

    def close(self):
        self.server.close()
        self.thread.join(5.0)


def test_each_robot_gets_its_own_pose():
    from ergoplan.hub.run import Hub
    from ergoplan.hub.sources import Frame
    from ergoplan.hub.stream import FixStreamer

    renderer = demo_renderer(500, 500, seed=13)
    poses = {1: Pose(120.0, 130.0, 0.5), 2: Pose(380.0, 360.0, -2.0)}
    recorders = {1: FixRecorder(), 2: FixRecorder()}
    streamer = FixStreamer({rid: f"socket://127.0.0.1:{r.port}" for rid, r in recorders.items()})
    hub = Hub(fitted(renderer), Tracker(Detector(), [1, 2]), {1: 1, 2: 2}, streamer=streamer)
    image = renderer.render({rid: (RobotLook(rid), p) for rid, p in poses.items()})
    try:
        for k in range(5):
            hub.process(Frame(image, time.monotonic(), k))
            time.sleep(0.05)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and min(len(r.fixes) for r in recorders.values()) < 3:
            time.sleep(0.05)
    finally:
        streamer.close()
        for r in recorders.values():
            r.close()
    for rid, r in recorders.items():
        assert len(r.fixes) >= 3
        for x, y, th, _ in r.fixes:
            assert np.hypot(x - poses[rid].x_mm, y - poses[rid].y_mm) < 0.5


def test_a_dropped_link_is_reopened():
    from ergoplan.hub.stream import FixStreamer

    recorder = FixRecorder(drop_after=3)
    streamer = FixStreamer({1: f"socket://127.0.0.1:{recorder.port}"}, reconnect_s=0.2)
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and len(recorder.fixes) < 9:
            streamer.send(1, Pose(10.0, 20.0, 0.5), time.monotonic())
            time.sleep(0.02)
    finally:
        streamer.close()
        recorder.close()
    assert len(recorder.fixes) >= 9 and recorder.connections >= 3
    assert streamer.feeds[1].stats.failures >= 2     # the writes that found the link gone


@pytest.mark.parametrize("kind", ["folder", "video"])
def test_hub_streams_fixes_of_a_folder_of_frames_or_a_video(cli, tmp_path, kind):
    renderer = demo_renderer(500, 500, seed=10)
    cal_path = tmp_path / "hub.json"
    calib.save(cal_path, fitted(renderer))
    frames = tmp_path / "frames"
    frames.mkdir()
    truths = []
    images = []
    for k in range(10):
        pose = Pose(200.0 + 5 * k, 150.0 + 2 * k, 0.1 * k)
        truths.append(pose)
        images.append(renderer.render({3: (RobotLook(3), pose)}))
    if kind == "folder":
        for k, image in enumerate(images):
            cv2.imwrite(str(frames / f"{k:03d}.png"), image)
    else:   # motion JPEG at high quality: its artefacts are part of the test
        frames = tmp_path / "run.avi"
        writer = cv2.VideoWriter(str(frames), cv2.VideoWriter_fourcc(*"MJPG"), 10, (1280, 720), isColor=False)
        writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 95)
        for image in images:
            writer.write(image)
        writer.release()
    recorder = FixRecorder()
    try:
        result = cli("hub", "--camera", frames, "--robot", f"3=socket://127.0.0.1:{recorder.port}",
                     "--calibration", cal_path, "--rate-hz", 10, "--capture-latency-ms", 120, "--json")
    finally:
        time.sleep(0.2)
        recorder.close()
    assert result.code == 0, result.err
    summary = result.json()
    assert summary["frames"] == 10 and summary["detection_rate"]["3"] == 1.0
    got = recorder.fixes
    assert len(got) >= 5 and summary["fixes_sent"]["3"] == len(got)
    for x, y, th, age_ms in got:   # each fix is one of the frames' poses, in float32
        k = int(np.argmin([np.hypot(x - t.x_mm, y - t.y_mm) for t in truths]))
        assert np.hypot(x - truths[k].x_mm, y - truths[k].y_mm) < 0.5
        assert abs(wrap_rad(th - truths[k].heading_rad)) < np.radians(0.5)
        assert 120 <= age_ms < 2000   # the capture latency, then detection and the send


def test_fix_frames_decode_as_the_firmware_reads_them():
    payload = P.encode_fix(123.25, 45.5, -1.25, 37)
    assert struct.unpack("<fffH", payload) == (123.25, 45.5, -1.25, 37)


@pytest.mark.parametrize("args, message", [
    (["--camera", "nosuch-camera"], "--camera nosuch-camera: unknown source"),
    (["--camera", "synthetic:blur=x"], "blur='x' is not a valid value"),
    (["--camera", "synthetic", "--calibration", "CAL"], "not a hub calibration"),
    (["--camera", "synthetic", "--calibration", "MISSING"], "cannot read the hub calibration"),
    (["--camera", "synthetic", "--intrinsics", "CAL"], "not an OpenCV calibration file"),
    (["--camera", "synthetic", "--marker", "1=586"], "one of the board's corner markers"),
    (["--camera", "synthetic", "--rate-hz", "0"], "--rate-hz must be in"),
])
def test_bad_input_is_a_one_line_error_exit_2(cli, tmp_path, args, message):
    bad = tmp_path / "bad.yaml"
    bad.write_text("this: is not a calibration\n")
    args = [str(bad) if a == "CAL" else str(tmp_path / "missing.json") if a == "MISSING" else a for a in args]
    result = cli("hub", *args, "--robot", "1=socket://127.0.0.1:9", "--duration", "1")
    assert result.code == 2, result.err
    lines = result.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ergoplan: ") and message in lines[0], result.err


def test_calibrate_needs_the_board_in_the_frame(cli, tmp_path):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((720, 1280), 128, np.uint8))
    result = cli("hub-calibrate", "--frame", blank, "-o", tmp_path / "c.json")
    assert result.code == 2 and "corner markers" in result.err and not (tmp_path / "c.json").exists()
    assert cli("hub-calibrate", "--frame", tmp_path / "none.png", "-o", tmp_path / "c.json").code == 2


def test_quiet_prints_nothing_and_a_pipe_gets_no_live_lines(cli):
    args = ["hub", "--camera", "synthetic:width=300,height=300", "--robot", "1=socket://127.0.0.1:9",
            "--duration", "1.5", "--rate-hz", "10"]
    quiet = cli(*args, "--quiet")
    assert quiet.code == 0 and quiet.out == "" and quiet.err == ""
    piped = cli(*args)   # the test runner's stderr is not a terminal
    lines = piped.err.strip().splitlines()
    assert piped.code == 0 and len(lines) == 2, piped.err
    assert "streaming to 1 robots" in lines[0] and lines[1].startswith("hub: ") and "found 1:" in lines[1]


def test_robot_markers_print_at_scale(cli, tmp_path):
    result = cli("hub-calibrate", "--markers-out", tmp_path / "m", "--ids", "2,7", "--robot-marker-mm", 40,
                 "--px-per-mm", 4, "--json")
    assert result.code == 0, result.err
    assert result.json()["markers"] == ["marker-2.png", "marker-7.png"]
    image = cv2.imread(str(tmp_path / "m" / "marker-7.png"), cv2.IMREAD_GRAYSCALE)
    assert image.shape == (200, 200)   # 40 mm and a 5 mm margin each side, at 4 px/mm
    found = Detector().detect(cv2.copyMakeBorder(image, 30, 30, 30, 30, cv2.BORDER_CONSTANT, value=255))
    side = np.linalg.norm(found[7][1] - found[7][0])
    assert set(found) == {7} and abs(side - 160) < 0.05
    assert cli("hub-calibrate", "--markers-out", tmp_path / "m", "--ids", "586").code == 2   # a corner marker


def test_frames_of_another_size_than_the_calibration_are_refused(cli, tmp_path):
    renderer = demo_renderer(500, 500, seed=11)
    calib.save(tmp_path / "hub.json", fitted(renderer))
    (tmp_path / "small").mkdir()
    cv2.imwrite(str(tmp_path / "small" / "0.png"), np.full((480, 640), 128, np.uint8))
    result = cli("hub", "--camera", tmp_path / "small", "--calibration", tmp_path / "hub.json",
                 "--robot", "1=socket://127.0.0.1:9", "--quiet")
    assert result.code == 2 and "640 x 480 frames, the calibration is for 1280 x 720" in result.err


def test_robots_put_down_later_are_found_within_a_sweep_of_the_tiles():
    """Robot 2 is expected but absent at first: searched for a tile per frame over the last 12 frames of
    each 30; robot 3 vanishes for a moment and is searched for on every frame until found again."""
    renderer = demo_renderer(500, 500, seed=12)
    poses = {1: Pose(120.0, 120.0, 0.2), 2: Pose(380.0, 400.0, -1.0), 3: Pose(400.0, 120.0, 2.0)}
    tracker = Tracker(Detector(), [1, 2, 3], full_every=30, tiles=(4, 3))

    def frame(ids):
        return renderer.render({rid: (RobotLook(rid), poses[rid]) for rid in ids})

    assert set(tracker.detect(frame([1, 3]))) == {1, 3} and tracker.full_frames == 1
    found_2 = None
    for k in range(2, 31):
        found = tracker.detect(frame([1, 2, 3]))
        if 2 in found:
            found_2 = k
            break
    assert found_2 is not None and 18 <= found_2 <= 30   # within the period's sweep of the 12 tiles
    searches = tracker.tile_searches
    for _ in range(3):
        assert set(tracker.detect(frame([1, 2]))) == {1, 2}
    assert tracker.tile_searches - searches == 3          # robot 3 just vanished: a tile every frame
    for k in range(12):
        if 3 in tracker.detect(frame([1, 2, 3])):
            break
    assert k < 12 and tracker.full_frames == 1
    exact = renderer.camera.project_mm(renderer.marker_corners_mm(RobotLook(2), poses[2]))
    assert np.abs(tracker.last[2] - exact).max() < 0.3


def test_a_mapped_marker_drives_its_robot(cli):
    recorder = FixRecorder()
    try:
        result = cli("hub", "--camera", "synthetic:width=300,height=300", "--robot",
                     f"1=socket://127.0.0.1:{recorder.port}", "--marker", "1=7", "--duration", 1.5,
                     "--rate-hz", 10, "--json")
    finally:
        time.sleep(0.2)
        recorder.close()
    assert result.code == 0, result.err
    summary = result.json()
    assert summary["detection_rate"]["1"] == 1.0 and summary["truth_error_mm"]["max"] < 0.5
    assert len(recorder.fixes) >= 5


def test_calibrate_through_a_distorting_lens(cli, tmp_path):
    renderer = demo_renderer(500, 500, seed=14, distortion=[-0.22, 0.06, 0.0, 0.0, 0.0])
    lens, frame, out = tmp_path / "camera.yaml", tmp_path / "frame.png", tmp_path / "hub.json"
    calib.write_intrinsics(lens, renderer.camera.intrinsics)
    cv2.imwrite(str(frame), renderer.render({}))
    result = cli("hub-calibrate", "--frame", frame, "-o", out, "--intrinsics", lens, "--json")
    assert result.code == 0, result.err
    cal = calib.load(out)
    assert cal.intrinsics is not None and np.allclose(cal.intrinsics.distortion, [-0.22, 0.06, 0, 0, 0])
    grid = np.array([[60.0, 60.0], [250.0, 250.0], [440.0, 90.0], [90.0, 440.0]])
    assert np.abs(cal.to_mm(renderer.camera.project_mm(grid)) - grid).max() < 0.25
