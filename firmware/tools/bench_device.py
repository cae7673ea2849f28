"""Device bench: step time, bytes allocated per step, GC pause and log write time, on the board.

Run on a robot with the firmware in /lib/ergofw:  mpremote run firmware/tools/bench_device.py
(or under the unix port: micropython firmware/tools/bench_device.py [steps] [log_dir]).
It drives the executive over a synthetic plan shaped like the shipped jobs (29.6 mm wheel base,
75 mm/s, 3.9 Hz dimpling, tool on two thirds of the time, a 4-point region) in simulated time,
with a fix every 100 ms and one bump, and prints `key=value` lines. Touches no pins.

Bytes per step depend on the build: a float temporary is a heap object of one GC block (floats are
boxed, MICROPY_OBJ_REPR_A, on both the ESP32 port and the unix port), 16 bytes on the 32-bit ESP32-S3
and 32 on the 64-bit unix port, and a small tuple takes the same number of blocks on both. So
`float_bytes` says the block size, `alloc_blocks_mean` (allocations, in blocks) is the same figure on
both, and the unix port's `alloc_bytes_mean` is twice the board's. `bench/firmware_step.py` runs this
under the unix port from the host.
"""
import gc
import io
import sys
import time

from ergofw import bump, config, contract, executive, planfile, tracking

GC_EVERY_STEPS = 25  # main.GC_EVERY_STEPS
SQUARE = [(planfile.RING_EXTERIOR, [(0.0, 0.0), (500.0, 0.0), (500.0, 500.0), (0.0, 500.0)])]
WHEEL_BASE_MM = 29.6
MAX_WHEEL_MM_S = 75.0


