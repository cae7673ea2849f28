"""`ergoplan hub` and `ergoplan hub-calibrate`: the overhead camera that gives every robot its pose.

`hub-calibrate` writes the printable corner-marker board and fits the image -> workpiece homography to
a frame of it; `hub` detects each robot's marker in every frame and streams FIX messages (pose and the
frame's age) to each robot's link at the camera rate. Live statistics on stderr (a terminal only, not
with --quiet); --json prints a summary on stdout when the hub stops (--duration, end of the source,
Ctrl-C or SIGTERM).

OpenCV and the hub's modules are imported when a command runs: `ergoplan --help` does not load them.
"""

from __future__ import annotations

import dataclasses
import math
import signal
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from ..errors import InputError
from . import common
from . import options as opt
from .common import atomic_write_bytes, output_folder, output_path, print_json, show_progress
from .main import app

if TYPE_CHECKING:
    from ..hub.run import Summary

DEFAULT_DICTIONARY = "apriltag_36h11"   # ergoplan.hub.markers.DEFAULT_DICTIONARY (a test holds them equal)


def _pair(text: str, option: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"{option} {text!r}: expected X,Y in mm, e.g. 0,-10") from None
    return x, y


def _marker_map(robot_ids, options: list[str] | None, board, dictionary_name: str) -> dict[int, int]:
    from ..hub.markers import dictionary_size

    marker_of = {rid: rid for rid in robot_ids}
    for text in options or []:
        rid, sep, mid = text.partition("=")
        if not sep or not rid.strip().isdigit() or not mid.strip().isdigit():
            raise InputError(f"--marker {text!r}: expected ROBOT=MARKER, e.g. 3=17")
        if int(rid) not in marker_of:
            raise InputError(f"--marker {text!r}: robot {int(rid)} is not in the fleet")
        marker_of[int(rid)] = int(mid)
    size = dictionary_size(dictionary_name)
    seen: dict[int, int] = {}
    for rid, mid in marker_of.items():
        if not 0 <= mid < size:
            raise InputError(f"robot {rid}: marker {mid} is not in {dictionary_name} (ids 0..{size - 1}); "
                             "map it with --marker")
        if mid in board.markers:
            raise InputError(f"robot {rid}: marker {mid} is one of the board's corner markers "
                             f"{sorted(board.markers)}; map it with --marker ROBOT=MARKER")
        if mid in seen:
            raise InputError(f"robots {seen[mid]} and {rid} have the same marker {mid}")
        seen[mid] = rid
    return marker_of


def _stats_line(s: Summary) -> str:
    found = " ".join(f"{rid}:{100 * v:.0f}%" for rid, v in s.detection_rate.items())
    age = "-" if s.age_ms_median is None else f"{s.age_ms_median:.0f} ms (p95 {s.age_ms_p95:.0f})"
    return (f"hub: {s.frames} frames, {s.rate_hz:.1f} Hz, found {found}, detect {s.detect_ms_median:.1f} ms "
            f"(p95 {s.detect_ms_p95:.1f}), fix age {age}, links up {s.links_up}/{len(s.sent)}")


