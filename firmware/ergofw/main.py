"""Robot entry point: wires hardware, store, executive and link, and runs them with asyncio.

Copy to the board's root as /main.py (the package goes to /lib/ergofw/). Hold bump switch 0
pressed while the board resets to skip the firmware and keep the REPL (for mpremote).
"""
import asyncio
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


async def control_task(exe, hw, period_ms):
    next_t = clock.ticks_ms()
    while True:
        now = clock.ticks_ms()
        exe.step(now)
        hw.service(now)
        hw.set_led(exe.busy())
        next_t = clock.ticks_add(next_t, period_ms)
        wait = clock.ticks_diff(next_t, clock.ticks_ms())
        if wait < 0:
            next_t = clock.ticks_ms()  # overran: do not try to catch up with a burst
            wait = 0
        await asyncio.sleep_ms(wait) if hasattr(asyncio, "sleep_ms") else await asyncio.sleep(wait / 1000)


async def log_flush_task(exe, every_ms=2000):
    while True:
        await asyncio.sleep(every_ms / 1000)
        exe.flush_log()


async def usb_link(handler):
    import micropython
    micropython.kbd_intr(-1)  # binary frames may contain 0x03; see README for the REPL escape
    reader = asyncio.StreamReader(sys.stdin.buffer)
    writer = asyncio.StreamWriter(sys.stdout.buffer, {})
    await link.serve(reader, writer, handler)


def _wifi(cfg):
    import network
    wlan = network.WLAN(network.STA_IF)
    wlan.active(True)
    if not wlan.isconnected():
        wlan.connect(cfg.wifi_ssid, cfg.wifi_password)
    return wlan


async def tcp_link(handler, cfg):
    _wifi(cfg)

    async def client(reader, writer):
        await link.serve(reader, writer, handler, idle_timeout_s=60)

    await asyncio.start_server(client, "0.0.0.0", cfg.tcp_port)
    while True:
        await asyncio.sleep(3600)


async def run(cfg, hw):
    _mkdir(cfg.store_dir)
    _mkdir(cfg.log_dir)
    store = store_mod.PlanStore(cfg.store_dir, cfg.robot_id, contract.from_config(cfg))
    exe = executive_mod.Executive(cfg, store, hw, cfg.log_dir)
    hw.attach_bumps(exe.bumps)
    handler = link.LinkHandler(cfg.robot_id, store, exe, board=hw)
    asyncio.create_task(control_task(exe, hw, 1000 // cfg.control_hz))
    asyncio.create_task(log_flush_task(exe))
    try:
        if cfg.link == "tcp":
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