def wander(n, step_ms, seed=3):
    """A planner-like plan: smooth random speed and turn held per record, kept off the walls."""
    import math
    rng = bump.XorShift32(seed)
    recs = []
    x, y, th = 250.0, 250.0, 0.3
    v, w = 30.0, 0.0
    for i in range(n):
        v = min(60.0, max(10.0, v + 8.0 * (rng.uniform() - 0.5)))
        w = max(-1.0, min(1.0, w + 0.4 * (rng.uniform() - 0.5)))
        if not (80 < x < 420 and 80 < y < 420):
            want = math.atan2(250 - y, 250 - x)
            w = max(-1.0, min(1.0, 2.0 * tracking.wrap_angle(want - th)))
        v, w = tracking.saturate(v, w, WHEEL_BASE_MM, MAX_WHEEL_MM_S)
        recs.append((i * step_ms, x, y, th, v, w, 1 if (i // 25) % 3 else 0))
        x, y, th = tracking.integrate(x, y, th, v, w, step_ms * 0.001)
    return recs


class MemoryStore:
    def __init__(self, data, robot_id=1):
        self.data = data
        self.robot_id = robot_id

    def has_plan(self):
        return True

    def open_armed(self):
        return planfile.PlanReader(io.BytesIO(self.data), self.robot_id)

    def armed_sha256(self):
        import hashlib
        return hashlib.sha256(self.data).digest()

    def armed_plan_id(self):
        return "bench"


class Actuators:
    def __init__(self):
        self.left = 0.0
        self.right = 0.0
        self.fired = 0

    def set_wheels(self, left, right):
        self.left = left
        self.right = right

    def stop_wheels(self):
        self.left = 0.0
        self.right = 0.0

    def fire_tool(self, now_ms):
        self.fired += 1

    def tool_off(self):
        pass


def float_bytes():
    """Heap bytes one float temporary takes (its GC block): 16 on the ESP32, 32 on the 64-bit unix port."""
    x = 1.25
    gc.collect()
    gc.disable()
    a0 = gc.mem_alloc()
    y = x * 3.0
    a1 = gc.mem_alloc()
    gc.enable()
    return (a1 - a0) if y else 0


def bench(steps=3000, log_dir="/bench", control_hz=50, bump_at=None):
    """Step the executive `steps` times; returns a dict of the figures."""
    period = 1000 // control_hz
    records = wander(steps * period // 200 + 10, 200)
    cfg = config.Config({"wheel_base_mm": WHEEL_BASE_MM, "max_wheel_mm_s": MAX_WHEEL_MM_S,
                         "dimple_rate_hz": 3.9, "tool_offset_mm": [8.0, 0.0], "control_hz": control_hz,
                         "require_localization": True, "log_dir": log_dir})
    act = Actuators()
    # the plan carries the model of the robot it runs on (format 2): this config's
    plan = planfile.encode(1, 200, SQUARE, records, contract.from_config(cfg))
    exe = executive.Executive(cfg, MemoryStore(plan), act, log_dir)
    if exe.reader is None:
        raise RuntimeError("bench plan not armed: %s" % exe.plan_error)
    r0 = records[0]
    x, y, th = r0[1], r0[2], r0[3]
    now = 1000
    exe.on_fix(now, x, y, th, 0)  # require_localization: START needs a fresh fix
    code = exe.start(now, 0)
    if code:
        raise RuntimeError("START refused (%d): %s" % (code, exe.refusal))
    if bump_at is None:
        bump_at = steps // 2
    gc.collect()
    ticks_us = time.ticks_us
    tdiff = time.ticks_diff
    step_sum = 0
    step_max = 0
    alloc_sum = 0
    alloc_max = 0
    gc_n = 0
    gc_sum = 0
    gc_max = 0
    n = 0
    for k in range(steps):
        if k % 5 == 0:
            exe.on_fix(now, x, y, th, 0)
        if k == bump_at:
            exe.bumps.hit(0)
        if k % GC_EVERY_STEPS == 0:  # as the control task does, between steps
            t0 = ticks_us()
            gc.collect()
            dt = tdiff(ticks_us(), t0)
            gc_n += 1
            gc_sum += dt
            if dt > gc_max:
                gc_max = dt
        gc.disable()
        a0 = gc.mem_alloc()
        t0 = ticks_us()
        exe.step(now)
        t1 = ticks_us()
        a1 = gc.mem_alloc()
        gc.enable()
        dt = tdiff(t1, t0)
        da = a1 - a0
        step_sum += dt
        alloc_sum += da
        if dt > step_max:
            step_max = dt
        if da > alloc_max:
            alloc_max = da
        n += 1
        v, w = tracking.body_speeds(act.left, act.right, WHEEL_BASE_MM)
        x, y, th = tracking.integrate(x, y, th, v, w, period * 0.001)
        now += period
        if exe.state == 4:
            break
    t0 = ticks_us()
    gc.collect()
    gc_full = tdiff(ticks_us(), t0)
    entries = exe.log.entries if exe.log is not None else 0
    t0 = ticks_us()
    exe.stop(now)
    log_write = tdiff(ticks_us(), t0)
    size = 0
    try:
        import os
        size = os.stat(exe.log_path())[6]
    except OSError:
        pass
    block = float_bytes()
    return {"steps": n, "step_us_mean": step_sum // n, "step_us_max": step_max,
            "alloc_bytes_mean": alloc_sum // n, "alloc_bytes_max": alloc_max, "float_bytes": block,
            "alloc_blocks_mean": alloc_sum // (n * block) if block else 0,
            "gc_count": gc_n, "gc_us_mean": gc_sum // gc_n if gc_n else 0, "gc_us_max": gc_max,
            "gc_full_us": gc_full, "log_entries": entries, "log_bytes": size, "log_write_us": log_write,
            "dimples": exe.dimpler.count, "bumps": exe.recovery.count, "heap_free": gc.mem_free()}


def main():
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 3000
    log_dir = sys.argv[2] if len(sys.argv) > 2 else "/bench"
    import os
    try:
        os.mkdir(log_dir)
    except OSError:
        pass
    print("platform=%s %s" % (sys.platform, sys.implementation))
    out = bench(steps, log_dir)
    for key in ("steps", "step_us_mean", "step_us_max", "alloc_bytes_mean", "alloc_bytes_max", "float_bytes",
                "alloc_blocks_mean", "gc_count",
                "gc_us_mean", "gc_us_max", "gc_full_us", "log_entries", "log_bytes", "log_write_us", "dimples",
                "bumps", "heap_free"):
        print("%s=%d" % (key, out[key]))
    for name in ("run.log", "run.prev"):
        try:
            os.remove(log_dir + "/" + name)
        except OSError:
            pass


if __name__ == "__main__":
    main()
