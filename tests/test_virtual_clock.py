"""The virtual robot's clock: real time, with the process's stalls frozen out."""

from ergofw import clock

from ergoplan.link.virtual import StallFreeClock


def test_a_stall_counts_as_the_longest_gap_and_ordinary_periods_count_whole():
    real = [100.0]
    ticks = StallFreeClock(40, real_s=lambda: real[0])
    seen = [ticks()]
    for gap_s in (0.020, 0.021, 0.250, 0.019, 0.0, 1.5):   # two periods, a 250 ms stall, ..., a 1.5 s stall
        real[0] += gap_s
        seen.append(ticks())
    expected = [0, 20, 41, 81, 100, 100, 140]
    assert all(abs(a - b) <= 1 for a, b in zip(seen, expected, strict=True)), seen   # ms ticks truncate
    assert abs(ticks.frozen_ms - (210 + 1460)) < 1e-6


def test_the_ticks_wrap_as_the_firmwares_do():
    real = [0.0]
    ticks = StallFreeClock(40, real_s=lambda: real[0])
    ticks._ms = clock.TICKS_MAX - 5
    real[0] += 0.010
    assert ticks() == 4 and clock.ticks_diff(4, clock.TICKS_MAX - 5) == 10
