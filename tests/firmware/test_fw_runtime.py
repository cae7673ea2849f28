"""The firmware on the board's terms, under CPython: strict `machine` keywords, fault containment
and the watchdog, no flash during a run, debounced bumps, the USB reader, Wi-Fi set-up, float32."""
import asyncio
import errno
import importlib
import io
import math
import time

import numpy as np
import pytest

from ergofw import clock, config, contract, link, planfile, tracking
from ergofw import executive as executive_mod
from ergofw import faults as F
from ergofw import log as LOG
from ergofw import protocol as P
from ergofw import runlog as runlog_mod

import fwsim


# --- the strict fake itself

def test_strict_machine_fake_has_the_esp32_keyword_tables(fake_machine):
    m = fake_machine
    pin = m.Pin(7, m.Pin.IN, m.Pin.PULL_UP)
    with pytest.raises(TypeError, match="extra keyword arguments given"):
        pin.irq(handler=print, trigger=m.Pin.IRQ_FALLING, hard=False)
    pin.irq(handler=print, trigger=m.Pin.IRQ_FALLING, wake=None)
    with pytest.raises(TypeError, match="extra keyword arguments given"):
        m.PWM(m.Pin(1, m.Pin.OUT), freq=20000, duty_u16=0, phase=0)
    pwm = m.PWM(m.Pin(1, m.Pin.OUT), freq=20000, duty_u16=0, invert=True)
    assert pwm.duty_u16() == 0 and pwm.freq() == 20000 and pwm.invert
    with pytest.raises(TypeError, match="extra keyword arguments given"):
        m.WDT(timeout=1000, window=10)
    with pytest.raises(ValueError):
        m.WDT(timeout=0)
    with pytest.raises(TypeError, match="extra keyword arguments given"):
        m.Pin(5, m.Pin.OUT, val=0)


def test_tool_pin_never_reads_on_while_built(fake_machine):
    hw_mod = importlib.import_module("ergofw.hardware")
    for active_high in (True, False):
        cfg = config.Config({"tool_active_high": active_high})
        hw_mod.Hardware(cfg)
        tool = fake_machine.Pin.instances[cfg.tool_pin]
        off = 0 if active_high else 1
        assert tool.history == [off]


# --- config

@pytest.mark.parametrize("key", ["dimple_rate_hz", "catchup_time_ms", "control_hz", "wheel_base_mm"])
def test_config_refuses_a_zero_divisor(key):
    with pytest.raises(config.ConfigError, match=key):
        config.Config({key: 0})


def test_config_reports_range_and_type_problems_at_once():
    with pytest.raises(config.ConfigError) as e:
        config.Config({"dimple_rate_hz": 0, "min_duty": 1.5, "link": "ble"})
    msg = str(e.value)
    assert "dimple_rate_hz" in msg and "min_duty" in msg and "'ble'" in msg


# --- float32 arc

class _Float32Math:
    """math as the device computes it: single-precision results."""
    pi = np.float32(math.pi)

    @staticmethod
    def cos(a):
        return np.cos(np.float32(a))

    @staticmethod
    def sin(a):
        return np.sin(np.float32(a))

    @staticmethod
    def fmod(a, b):
        return np.fmod(np.float32(a), np.float32(b))


def _arc_f64(x, y, th, v, w, dt):
    # independent reference: the chord by numerical quadrature of the unicycle in float64
    n = 2000
    t = (np.arange(n) + 0.5) * dt / n
    a = th + w * t
    return x + v * np.sum(np.cos(a)) * dt / n, y + v * np.sum(np.sin(a)) * dt / n


def _arc_form_f32(x, y, th, v, w, dt):
    # the previous code's form for |w| >= 1e-6, in float32
    f = np.float32
    th2 = f(th) + f(w) * f(dt)
    r = f(v) / f(w)
    return f(x) + r * (np.sin(th2) - np.sin(f(th))), f(y) - r * (np.cos(th2) - np.cos(f(th)))


