"""Robot entry point: wires hardware, store, executive and link, and runs them with asyncio.

Copy to the board's root as /main.py (the package goes to /lib/ergofw/). Hold bump switch 0
pressed while the board resets to skip the firmware and keep the REPL (for mpremote).

The control task steps the executive through `guarded_step` (an exception stops the robot and
latches F_INTERNAL; the link keeps serving), feeds the watchdog only after a good step, and
collects garbage at one fixed point of the cycle (after the step, before the sleep) every
GC_EVERY_STEPS cycles, so a collection never lands inside a step.
"""
import asyncio
import gc
import sys

from ergofw import clock
from ergofw import config
from ergofw import contract
from ergofw import store as store_mod
from ergofw import executive as executive_mod
from ergofw import link


def _mkdir(path):
    import os
    try:
        os.mkdir(path)
    except OSError:
        pass


GC_EVERY_STEPS = 25  # control cycles between collections (0.5 s at 50 Hz)


def _sleep_ms(ms):
    return asyncio.sleep_ms(ms) if hasattr(asyncio, "sleep_ms") else asyncio.sleep(ms / 1000)


def collect_if_due(cycle, every=GC_EVERY_STEPS):
    """gc.collect() on every every-th control cycle (True if it ran). Counted, not measured:
    gc.mem_alloc() walks the whole allocation table, which on an 8 MB PSRAM heap costs ms."""
    if cycle % every:
        return False
    gc.collect()
    return True


async def control_task(exe, hw, period_ms, feed=None):
    """Step exe every period_ms; feed() (the watchdog) only after a good step."""
    next_t = clock.ticks_ms()
    cycle = 0
    while True:
        cycle += 1
        now = clock.ticks_ms()
        good = exe.guarded_step(now)
        try:
            hw.service(now)
            hw.set_led(exe.busy())
        except Exception as e:
            exe.internal_fault(e)
            good = False
        if good and feed is not None:
            feed()
        collect_if_due(cycle)
        next_t = clock.ticks_add(next_t, period_ms)
        wait = clock.ticks_diff(next_t, clock.ticks_ms())
        if wait < 0:
            next_t = clock.ticks_ms()  # overran: do not try to catch up with a burst
            wait = 0
        await _sleep_ms(wait)


async def log_flush_task(exe, every_ms=2000):
    """Writes the log while the robot is halted (exe.flush_log never writes during a run)."""
    while True:
        await asyncio.sleep(every_ms / 1000)
        exe.flush_log()


async def usb_link(handler):
    import micropython
    micropython.kbd_intr(-1)  # binary frames may contain 0x03; see README for the REPL escape
    reader = link.PolledReader(sys.stdin.buffer)  # stdin's read(n) blocks for all n bytes
    writer = asyncio.StreamWriter(sys.stdout.buffer, {})
    await link.serve(reader, writer, handler)


def wifi(cfg, network=None):
    """Station up with power save off (no DTIM latency jitter on FIX) and hostname ergo-<id>."""
    if network is None:
        import network
    network.hostname("ergo-%d" % cfg.robot_id)  # before connect: DHCP sends it
    wlan = network.WLAN(network.STA_IF)
    wlan.active(True)
    wlan.config(pm=wlan.PM_NONE)
    if not wlan.isconnected():
        wlan.connect(cfg.wifi_ssid, cfg.wifi_password)
    return wlan


async def report_ip(wlan, name, timeout_s=30):
    """Print the address on USB once connected (the ESP32 port reconnects on its own)."""
    for _ in range(timeout_s * 4):
        if wlan.isconnected():
            print("ergofw: %s is %s" % (name, wlan.ifconfig()[0]))
            return True
        await asyncio.sleep(0.25)
    return False


async def tcp_client(reader, writer, handler, idle_timeout_s=60):
    """One host connection; an idle or broken one is closed quietly (no unretrieved exception)."""
    try:
        await link.serve(reader, writer, handler, idle_timeout_s=idle_timeout_s)
    except (asyncio.TimeoutError, OSError):
        pass


async def tcp_link(handler, cfg, network=None):
    wlan = wifi(cfg, network)
    asyncio.create_task(report_ip(wlan, "ergo-%d" % cfg.robot_id))

    async def client(reader, writer):
        await tcp_client(reader, writer, handler)

    await asyncio.start_server(client, "0.0.0.0", cfg.tcp_port)
    while True:
        await asyncio.sleep(3600)


def _stop_on_task_error(exe):
    """An asyncio exception handler: any task that dies stops the robot (F_INTERNAL)."""
    def handler(loop, context):
        exe.internal_fault(context.get("exception"))
    return handler


async def run(cfg, hw):
    _mkdir(cfg.store_dir)
    _mkdir(cfg.log_dir)
    store = store_mod.PlanStore(cfg.store_dir, cfg.robot_id, contract.from_config(cfg))
    exe = executive_mod.Executive(cfg, store, hw, cfg.log_dir)
    hw.attach_bumps(exe.bumps)
    handler = link.LinkHandler(cfg.robot_id, store, exe, board=hw)
    asyncio.get_event_loop().set_exception_handler(_stop_on_task_error(exe))
    hw.start_watchdog(cfg.wdt_timeout_ms)
    asyncio.create_task(control_task(exe, hw, 1000 // cfg.control_hz, hw.feed_watchdog))
    asyncio.create_task(log_flush_task(exe))
    try:
        if cfg.link == "tcp":
            handler.guard.log = print  # authentication refusals on the USB console (free in TCP mode)
            await tcp_link(handler, cfg)
        else:
            await usb_link(handler)
    finally:
        exe.stop(clock.ticks_ms())


def main():
    import micropython
    from ergofw import hardware
    micropython.alloc_emergency_exception_buf(100)  # report errors raised in the bump interrupt
    cfg = config.load()
    hw = hardware.Hardware(cfg)
    if hw.bump_pressed(0):
        print("ergofw: bump switch 0 held at reset, firmware not started")
        return
    try:
        asyncio.run(run(cfg, hw))
    finally:
        hw.stop_wheels()
        hw.tool_off()


if __name__ == "__main__":
    main()
