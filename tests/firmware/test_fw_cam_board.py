"""The cam tool on the board's pins: main.run() boots with `tool_driver` "cam" on the strict machine
fake, under CPython and under the MicroPython unix port (the same script on both).

The script arms a plan with dimples in the store, boots `main.run(cfg, hardware.Hardware(cfg))` on
its TCP link (the fake `network`), STARTs it over loopback, and plays the cam: the index pin's edge
comes CAM_LATENCY_MS after the cam motor pin turns on (portsim.CamIndex), or never once the cam
jams. It prints what HELLO, the pins and the driver say; the run's log is read back here.
"""
import hashlib

import pytest

from ergofw import config, contract
from ergofw import faults as F
from ergofw import log as LOG
from ergofw import protocol as P

import fwsim
import mpy

CAM_LATENCY_MS = 60
CAM_CONFIG = {"tool_driver": "cam", "link": "tcp", "require_localization": False, "auth": "open",
              "tool_lead_ms": CAM_LATENCY_MS, "cam_timeout_ms": 400}

BOOT = """
import sys
import asyncio
from ergofw import clock, config, hardware, main
from ergofw import protocol as P
import portsim

root = sys.argv[1]
port = int(sys.argv[2])
jam_after = int(sys.argv[3])       # -1: the cam never jams
run_ms = int(sys.argv[4])
settings = dict(CAM_CONFIG)
settings.update({"store_dir": root + "/plans", "log_dir": root, "tcp_port": port})
cfg = config.Config(settings)
hw = hardware.Hardware(cfg)
cam = portsim.CamIndex(hw, CAM_LATENCY_MS, None if jam_after < 0 else jam_after)


def wheel_duty():
    return sum([m.a.duty_u16() + m.b.duty_u16() for m in (hw.left, hw.right)])


async def request(r, w, msg_id, payload=b""):
    w.write(P.encode_frame(msg_id, payload))
    await w.drain()
    dec = P.FrameDecoder()
    while True:
        frames = dec.feed(await r.read(256))
        if frames:
            return frames[0]


async def go():
    asyncio.create_task(main.run(cfg, hw))
    asyncio.create_task(cam.run(clock.ticks_ms, main._sleep_ms))
    for _ in range(200):  # until the server listens (MicroPython's connect fails on the first write)
        try:
            r, w = await asyncio.open_connection("127.0.0.1", port)
            await request(r, w, P.HELLO, P.encode_hello())
            break
        except OSError:
            await asyncio.sleep(0.02)
    print("start=%d" % (await request(r, w, P.START, P.encode_start(0)))[0])
    t0 = clock.ticks_ms()
    duty_max = 0
    while clock.ticks_diff(clock.ticks_ms(), t0) < run_ms:
        await asyncio.sleep(0.02)
        d = wheel_duty()
        if d > duty_max:
            duty_max = d
    hello = P.decode_hello_reply((await request(r, w, P.HELLO, P.encode_hello()))[1])
    print("state=%d" % hello[3])
    print("bits=%d" % hello[4])
    print("wheel_duty=%d" % wheel_duty())
    print("wheel_duty_max=%d" % duty_max)
    print("motor_on=%d" % cam.motor_on())
    print("starts=%d" % cam.starts)
    print("impacts=%d" % hw.cam.impacts)
    print("edges=%s" % ",".join([str(t - cam.edges[0]) for t in cam.edges]))
    print("stop=%d" % (await request(r, w, P.STOP))[0])
    w.close()


asyncio.run(go())
"""


def _boot(tmp_path, runtime, jam_after, run_ms):
    """Arm the plan in tmp_path/plans, run the boot script; (its key=value lines, the run's log)."""
    model = contract.from_config(config.Config(CAM_CONFIG))
    data = fwsim.plan_bytes(fwsim.line_records(60, 200, 30.0, x0=100.0, y0=250.0), model=model)
    plans = tmp_path / "plans"
    plans.mkdir()
    (plans / "plan.bin").write_bytes(data)
    (plans / "plan.id").write_text("cam\n%s\n" % hashlib.sha256(data).hexdigest())
    source = BOOT.replace("CAM_CONFIG", repr(CAM_CONFIG)).replace("CAM_LATENCY_MS", str(CAM_LATENCY_MS))
    run = mpy.run if runtime == "micropython" else mpy.run_host
    out = run(source, str(tmp_path), mpy.free_port(), jam_after, run_ms, cwd=str(tmp_path), timeout=60)
    return mpy.values(out), LOG.read_log(str(tmp_path / "run.log"))


@pytest.mark.parametrize("runtime", ["cpython", "micropython"])
def test_the_board_runs_the_cam_driver_and_logs_each_impact_at_its_index_edge(tmp_path, runtime):
    got, lg = _boot(tmp_path, runtime, -1, 2000)
    assert got["start"] == str(P.OK)
    assert got["state"] == str(P.S_RUNNING) and int(got["bits"]) & F.STOP_MASK == 0
    assert int(got["wheel_duty"]) > 0
    edges = [int(t) for t in got["edges"].split(",")]
    # 3.9 Hz for 2 s; every revolution ended at its edge (the one under way at the end may not have)
    assert len(edges) >= 5 and int(got["impacts"]) == len(edges) and int(got["starts"]) - len(edges) in (0, 1)
    # one DIMPLE per impact, each stamped at its edge: the same spacing as the index edges (the fake
    # reads the clock just before it plays the edge, the interrupt just after: a loaded host may
    # tick between them)
    times = [d[0] for d in lg.dimples]
    assert len(times) == len(edges)
    assert max(abs(t - times[0] - e) for t, e in zip(times, edges)) <= 2, (times, edges)
    assert [e[1] for e in lg.events] == [LOG.EV_START, LOG.EV_STOP]


@pytest.mark.parametrize("runtime", ["cpython", "micropython"])
def test_a_jammed_cam_on_the_board_latches_the_fault_and_stops_wheels_and_tool(tmp_path, runtime):
    got, lg = _boot(tmp_path, runtime, 2, 2000)
    assert got["start"] == str(P.OK)
    assert int(got["wheel_duty_max"]) > 0                      # it was driving before the jam
    assert got["state"] == str(P.S_FAULT) and int(got["bits"]) & F.F_TOOL_JAMMED
    assert got["wheel_duty"] == "0" and got["motor_on"] == "0"  # wheels and cam motor off
    assert got["impacts"] == "2" and got["starts"] == "3"       # no revolution after the jam
    assert len(lg.dimples) == 2
    faults = [e for e in lg.events if e[1] == LOG.EV_FAULT]
    assert faults and faults[0][2] & F.F_TOOL_JAMMED