def test_integrate_is_float32_safe(monkeypatch):
    monkeypatch.setattr(tracking, "math", _Float32Math)
    f = np.float32
    v, dt = 75.0, 0.2
    ws = sorted(set([s * m for s in (-1.0, 1.0) for m in np.logspace(-8, 0.5, 60)] + [2e-6, -2e-6, 0.0]))
    worst = 0.0
    old_worst = 0.0
    for th in (0.0, 0.7, 2.9, -1.3):
        for x0, y0 in ((0.0, 0.0), (480.0, 310.0)):
            for w in ws:
                x, y, _ = tracking.integrate(f(x0), f(y0), f(th), f(v), f(w), f(dt))
                assert isinstance(x, np.float32)  # really evaluated in float32
                ex, ey = _arc_f64(x0, y0, th, v, w, dt)
                worst = max(worst, math.hypot(float(x) - ex, float(y) - ey))
                if abs(w) >= 1e-6:
                    ox, oy = _arc_form_f32(x0, y0, th, v, w, dt)
                    old_worst = max(old_worst, math.hypot(float(ox) - ex, float(oy) - ey))
    assert worst < 0.01, worst
    assert old_worst > 1.0  # the exact-arc form alone is off by millimetres in float32


def test_integrate_matches_the_arc_in_float64():
    for w in (0.0, 1e-7, 3e-4, 4.9e-3, 5.1e-3, 0.8, -2.0):
        x, y, th = tracking.integrate(10.0, -4.0, 0.3, 60.0, w, 0.2)
        ex, ey = _arc_f64(10.0, -4.0, 0.3, 60.0, w, 0.2)
        assert math.hypot(x - ex, y - ey) < 1e-6
        assert th == pytest.approx(tracking.wrap_angle(0.3 + w * 0.2), abs=1e-12)


# --- fault containment, watchdog, link

def _hardware(fake_machine, **over):
    hw_mod = importlib.import_module("ergofw.hardware")
    cfg = fwsim.make_config(**over)
    return hw_mod.Hardware(cfg), cfg


def _wheel_duties(hw):
    return [m.a.duty_u16() for m in (hw.left, hw.right)] + [m.b.duty_u16() for m in (hw.left, hw.right)]


async def _request(reader, writer, msg_id, payload=b"", timeout=2.0):
    writer.write(P.encode_frame(msg_id, payload))
    await writer.drain()
    dec = P.FrameDecoder()
    while True:
        data = await asyncio.wait_for(reader.read(512), timeout)
        assert data, "link closed"
        frames = dec.feed(data)
        if frames:
            return frames[0]