@app.command()
def hub(camera: str = typer.Option(..., "--camera", metavar="SRC",
                                   help="A camera index, a video file, a folder of frames, or synthetic[:k=v,...]."),
        robots_file: opt.RobotsFile = None,
        robot: opt.Robot = None,
        calibration_file: Path = typer.Option(None, "--calibration",
                                              help="The hub calibration from `ergoplan hub-calibrate` "
                                                   "(optional for synthetic sources: fitted to their board)."),
        intrinsics_file: Annotated[Path, opt.intrinsics("OpenCV camera calibration YAML (camera_matrix, "
                                                        "distortion_coefficients); overrides the calibration's.")]
        = None,
        rate_hz: float = typer.Option(30.0, "--rate-hz", help="Frames per second from files and the renderer."),
        marker: list[str] = typer.Option(None, "--marker", help="ROBOT=MARKER when a marker id is not the robot id."),
        marker_offset: str = typer.Option("0,0", "--marker-offset-mm",
                                          help="The marker centre in the robot frame, X,Y mm (x forward)."),
        marker_turn_deg: float = typer.Option(0.0, "--marker-turn-deg",
                                              help="The marker's top edge direction against the robot heading."),
        marker_size_mm: float = typer.Option(40.0, "--marker-size-mm", help="Robot marker side (synthetic source)."),
        duration_s: float = typer.Option(None, "--duration", help="Stop after this many seconds."),
        full_every: int = typer.Option(30, "--full-every", help="Search the whole frame every N frames."),
        threads: int = typer.Option(1, "--threads", help="OpenCV threads (1: the hub's loop on one core; "
                                                         "the tracker needs no more)."),
        capture_latency_ms: float = typer.Option(0.0, "--capture-latency-ms",
                                                 help="Exposure to delivery of a camera frame, added to every "
                                                      "fix's age."),
        json_output: Annotated[bool, opt.json_output("Print a JSON summary when the hub stops.")] = False,
        quiet: Annotated[bool, opt.quiet("No live statistics.")] = False) -> None:
    """Locate every robot's marker in each camera frame and stream its pose to it as FIX messages."""
    import cv2

    from ..hub import calibration as calib
    from ..hub.markers import Detector
    from ..hub.pose import MarkerMount
    from ..hub.run import Hub
    from ..hub.sources import open_source
    from ..hub.stream import FixStreamer
    from ..hub.track import Tracker
    from ..link import fleet

    if not 0 < rate_hz <= 240:
        raise InputError(f"--rate-hz must be in (0, 240], got {rate_hz:g}")
    if not 0 <= capture_latency_ms <= 1000:
        raise InputError(f"--capture-latency-ms must be in 0..1000, got {capture_latency_ms:g}")
    if duration_s is not None and not duration_s > 0:
        raise InputError(f"--duration must be positive, got {duration_s:g}")
    if not 1 <= threads <= 64:
        raise InputError(f"--threads must be in 1..64, got {threads}")
    mount = MarkerMount(_pair(marker_offset, "--marker-offset-mm"), math.radians(marker_turn_deg))
    addresses = fleet.robot_addresses(robot, robots_file)
    intrinsics = calib.load_intrinsics(intrinsics_file) if intrinsics_file else None
    cal = calib.load(calibration_file) if calibration_file else None
    if cal is not None:   # every input checked before a camera is opened
        marker_of = _marker_map(sorted(addresses), marker, cal.board, cal.board.dictionary)
    source, renderer = open_source(camera, rate_hz, sorted(addresses),
                                   {rid: rid for rid in addresses}, marker_size_mm, mount)
    if renderer is not None and cal is None:
        frame = renderer.render({})
        cal = calib.fit(Detector(renderer.board.dictionary).detect(frame), renderer.board,
                        renderer.camera.image_size, intrinsics)
        marker_of = _marker_map(sorted(addresses), marker, cal.board, cal.board.dictionary)
    if cal is None:
        raise InputError(f"--camera {camera}: give --calibration FILE (write one with `ergoplan hub-calibrate`)")
    if intrinsics is not None:
        cal = dataclasses.replace(cal, intrinsics=intrinsics)
    if renderer is not None:
        source.looks = {rid: dataclasses.replace(look, marker_id=marker_of[rid]) for rid, look in source.looks.items()}
    cv2.setNumThreads(threads)
    tracker = Tracker(Detector(cal.board.dictionary), marker_of.values(), full_every=full_every)
    streamer = FixStreamer(addresses)
    runner = Hub(cal, tracker, marker_of, mount, streamer, capture_latency_ms)
    live = show_progress(quiet)
    if not quiet:
        common.err_console.print(f"hub: {source.name}, calibration residual {cal.rms_mm:.3f} mm; streaming to "
                                 f"{len(addresses)} robots at up to {rate_hz:g} Hz", markup=False, soft_wrap=True)
    previous = {}
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            previous[sig] = signal.signal(sig, lambda *_: runner.stop())
        except ValueError:  # not the main thread (in-process test runners)
            pass

    def report(stats: Summary) -> None:
        common.err_console.print(_stats_line(stats), markup=False, soft_wrap=True)

    try:
        runner.run(source, duration_s, report if live else None)
    finally:
        streamer.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    summary = runner.summary()   # after the senders stopped: their last counts
    if json_output:
        print_json({"command": "hub", "camera": camera, "calibration_rms_mm": round(cal.rms_mm, 4),
                    "robots": {str(k): v for k, v in addresses.items()}, **summary.to_json()})
    elif not quiet:
        common.err_console.print(_stats_line(summary), markup=False, soft_wrap=True)


