"""Coefficients of 10^6 points at K = 40: the figure the metric core promises (well under a second)."""

import time

import numpy as np

from ergoplan.ergodic import FourierBasis, point_coefficients


def main(points: int = 1_000_000, K: int = 40, repeats: int = 5) -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform([0, 0], [500, 500], size=(points, 2))
    basis = FourierBasis(K, 500.0, 500.0)
    point_coefficients(pts[:1000], basis)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        point_coefficients(pts, basis)
        times.append(time.perf_counter() - start)
    print(f"coefficients of {points:,} points at K = {K}: best {min(times):.3f} s, "
          f"median {np.median(times):.3f} s over {repeats} runs")


if __name__ == "__main__":
    main()