def test_exception_in_a_step_stops_latches_and_the_link_serves(fake_machine):
    from ergofw import main as fw_main
    hw, cfg = _hardware(fake_machine, tool_pulse_ms=500)
    recs = fwsim.line_records(100, 200, 30.0)
    exe = executive_mod.Executive(cfg, fwsim.FakeStore(fwsim.plan_bytes(recs, model=contract.from_config(cfg))), hw,
                                  None)
    wdt = fake_machine.WDT(timeout=1000)
    results = []
    guarded = exe.guarded_step

    def counting_step(now):
        ok = guarded(now)
        results.append((ok, wdt.feeds))
        return ok

    exe.guarded_step = counting_step
    handler = link.LinkHandler(cfg.robot_id, exe.store, exe)

    async def scenario():
        server = await asyncio.start_server(lambda r, w: fw_main.tcp_client(r, w, handler, 5), "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        control = asyncio.create_task(fw_main.control_task(exe, hw, 10, wdt.feed))
        try:
            reader, writer = await asyncio.wait_for(asyncio.open_connection("127.0.0.1", port), 2)
            assert (await _request(reader, writer, P.START, P.encode_start(0)))[0] == P.OK
            deadline = time.monotonic() + 2
            while exe.dimpler is None or exe.dimpler.count == 0:
                assert time.monotonic() < deadline
                await asyncio.sleep(0.01)
            hw.fire_tool(clock.ticks_ms())  # the tool is on when the error comes
            calls = [0]
            real_record = exe.reader.record

            def failing_record(i):
                calls[0] += 1
                if calls[0] > 3:
                    raise OSError(errno.EIO, "flash read")
                return real_record(i)

            exe.reader._cached = -1
            exe.reader.record = failing_record
            deadline = time.monotonic() + 2
            while not exe.faults.bits & F.F_INTERNAL:
                assert time.monotonic() < deadline
                await asyncio.sleep(0.01)
            await asyncio.sleep(0.1)  # the control task goes on stepping meanwhile
            reply = await _request(reader, writer, P.HELLO, P.encode_hello())
            _fw, _proto, rid, state, bits, _pid, _extra = P.decode_hello_reply(reply[1])
            assert state == P.S_FAULT and bits & F.F_INTERNAL and rid == cfg.robot_id
            assert _wheel_duties(hw) == [0, 0, 0, 0]
            tool = fake_machine.Pin.instances[cfg.tool_pin]
            assert tool.value() == 0
            assert "OSError" in exe.last_error
            # STOP, then START again: a new run clears the latch
            exe.reader.record = real_record
            assert (await _request(reader, writer, P.STOP))[0] == P.OK
            assert (await _request(reader, writer, P.START, P.encode_start(0)))[0] == P.OK
            await asyncio.sleep(0.05)
            assert not exe.faults.bits & F.F_INTERNAL and exe.reported_state() == P.S_RUNNING
            writer.close()
        finally:
            control.cancel()
            server.close()

    asyncio.run(asyncio.wait_for(scenario(), 10))
    bad = [i for i, (ok, _) in enumerate(results) if not ok]
    assert len(bad) == 1  # one failing step; the latched steps after it are safe and good
    # the watchdog was fed after every good step and not after the failing one
    feeds = [f for _, f in results]
    i = bad[0]
    assert feeds[i + 1] == feeds[i] and wdt.feeds >= sum(ok for ok, _ in results) - 1
    assert all(feeds[k + 1] == feeds[k] + 1 for k in range(len(feeds) - 1) if k != i and results[k][0])


def test_an_exception_in_a_task_stops_the_robot():
    from ergofw import main as fw_main
    act = fwsim.Actuators()
    act.left = act.right = 40.0
    exe, _act, _cfg = fwsim.new_executive(fwsim.line_records(20, 200, 30.0))
    exe.act = act
    fw_main._stop_on_task_error(exe)(None, {"exception": MemoryError("x"), "message": "boom"})
    assert act.left == act.right == 0.0 and exe.faults.bits & F.F_INTERNAL
    assert exe.reported_state() == P.S_FAULT


# --- no flash in the control path

class _TimedFile(io.BytesIO):
    """A file that notes every read, write and flush with the executive's state at the time."""

    def __init__(self, journal, name, data=b"", fail_write=None):
        super().__init__(data)
        self.journal = journal
        self.name = name
        self.fail_write = fail_write

    def _note(self, op):
        self.journal.append((op, self.name, self.journal.state()))

    def read(self, *a):
        self._note("read")
        return super().read(*a)

    def readinto(self, b):
        self._note("read")
        return super().readinto(b)

    def write(self, b):
        self._note("write")
        if self.fail_write is not None:
            raise OSError(self.fail_write, "no space")
        return super().write(b)

    def flush(self):
        self._note("flush")

    def close(self):
        self.final = self.getvalue()
        super().close()


class _Journal(list):
    def __init__(self, exe_ref):
        super().__init__()
        self.exe_ref = exe_ref

    def state(self):
        exe = self.exe_ref[0]
        return None if exe is None else (exe.state, exe.mode, exe.faults.stopped())


def _flash_run(tmp_path, monkeypatch, fail_write=None, faults_at=None):
    recs = fwsim.line_records(60, 200, 30.0)
    cfg = fwsim.make_config()
    data = fwsim.plan_bytes(recs, model=contract.from_config(cfg))
    exe_ref = [None]
    journal = _Journal(exe_ref)
    files = {}

    class Store(fwsim.FakeStore):
        def open_armed(self):
            return planfile.PlanReader(_TimedFile(journal, "plan", self.data), self.robot_id)

    def fake_open(path, mode="r"):
        f = _TimedFile(journal, "log", fail_write=fail_write)
        files[path] = f
        return f

    monkeypatch.setattr(runlog_mod, "open", fake_open, raising=False)  # the run log's flash writes
    act = fwsim.Actuators()
    exe = executive_mod.Executive(cfg, Store(data), act, str(tmp_path))
    exe_ref[0] = exe
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    assert exe.start(1000, 0) == 0
    started = len(journal)
    on_step = None
    if faults_at is not None:
        def on_step(now, exe, plant, act):
            if now == faults_at:
                exe.cfg.require_localization = exe.faults.require_localization = True
    fwsim.run(exe, plant, act, 14000, on_step=on_step)
    return exe, act, journal, started, files


def test_no_flash_between_start_and_done(tmp_path, monkeypatch):
    exe, act, journal, started, files = _flash_run(tmp_path, monkeypatch)
    assert exe.state == P.S_DONE
    plan_reads = [j for j in journal if j[1] == "plan"]
    assert plan_reads and all(j in journal[:started] for j in plan_reads)  # all at START or before
    during = [j for j in journal[started:] if j[2][0] == P.S_RUNNING and j[2][1] != LOG.MODE_DONE]
    assert during == [] and len(journal) > started
    log_writes = [j for j in journal if j[1] == "log" and j[0] == "write"]
    assert len(log_writes) == 1 and log_writes[0][2][1] == LOG.MODE_DONE
    lg = LOG.decode_log(files[exe.log_path()].final)
    codes = [e[1] for e in lg.events]
    assert codes[0] == LOG.EV_START and codes[-1] == LOG.EV_DONE and len(lg.poses) > 100
    assert len(lg.dimples) == exe.dimpler.count


def test_a_stopping_fault_writes_the_log_while_halted(tmp_path, monkeypatch):
    # localization required from t = 5 s: no fixes come, so F_LOC_LOST stops the robot
    exe, act, journal, started, files = _flash_run(tmp_path, monkeypatch, faults_at=5000)
    writes = [j for j in journal if j[1] == "log" and j[0] == "write"]
    # written once the fault had stopped the robot (wheels and tool off), never while it drove
    assert writes and all(j[2][2] or j[2][0] != P.S_RUNNING for j in writes)
    assert writes[0][2] == (P.S_RUNNING, LOG.MODE_TRACK, True) and act.left == act.right == 0.0
    assert exe.faults.bits & F.F_LOC_LOST


def test_enospc_on_the_final_write_keeps_the_robot_safe(tmp_path, monkeypatch):
    exe, act, journal, started, files = _flash_run(tmp_path, monkeypatch, fail_write=errno.ENOSPC)
    assert exe.state == P.S_DONE and act.left == act.right == 0.0
    assert exe.faults.bits & F.F_LOG_LOST and not exe.faults.stopped()
    h = link.LinkHandler(1, exe.store, exe)
    _fw, _p, _rid, state, bits, _pid, _extra = P.decode_hello_reply(h.handle(P.HELLO, P.encode_hello())[1])
    assert state == P.S_DONE and bits & F.F_LOG_LOST


def test_a_full_ram_log_drops_entries_and_says_so(tmp_path):
    recs = fwsim.line_records(40, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs, log_dir=str(tmp_path), log_ram_entries=20)
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)
    fwsim.run(exe, plant, act, 9000)
    assert exe.state == P.S_DONE and exe.faults.bits & F.F_LOG_LOST
    lg = LOG.read_log(str(tmp_path / "run.log"))
    assert len(lg.poses) + len(lg.dimples) + len(lg.events) + len(lg.fates) == 20


