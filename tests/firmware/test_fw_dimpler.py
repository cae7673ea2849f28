"""The position trigger: fires where the tool passes a planned point, makes up the ones it missed,
and reports every other one missed with its reason."""
from ergofw import dimpler as D


class Plan:
    """Dimples at x = 10, 20, 30, ... mm on the line y = 0, one per 500 ms (rate 2 Hz)."""
    rate_hz = 2.0
    first = 0

    def __init__(self, n):
        self.stop = n

    def t_ms(self, n):
        return n * 500.0

    def next_from(self, n):
        return (n, 10.0 * (n + 1), 0.0) if n < self.stop else None


class Everywhere:
    def contains(self, x, y):
        return True


class Log:
    def __init__(self):
        self.fates = []
        self.dimples = []

    def fate(self, t_ms, n, fate, err, x, y):
        self.fates.append((n, fate, round(err, 3)))

    def dimple(self, t_ms, x, y, flags=0, plan_ms=None):
        self.dimples.append((round(x, 3), plan_ms))


def drive(d, path, dt=20):
    """path(t_ms) -> (x, y, vx, vy, inhibit); the plan clock is the run time."""
    t = 0
    while t <= 6000:
        x, y, vx, vy, inhibit = path(t)
        d.update(t, t, float(t), (x, y), (vx, vy), dt, inhibit)
        t += dt


def test_fires_where_the_tool_passes_each_planned_point():
    fired, log = [], Log()
    d = D.PositionDimpler(Plan(5), 1.0, 150, Everywhere(), fired.append, log=log)
    # 20 mm/s along y = 0.3, 10 mm ahead of the plan's schedule (x = 20 t + 10 at the planned instants)
    drive(d, lambda t: (10.0 + 0.02 * t, 0.3, 20.0, 0.0, False))
    d.close(6000)
    assert len(fired) == 5 and [f[1] for f in log.fates] == [D.FATE_PLACED] * 5
    # fired at the step where the point is within half a step's travel (0.2 mm) ahead or behind
    for x, _ in log.dimples:
        assert min(abs(x - 10.0 * k) for k in range(1, 6)) <= 0.2 + 1e-9
    assert all(0.3 - 1e-6 <= f[2] <= 0.37 for f in log.fates)    # the error: 0.3 mm across, <= 0.2 along


def test_missed_dimples_are_made_up_when_the_tool_passes_again_or_reported():
    fired, log = [], Log()
    d = D.PositionDimpler(Plan(3), 1.0, 150, Everywhere(), fired.append, log=log)

    def path(t):
        # first pass 3 mm off the line (out of tolerance), then back along the line from x = 40 to 15
        if t < 2500:
            return 10.0 + 0.02 * t, 3.0, 20.0, 0.0, False
        return max(15.0, 60.0 - 0.02 * (t - 2500)), 0.0, -20.0, 0.0, False

    drive(d, path)
    d.close(6000)
    fates = dict((n, f) for n, f, _ in log.fates)
    # dimples 0 (x 10), 1 (x 20), 2 (x 30): all missed on the first pass; the way back passes 30 and 20
    assert fates[2] == D.FATE_MADE_UP and fates[1] == D.FATE_MADE_UP
    assert fates[0] == D.MISS_TOLERANCE                          # never within tolerance again: reported
    assert d.made_up == 2 and d.missed == 1 and len(fired) == 2
    assert sorted(p for _, p in log.dimples) == [500, 1000]      # each logged at its own planned instant


def test_inhibit_and_the_run_ending_are_reasons():
    fired, log = [], Log()
    d = D.PositionDimpler(Plan(40), 1.0, 150, Everywhere(), fired.append, slots=2, log=log)
    drive(d, lambda t: (10.0 + 0.02 * t, 0.0, 20.0, 0.0, 1000 <= t < 2600))
    d.close(6000)
    fates = [f for _, f, _ in log.fates]
    assert len(fates) == 40
    # dimples 2-5 (1000-2500 ms) pass while inhibited: 2 kept (reported at the end), 2 over the slots
    assert fates.count(D.MISS_INHIBIT) == 2 and fates.count(D.MISS_OVERFLOW) == 2
    assert fates.count(D.FATE_PLACED) == 9                      # 0, 1 and 6 to 12 (t = 6000 ms)
    assert fates.count(D.MISS_NOT_REACHED) == 40 - 13
