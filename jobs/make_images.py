"""Draw the target images of the example jobs and write them beside this file.

    python3 jobs/make_images.py

Writes club.png and dog.png: 512 x 512, 8-bit grayscale, white background, dark = dense.
The drawing is deterministic (no randomness): shapes are rasterised as masks at 4x the output
size and averaged down, so edges are anti-aliased and the output is the same on every run.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

SIZE = 512  # output size in pixels (square)
SS = 4  # supersampling factor
HERE = Path(__file__).resolve().parent

# pixel-centre coordinates of the supersampled grid, in output pixels
_c = (np.arange(SIZE * SS) + 0.5) / SS
X, Y = np.meshgrid(_c, _c)


def circle(cx: float, cy: float, r: float) -> np.ndarray:
    return (X - cx) ** 2 + (Y - cy) ** 2 <= r * r


def ellipse(cx: float, cy: float, rx: float, ry: float, angle_deg: float = 0.0) -> np.ndarray:
    a = np.deg2rad(angle_deg)
    u = (X - cx) * np.cos(a) + (Y - cy) * np.sin(a)
    v = -(X - cx) * np.sin(a) + (Y - cy) * np.cos(a)
    return (u / rx) ** 2 + (v / ry) ** 2 <= 1.0


def capsule(x0: float, y0: float, x1: float, y1: float, r: float) -> np.ndarray:
    """Points within r of the segment (x0, y0)-(x1, y1): a sausage-shaped balloon."""
    dx, dy = x1 - x0, y1 - y0
    t = np.clip(((X - x0) * dx + (Y - y0) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
    return (X - x0 - t * dx) ** 2 + (Y - y0 - t * dy) ** 2 <= r * r


def polygon(points: list[tuple[float, float]]) -> np.ndarray:
    m = np.zeros((SIZE * SS, SIZE * SS), np.uint8)
    pts = np.round(np.asarray(points) * SS - 0.5).astype(np.int32)
    cv2.fillPoly(m, [pts], 1)
    return m.astype(bool)


def render(parts: list[tuple[np.ndarray, int]]) -> np.ndarray:
    """Composite (mask, grey level) parts on white; where parts overlap the darkest wins."""
    img = np.full((SIZE * SS, SIZE * SS), 255.0)
    for mask, level in parts:
        img = np.where(mask, np.minimum(img, level), img)
    small = cv2.resize(img, (SIZE, SIZE), interpolation=cv2.INTER_AREA)
    return np.clip(np.round(small), 0, 255).astype(np.uint8)


def club() -> np.ndarray:
    r = 88.0
    top, left, right = (256.0, 150.0), (158.0, 290.0), (354.0, 290.0)
    lobes = circle(*top, r) | circle(*left, r) | circle(*right, r)
    # fill the gap between the three lobes
    core = polygon([top, left, right]) | circle(256.0, 255.0, 60.0)
    # flared stem: narrow at the lobes, concave sides widening to a flat foot
    ys = np.linspace(300.0, 450.0, 31)
    s = (ys - ys[0]) / (ys[-1] - ys[0])
    half = 14.0 + 66.0 * s**2.2
    stem = polygon(list(zip(256.0 - half, ys)) + list(zip(256.0 + half[::-1], ys[::-1])))
    return render([(lobes | core | stem, 0)])


def dog() -> np.ndarray:
    """A balloon dog facing left, each balloon a capsule or ellipse with its own grey level."""
    legs = 120  # lighter: legs get less attention than the body
    parts = [
        # legs: four separate balloons, splayed front and back
        (capsule(210, 280, 172, 418, 21), legs),
        (capsule(238, 280, 250, 424, 21), legs),
        (capsule(318, 280, 306, 424, 21), legs),
        (capsule(345, 280, 384, 418, 21), legs),
        # paws: small round bubbles at the feet, a touch darker
        (circle(170, 424, 19), 90),
        (circle(251, 430, 19), 90),
        (circle(305, 430, 19), 90),
        (circle(386, 424, 19), 90),
        # tail: one long balloon up and back, with a tip bubble
        (capsule(355, 245, 415, 150, 19), 80),
        (circle(420, 138, 17), 55),
        # body: the darkest balloon
        (capsule(220, 258, 340, 258, 42), 0),
        # neck
        (capsule(212, 238, 172, 160, 30), 40),
        # head, snout and nose
        (circle(168, 140, 34), 20),
        (capsule(155, 150, 95, 172, 25), 65),
        (circle(88, 175, 15), 30),
        # ears: two tilted balloons standing up behind the head
        (ellipse(196, 96, 14, 32, 28), 100),
        (ellipse(158, 90, 14, 32, -18), 100),
    ]
    return render(parts)


def main() -> None:
    for name, draw in (("club.png", club), ("dog.png", dog)):
        path = HERE / name
        if not cv2.imwrite(str(path), draw(), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
            raise SystemExit(f"make_images: could not write {path}")
        print(path)


if __name__ == "__main__":
    main()