# --- debounced bumps

PRESS = (0, 1, 0, 1, 0)    # five edges in 5 ms, ends closed
RELEASE = (1, 0, 1)        # three edges, ends open


def _bounce_run(fake_machine, attach, script, until_ms=9000):
    """Step an executive at 50 Hz on a 1 ms clock while the fake pin plays script {ms: level}."""
    hw, cfg = _hardware(fake_machine)
    recs = fwsim.line_records(60, 200, 30.0)
    exe = executive_mod.Executive(cfg, fwsim.FakeStore(fwsim.plan_bytes(recs, model=contract.from_config(cfg))), hw,
                                  None)
    clk = clock.ManualClock(1000)
    clock.set_source(clk)
    try:
        if attach:
            hw.attach_bumps(exe.bumps)
        else:  # edge by edge, as before
            for i, pin in enumerate(hw.bump_pins):
                pin.irq(handler=exe.bumps.handler(i), trigger=fake_machine.Pin.IRQ_FALLING)
        pin = fake_machine.Pin.instances[cfg.bump_pins[0]]
        exe.start(clk(), 0)
        events = []
        rows = []
        exe._event = lambda code, arg=0: events.append((clk(), code))
        for t in range(1000, 1000 + until_ms):
            clk.now_ms = t
            if t in script:
                pin.drive(script[t])
            if t % 20 == 0:
                exe.step(t)
                rows.append((t, exe.bumps_in_row, exe.mode))
        return exe, events, rows
    finally:
        clock.set_source(None)


