"""The localization hub's per-frame cost on 1280 x 720 rendered frames, for 4 and 16 robots, one core.

    python3 bench/hub.py                    # 4 and 16 robots, 90 frames each, best of 3 passes
    python3 bench/hub.py --robots 16 --frames 120 --repeat 5 --json bench/results/hub.json

Frames are rendered first (robots moving 60 mm/s on a 500 x 500 mm sheet at 30 Hz, blur 0.8 px,
noise 4), then timed through `Hub.process` (detection, corner refinement, homography, pose) with
cv2.setNumThreads(1) and no links: full-frame detection on every frame, and the tracker (each marker
followed from its predicted corners, windows and a tile of the frame only for the lost; a sweep of
the tiles every 30 frames), also with one of the robots off the table. Prints, per case: the
detection rate, the time per frame (median, 95th percentile, max)
and the rate that allows, and the pose error against the renderer's truth. This shared machine's speed
drifts by a factor of 3 with its load (printed): each case is timed `--repeat` times over the same
frames and the pass with the lowest median is reported, with the thread's CPU time per frame beside
the wall time (what a core of its own would take).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ergoplan.hub import calibration as calib  # noqa: E402
from ergoplan.hub.markers import Detector  # noqa: E402
from ergoplan.hub.pose import Pose, wrap_rad  # noqa: E402
from ergoplan.hub.render import RobotLook, demo_renderer  # noqa: E402
from ergoplan.hub.run import Hub  # noqa: E402
from ergoplan.hub.sources import Frame  # noqa: E402
from ergoplan.hub.track import Tracker  # noqa: E402

RATE_HZ = 30.0
SPEED_MM_S = 60.0


def trajectories(n_robots: int, frames: int, width_mm: float, seed: int):
    """Each robot on a circle of its own (radius 20 mm: neighbours never touch) around a grid cell, 60 mm/s."""
    rng = np.random.default_rng(seed)
    cols = int(np.ceil(np.sqrt(n_robots)))
    cell = width_mm / cols
    out = []
    for k in range(frames):
        t = k / RATE_HZ
        poses = {}
        for i in range(n_robots):
            cx, cy = (i % cols + 0.5) * cell, (i // cols + 0.5) * cell
            a = t * SPEED_MM_S / 20.0 + i
            poses[i + 1] = Pose(cx + 20 * np.cos(a), cy + 20 * np.sin(a), float(wrap_rad(a + np.pi / 2)))
        out.append(poses)
    return out


class FullFrame:
    """Detection in the whole frame, every frame (the baseline)."""

    def __init__(self, detector):
        self.detector = detector
        self.full_frames = self.followed = 0

    def detect(self, gray):
        self.full_frames += 1
        return self.detector.detect(gray)


def case(n_robots: int, windows: bool, rendered, cal, label: str = "") -> dict:
    ids = list(range(1, n_robots + 1))
    tracker = Tracker(Detector(), ids) if windows else FullFrame(Detector())
    hub = Hub(cal, tracker, {rid: rid for rid in ids})
    err_mm, err_deg, times_ms, cpu_ms = [], [], [], []
    for k, (image, truth) in enumerate(rendered):
        t0, c0 = time.perf_counter(), time.thread_time()
        poses = hub.process(Frame(image, 0.0, k))
        times_ms.append((time.perf_counter() - t0) * 1000.0)
        cpu_ms.append((time.thread_time() - c0) * 1000.0)
        for rid, p in poses.items():
            q = truth[rid]
            err_mm.append(np.hypot(p.x_mm - q.x_mm, p.y_mm - q.y_mm))
            err_deg.append(np.degrees(abs(wrap_rad(p.heading_rad - q.heading_rad))))
    t = np.array(times_ms)
    found = sum(hub.found.values()) / (n_robots * len(rendered))
    return {"robots": n_robots, "tracker": label or ("tracked" if windows else "full frame"), "frames": len(rendered),
            "full_frame_searches": tracker.full_frames, "followed": tracker.followed,
            "detection_rate": round(found, 4), "ms_median": round(float(np.median(t)), 2),
            "ms_p95": round(float(np.percentile(t, 95)), 2), "ms_max": round(float(t.max()), 2),
            "rate_hz_median": round(1000.0 / float(np.median(t)), 1),
            "rate_hz_mean": round(1000.0 / float(t.mean()), 1),
            "cpu_ms_median": round(float(np.median(cpu_ms)), 2), "cpu_ms_mean": round(float(np.mean(cpu_ms)), 2),
            "error_mm_median": round(float(np.median(err_mm)), 3), "error_mm_max": round(float(np.max(err_mm)), 3),
            "error_deg_median": round(float(np.median(err_deg)), 3), "error_deg_max": round(float(np.max(err_deg)), 3)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", default="4,16")
    parser.add_argument("--frames", type=int, default=90)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    renderer = demo_renderer(500, 500, (1280, 720), 0.8, 4.0, seed=1)
    cal = calib.fit(Detector().detect(renderer.render({})), renderer.board, renderer.camera.image_size)
    results = []
    print(f"load average at start: {', '.join(f'{v:.1f}' for v in os.getloadavg())} (2 cores)", file=sys.stderr)
    for n in (int(v) for v in args.robots.split(",")):
        rendered = [(renderer.render({rid: (RobotLook(rid), p) for rid, p in truth.items()}), truth)
                    for truth in trajectories(n, args.frames, 500.0, n)]
        variants = [(False, rendered, ""), (True, rendered, "")]
        if n > 1:   # one robot off the table: the tracker keeps looking for it, a band per frame
            variants.append((True, [(image_without, truth) for image_without, truth in
                                    ((renderer.render({rid: (RobotLook(rid), p) for rid, p in t.items() if rid != n}),
                                      {rid: p for rid, p in t.items() if rid != n}) for _, t in rendered)],
                             "tracked, 1 absent"))
        for windows, frames, label in variants:
            r = min((case(n, windows, frames, cal, label) for _ in range(max(1, args.repeat))),
                    key=lambda c: c["ms_median"])
            results.append(r)
            print(f"{n:2d} robots, {r['tracker']:10s}: found {100 * r['detection_rate']:.1f} %, "
                  f"{r['ms_median']:.1f} ms/frame median (p95 {r['ms_p95']:.1f}, max {r['ms_max']:.1f}) = "
                  f"{r['rate_hz_median']:.0f} Hz (mean {r['rate_hz_mean']:.0f} Hz); CPU {r['cpu_ms_median']:.1f} ms "
                  f"median, {r['cpu_ms_mean']:.1f} mean = {1000 / r['cpu_ms_mean']:.0f} Hz on a core of its own; "
                  f"error median "
                  f"{r['error_mm_median']:.3f} mm, max {r['error_mm_max']:.3f} mm, "
                  f"{r['error_deg_median']:.3f} / {r['error_deg_max']:.3f} deg")
    print(f"load average at end: {', '.join(f'{v:.1f}' for v in os.getloadavg())}", file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps({"load_average": os.getloadavg(), "results": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
