"""Speed profiles of one straight move on the step grid: rest to rest, every step one held speed, the
speed changing by at most one acceleration step A between steps, the distance covered exactly."""

from __future__ import annotations

import math


def stop_speed(remaining: float, A: float, dt: float) -> float:
    """Largest step speed v from which braking by A per step (v, v - A, ...) covers exactly `remaining`:
    with m steps to rest, dt (m v - A m (m - 1) / 2) = remaining for v in ((m - 1) A, m A], so m is the
    least integer with m (m + 1) / 2 >= remaining / (A dt)."""
    x = remaining / (A * dt)
    m = max(1, int(math.ceil((math.sqrt(1.0 + 8.0 * x) - 1.0) / 2.0 - 1e-12)))
    while m * (m + 1) / 2 < x:
        m += 1
    while m > 1 and (m - 1) * m / 2 >= x:
        m -= 1
    return (remaining / dt + A * m * (m - 1) / 2) / m


def drive(length: float, smax: float, A: float, dt: float, lo0: float, hi0: float,
          env: list | None = None, h: float = 1.0) -> list[float]:
    """Step speeds covering `length` exactly from rest to rest: each within [prev - A, prev + A], the
    first within [lo0, hi0], at most smax and, with `env` (a speed cap sampled every h along the way),
    at most the cap anywhere the step travels."""
    speeds: list[float] = []
    u, prev = 0.0, None
    n_env = len(env) if env is not None else 0
    while length - u > 1e-9:
        remaining = length - u
        if prev is None:
            lo, hi = max(lo0, 0.0), hi0
        else:
            lo, hi = max(prev - A, 0.0), prev + A
        hi = min(hi, smax)
        if env is not None:
            i0 = int(u / h)
            i1 = min(n_env, int((u + hi * dt) / h) + 2)
            hi = min(hi, min(env[i0:i1]) if i1 > i0 else env[-1])
        v = min(hi, stop_speed(remaining, A, dt))
        v = max(v, lo)
        if v * dt >= remaining:
            v = remaining / dt
        speeds.append(v)
        u += v * dt
        prev = v
    return speeds


def first_step_bounds(prev_wheels: tuple[float, float], d: tuple[float, float], A_wheel: float
                      ) -> tuple[float, float]:
    """Scalar speed bounds for a move's first step, wheels = sigma * d, from the wheels held before."""
    lo, hi = 0.0, math.inf
    for w, di in zip(prev_wheels, d):
        if di > 0:
            lo, hi = max(lo, (w - A_wheel) / di), min(hi, (w + A_wheel) / di)
        elif di < 0:
            lo, hi = max(lo, (w + A_wheel) / di), min(hi, (w - A_wheel) / di)
    return lo, max(hi, 0.0)