def _script(press_at, release_at):
    s = {}
    for k, level in enumerate(PRESS):
        s[press_at + k] = level
    for k, level in enumerate(RELEASE):
        s[release_at + k] = level
    return s


@pytest.mark.parametrize("press_at,release_at", [(3003, 3250), (3017, 3420), (3039, 3101)])
def test_one_bump_event_per_bouncing_contact(fake_machine, press_at, release_at):
    exe, events, rows = _bounce_run(fake_machine, True, _script(press_at, release_at))
    bumps = [t for t, code in events if code == LOG.EV_BUMP]
    assert len(bumps) == 1 and press_at + 40 <= bumps[0] <= press_at + 80
    assert max(r[1] for r in rows) == 1
    assert exe.state == P.S_DONE or LOG.MODE_RECOVER in [r[2] for r in rows]


def test_without_debounce_the_release_bounce_is_a_second_bump(fake_machine):
    exe, events, rows = _bounce_run(fake_machine, False, _script(3003, 3250))
    assert len([1 for _t, code in events if code == LOG.EV_BUMP]) == 2
    assert max(r[1] for r in rows) == 2


def test_a_glitch_is_not_a_bump(fake_machine):
    exe, events, rows = _bounce_run(fake_machine, True, {3005: 0, 3006: 1}, until_ms=3000)
    assert [c for _t, c in events if c == LOG.EV_BUMP] == []
    assert exe.bumps.ignored == 0 and not exe.bumps.pending
    assert exe.mode == LOG.MODE_TRACK


# --- USB reader

class _Esp32Stdin:
    """stdin as on the ESP32: read(n) returns only once n bytes have come (here: would block)."""

    def __init__(self):
        self.data = bytearray()
        self.blocked = []

    def read(self, n):
        if len(self.data) < n:
            self.blocked.append(n)
            raise AssertionError("read(%d) would block the event loop with %d bytes there" % (n, len(self.data)))
        out = bytes(self.data[:n])
        del self.data[:n]
        return out


class _StdinPoll:
    def __init__(self, stdin):
        self.stdin = stdin

    def poll(self, timeout_ms=-1):
        return [(self.stdin, 1)] if self.stdin.data else []


