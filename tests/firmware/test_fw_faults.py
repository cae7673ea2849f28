from ergofw import faults as F

td = lambda a, b: a - b


def test_localization_timeout_sets_and_clears():
    m = F.FaultMonitor(loc_timeout_ms=500)
    assert m.update(1000, None, False, td) & F.F_LOC_LOST  # never had a fix
    assert not m.update(1000, 900, False, td) & F.F_LOC_LOST
    assert m.update(1501, 1000, False, td) & F.F_LOC_LOST and m.stopped()
    assert not m.update(1600, 1590, False, td) and not m.stopped()


def test_tracking_fault_retries_then_latches():
    m = F.FaultMonitor(retry_ms=1000, max_retries=2, require_localization=False)
    t = 0
    for trip in range(3):
        assert m.update(t, None, True, td) & F.F_TRACKING
        assert m.stopped()
        assert m.update(t + 999, None, True, td) & F.F_TRACKING  # held while it waits
        m.update(t + 1000, None, False, td)
        t += 2000
    assert m.bits & F.F_LATCHED and m.stopped()
    m.reset()
    assert not m.stopped()
    # a good stretch resets the count
    m.update(0, None, True, td)
    m.update(1000, None, False, td)
    m.update(1100, None, False, td, tracking_good=True)
    assert m.retries == 0
    assert F.describe(F.F_LOC_LOST | F.F_TRACKING) == "localization lost, tracking error"
