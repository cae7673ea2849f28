"""The cam tool driver: one revolution per dimple to the index edge; a timeout is a jammed cam."""
import fwsim
from ergofw import faults as F
from ergofw import protocol as P
from ergofw import tool


def test_a_revolution_ends_at_the_index_edge_and_a_timeout_is_a_jam():
    log = []
    cam = tool.CamTool(lambda: log.append("on"), lambda: log.append("off"), timeout_ms=400)
    assert cam.fire(1000) and not cam.fire(1010)           # one revolution at a time
    cam.service(1300)
    cam.index_edge(1350)
    assert log == ["on", "off"] and cam.take_impact() == 1350 and cam.take_impact() is None
    assert cam.fire(2000)
    cam.service(2400)
    assert not cam.jammed
    cam.service(2401)
    assert cam.jammed and log[-1] == "off" and not cam.fire(2500)
    cam.reset()
    assert not cam.jammed and cam.fire(3000)


class CamActuators(fwsim.Actuators):
    """A cam that never reaches its index: jammed from the first dimple on."""

    def __init__(self):
        super().__init__()
        self.cam = tool.CamTool(lambda: None, lambda: None, timeout_ms=400)

    def fire_tool(self, now_ms):
        if self.cam.fire(now_ms):
            self.fired.append(now_ms)


def test_a_jammed_cam_latches_the_tool_fault_and_stops_the_robot():
    recs = fwsim.line_records(100, 200, 20.0)
    exe, _, cfg = fwsim.new_executive(recs)
    act = CamActuators()
    exe.act = act
    exe.load_plan()
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)
    fwsim.run(exe, plant, act, 3000)
    assert len(act.fired) == 1                                 # the first dimple's revolution never ended
    assert exe.faults.bits & F.F_TOOL_JAMMED and exe.reported_state() == P.S_FAULT
    assert act.left == act.right == 0.0
    assert "tool jammed" in F.describe(exe.faults.bits)