class _Writer:
    def __init__(self):
        self.data = bytearray()
        self.at = None

    def write(self, b):
        self.data += b
        if self.at is None:
            self.at = time.monotonic()

    async def drain(self):
        pass

    def close(self):
        pass


def test_usb_reader_answers_hello_at_once_and_control_keeps_stepping():
    from ergofw import main as fw_main
    exe, act, cfg = fwsim.new_executive(fwsim.line_records(100, 200, 30.0))
    stdin = _Esp32Stdin()
    reader = link.PolledReader(stdin, _StdinPoll(stdin))
    writer = _Writer()
    handler = link.LinkHandler(cfg.robot_id, exe.store, exe)
    steps = []
    guarded = exe.guarded_step
    exe.guarded_step = lambda now: steps.append(time.monotonic()) or guarded(now)

    class Hw:
        def service(self, now):
            pass

        def set_led(self, on):
            pass

    frame = P.encode_frame(P.HELLO, P.encode_hello())
    assert len(frame) == 11

    async def scenario():
        control = asyncio.create_task(fw_main.control_task(exe, Hw(), 20))
        serving = asyncio.create_task(link.serve(reader, writer, handler))
        try:
            await asyncio.sleep(0.1)
            sent = time.monotonic()
            stdin.data += frame
            while writer.at is None and time.monotonic() < sent + 1.0:
                await asyncio.sleep(0.001)
            await asyncio.sleep(0.2)
            return sent
        finally:
            control.cancel()
            serving.cancel()

    sent = asyncio.run(asyncio.wait_for(scenario(), 5))
    assert stdin.blocked == []
    assert writer.at is not None and writer.at - sent < 0.1, writer.at
    frames = P.FrameDecoder().feed(bytes(writer.data))
    assert frames[0][0] == P.HELLO_REPLY and P.decode_hello_reply(frames[0][1])[2] == cfg.robot_id
    during = [t for t in steps if sent <= t <= sent + 0.2]
    assert len(during) >= 5  # 20 ms period: the control task went on stepping


# --- Wi-Fi

def test_wifi_sets_hostname_and_power_save_off_before_connect(fake_machine):
    import network
    from ergofw import main as fw_main
    network.reset()
    cfg = config.Config({"robot_id": 7, "link": "tcp", "wifi_ssid": "lab", "wifi_password": "pw"})
    wlan = fw_main.wifi(cfg, network)
    calls = network.calls
    names = [c[0] for c in calls]
    assert ("hostname", "ergo-7") in calls and ("config", "pm", network.WLAN.PM_NONE) in calls
    assert names.index("hostname") < names.index("connect") and names.index("config") < names.index("connect")
    assert ("connect", "lab", "pw") in calls and wlan.active_state