@app.command("hub-calibrate")
def hub_calibrate(frame: Path = typer.Option(None, "--frame", help="A camera image of the board on the workpiece."),
                  output: Annotated[Path, opt.output("Where to write the hub calibration (JSON).")] = None,
                  board_out: Path = typer.Option(None, "--board-out", help="Write the printable board here (PNG)."),
                  width_mm: float = typer.Option(500.0, "--width-mm", help="Workpiece width."),
                  height_mm: float = typer.Option(500.0, "--height-mm", help="Workpiece height."),
                  marker_size_mm: float = typer.Option(30.0, "--marker-size-mm", help="Corner marker side."),
                  px_per_mm: float = typer.Option(4.0, "--px-per-mm", help="Scale of the printable board."),
                  dictionary_name: str = typer.Option(DEFAULT_DICTIONARY, "--dictionary",
                                                      help="apriltag_36h11 or aruco_4x4_250, 5x5, 6x6."),
                  intrinsics_file: Annotated[Path, opt.intrinsics("OpenCV camera calibration YAML "
                                                                  "(lens distortion).")] = None,
                  markers_out: Path = typer.Option(None, "--markers-out",
                                                   help="Write each robot's marker to print here (marker-<id>.png)."),
                  ids: str = typer.Option("1,2,3,4", "--ids", help="Robot marker ids for --markers-out, e.g. 1,2,5."),
                  robot_marker_mm: float = typer.Option(40.0, "--robot-marker-mm",
                                                        help="Robot marker side for --markers-out."),
                  json_output: opt.Json = False,
                  quiet: Annotated[bool, opt.quiet("Print nothing but errors.")] = False) -> None:
    """Write the corner-marker board to print (--board-out) and/or fit the image -> workpiece homography
    to a frame of it (--frame, -o)."""
    import cv2

    from ..hub import calibration as calib
    from ..hub.markers import Detector, corner_board
    from ..hub.render import board_image

    if board_out is None and frame is None and markers_out is None:
        raise InputError("nothing to do: give --board-out PNG, --markers-out DIR, or --frame IMAGE -o FILE")
    if frame is not None and output is None:
        raise InputError("--frame needs --output FILE for the calibration")
    board = corner_board(width_mm, height_mm, marker_size_mm, dictionary_name=dictionary_name)
    intrinsics = calib.load_intrinsics(intrinsics_file) if intrinsics_file else None
    doc = {"command": "hub-calibrate", "board": board.to_json()}
    if frame is not None:
        output = output_path(output)
        if not Path(frame).is_file() and Path(frame) != board_out:
            raise InputError(f"--frame {frame}: no such image")
    if board_out is not None:
        board_out = output_path(board_out)
        _, png = cv2.imencode(".png", board_image(board, px_per_mm))
        atomic_write_bytes(board_out, png.tobytes())
        doc["board_png"] = str(board_out)
        doc["board_px_per_mm"] = px_per_mm
    if markers_out is not None:
        doc["markers"] = _write_markers(output_folder(markers_out), ids, board, robot_marker_mm, px_per_mm)
    if frame is not None:
        image = cv2.imread(str(frame), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise InputError(f"--frame {frame}: not a readable image")
        h, w = image.shape
        cal = calib.fit(Detector(board.dictionary).detect(image), board, (w, h), intrinsics)
        calib.save(output, cal)
        doc.update({"calibration": str(output), "rms_mm": round(cal.rms_mm, 4), "markers_used": cal.markers_used,
                    "image_size": [w, h]})
    if json_output:
        print_json(doc)
    elif not quiet:
        if board_out is not None:
            common.err_console.print(f"board: {board_out} ({width_mm:g} x {height_mm:g} mm at {px_per_mm:g} px/mm, "
                                     f"corner markers {sorted(board.markers)})", markup=False)
        if frame is not None:
            common.err_console.print(f"calibration: {output} (fit residual {doc['rms_mm']:.3f} mm over "
                                     f"{doc['markers_used']} markers)", markup=False)


def _write_markers(folder: Path, ids_text: str, board, side_mm: float, px_per_mm: float) -> list[str]:
    import cv2

    from ..hub.markers import dictionary_size
    from ..hub.render import marker_image

    try:
        ids = sorted({int(v) for v in ids_text.split(",") if v.strip()})
    except ValueError:
        raise InputError(f"--ids {ids_text!r}: expected marker ids separated by commas, e.g. 1,2,3") from None
    size = dictionary_size(board.dictionary)
    for marker_id in ids:
        if not 0 <= marker_id < size or marker_id in board.markers:
            raise InputError(f"--ids: marker {marker_id} is not a robot marker of {board.dictionary} "
                             f"(0..{size - 1}, not the corner markers {sorted(board.markers)})")
    names = []
    for marker_id in ids:
        _, png = cv2.imencode(".png", marker_image(board.dictionary, marker_id, side_mm, px_per_mm))
        atomic_write_bytes(folder / f"marker-{marker_id}.png", png.tobytes())
        names.append(f"marker-{marker_id}.png")
    return names