def test_an_idle_tcp_client_is_closed_quietly():
    from ergofw import main as fw_main
    exe, act, cfg = fwsim.new_executive(fwsim.line_records(10, 200, 30.0))
    handler = link.LinkHandler(cfg.robot_id, exe.store, exe)
    done = []

    async def client(r, w):
        await fw_main.tcp_client(r, w, handler, idle_timeout_s=0.2)
        done.append(True)

    async def scenario():
        server = await asyncio.start_server(client, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        try:
            reader, writer = await asyncio.wait_for(asyncio.open_connection("127.0.0.1", port), 2)
            t0 = time.monotonic()
            data = await asyncio.wait_for(reader.read(10), 3)
            writer.close()
            return data, time.monotonic() - t0
        finally:
            server.close()

    data, waited = asyncio.run(asyncio.wait_for(scenario(), 5))
    assert data == b"" and 0.15 < waited < 2.0 and done == [True]


def test_a_corrupt_record_in_the_armed_plan_is_found_at_boot(tmp_path):
    cfg = fwsim.make_config()
    model = contract.from_config(cfg)
    data = bytearray(fwsim.plan_bytes(fwsim.line_records(30, 200, 30.0), model=model))
    data[-30] ^= 0x40  # inside the last record: header and region CRCs still pass
    exe = executive_mod.Executive(cfg, fwsim.FakeStore(bytes(data)), fwsim.Actuators(), None)
    assert exe.faults.bits & F.F_PLAN_READ and exe.state == P.S_IDLE and exe.reader is None
    assert exe.plan_error == "armed plan does not read: plan records CRC mismatch"
    # START refuses saying why (the contract's plan_error / plan_error_code): a bad plan file, as
    # when the records fail their CRC at START itself
    assert exe.start(0, 0) == P.E_FORMAT and exe.refusal == exe.plan_error
    assert exe.state == P.S_IDLE and exe.reader is None and exe.faults.bits & F.F_PLAN_READ
    good = executive_mod.Executive(cfg, fwsim.FakeStore(fwsim.plan_bytes(fwsim.line_records(30, 200, 30.0),
                                                                         model=model)),
                                   fwsim.Actuators(), None)
    assert good.state == P.S_ARMED and good.reader.loaded()


def test_gc_runs_between_steps_at_a_fixed_cycle(monkeypatch):
    from ergofw import main as fw_main
    exe, act, cfg = fwsim.new_executive(fwsim.line_records(100, 200, 30.0))
    order = []
    guarded = exe.guarded_step
    exe.guarded_step = lambda now: order.append("step") or guarded(now)

    class FakeGc:
        @staticmethod
        def collect():
            order.append("gc")

    class Hw:
        def service(self, now):
            order.append("service")

        def set_led(self, on):
            pass

    monkeypatch.setattr(fw_main, "gc", FakeGc)

    async def scenario():
        task = asyncio.create_task(fw_main.control_task(exe, Hw(), 1))
        deadline = time.monotonic() + 5
        while order.count("step") < 60 and time.monotonic() < deadline:
            await asyncio.sleep(0.005)
        task.cancel()

    asyncio.run(asyncio.wait_for(scenario(), 10))
    cycles = "".join("s" if o == "step" else "g" if o == "gc" else "" for o in order)
    first = cycles.index("g")
    assert first == fw_main.GC_EVERY_STEPS  # after the 25th step, before the 26th
    assert cycles[:2 * fw_main.GC_EVERY_STEPS + 2] == ("s" * 25 + "g") * 2


def test_the_address_is_printed_once_connected(fake_machine, capsys):
    import network
    from ergofw import main as fw_main
    network.reset()
    wlan = fw_main.wifi(config.Config({"robot_id": 4, "link": "tcp"}), network)

    async def scenario():
        task = asyncio.create_task(fw_main.report_ip(wlan, "ergo-4", timeout_s=2))
        await asyncio.sleep(0.3)
        wlan.connected = True
        return await asyncio.wait_for(task, 2)

    assert asyncio.run(scenario()) is True
    assert capsys.readouterr().out == "ergofw: ergo-4 is 127.0.0.1\n"


def test_no_ram_to_open_the_armed_plan_at_boot_is_said_and_start_retries():
    cfg = fwsim.make_config()
    ram = {"short": True}

    class Store(fwsim.FakeStore):
        def open_armed(self):
            if ram["short"]:
                raise MemoryError("memory allocation failed")
            return super().open_armed()

    store = Store(fwsim.plan_bytes(fwsim.line_records(30, 200, 30.0), model=contract.from_config(cfg)))
    exe = executive_mod.Executive(cfg, store, fwsim.Actuators(), None)
    assert exe.reader is None and exe.state == P.S_IDLE and exe.faults.bits & F.F_PLAN_READ
    assert exe.plan_error == "no RAM to open the armed plan"
    # a plan is armed: START says it is RAM that is short, not that there is no plan
    assert exe.start(0, 0) == P.E_STORAGE and exe.refusal == exe.plan_error
    ram["short"] = False
    assert exe.start(0, 0) == 0 and exe.reader.loaded() and not exe.faults.bits & F.F_PLAN_READ
