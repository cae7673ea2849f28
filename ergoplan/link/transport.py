"""Byte transports to a robot: one small interface, a pyserial implementation, room for BLE beside it.

A transport moves bytes and nothing else: framing, retries and resuming live in `client`. Addresses are
pyserial URLs (`/dev/ttyACM0`, `COM3`, `socket://host:port`, `rfc2217://host:port`, `loop://`, ...),
opened with `serial.serial_for_url`; another scheme can register its own opener in `OPENERS` (a BLE
transport over the Nordic UART Service would be `ble://<address>` through bleak).
"""

from __future__ import annotations

import importlib
import importlib.util
import re
import socket
from typing import Protocol

from ..errors import InputError, RobotError

DEFAULT_BAUD = 115200
PYSERIAL_SCHEMES = ("socket", "rfc2217", "loop", "spy", "hwgrep", "alt", "cp2110")
_HOST_PORT = re.compile(r"^(?:\[([0-9A-Fa-f:.]+)\]|([A-Za-z0-9._-]+)):(\d{1,5})(?:[/?].*)?$")


class TransportError(RobotError):
    """The transport could not be opened, or failed while open (exit 4)."""


class TransportClosed(TransportError):
    """The peer closed the connection (or the device went away): reconnect and resume."""


class Transport(Protocol):
    """What the client needs from a byte link. Every wait is bounded by the caller's timeout."""

    address: str

    def open(self, timeout_s: float) -> None:
        """Connect; TransportError if that is not possible within about timeout_s."""

    def write(self, data: bytes) -> None:
        """Send all of data (bounded by the write timeout); TransportClosed if the link is gone."""

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        """Up to max_bytes: waits at most timeout_s for the first byte, b"" if none came;
        TransportClosed if the peer closed."""

    def close(self) -> None:
        """Close; never raises."""


def scheme_of(address: str) -> str:
    return address.split("://", 1)[0].lower() if "://" in address else ""


def check_address(address: str) -> str:
    """The address, stripped, if its syntax is one a transport can open; else an InputError (exit 2).

    Device paths are not checked for existence here: a robot that is not plugged in is a robot error
    (exit 4) at connect time, reported with the others.
    """
    addr = address.strip()
    if not addr:
        raise InputError("empty robot address")
    scheme = scheme_of(addr)
    if not scheme:
        if "://" in addr or (":" in addr and not addr.startswith("/")):
            raise InputError(f"robot address {address!r}: not a device path or a URL like socket://host:port")
        return addr
    if scheme in OPENERS:
        if not _opener_available(scheme):
            raise InputError(f"robot address {address!r}: the {scheme} transport is not installed "
                             f"(it would be the module {OPENERS[scheme][0]})")
        return addr
    if scheme not in PYSERIAL_SCHEMES:
        allowed = ", ".join(sorted(set(PYSERIAL_SCHEMES) | set(OPENERS)))
        raise InputError(f"robot address {address!r}: unknown scheme {scheme!r} (allowed: {allowed}, "
                         "or a device path such as /dev/ttyACM0)")
    if scheme in ("socket", "rfc2217"):
        m = _HOST_PORT.match(addr.split("://", 1)[1])
        if not m or not 0 < int(m.group(3)) < 65536:
            raise InputError(f"robot address {address!r}: expected {scheme}://HOST:PORT with a port in 1..65535")
    return addr


class SerialTransport:
    """Any pyserial URL or device path, through `serial.serial_for_url`."""

    def __init__(self, address: str, baudrate: int = DEFAULT_BAUD, write_timeout_s: float = 5.0):
        self.address = address
        self.baudrate = baudrate
        self.write_timeout_s = write_timeout_s
        self._port = None
        self._timeout = None

    def open(self, timeout_s: float) -> None:
        import serial

        try:
            port = serial.serial_for_url(self.address, baudrate=self.baudrate, timeout=timeout_s,
                                         write_timeout=self.write_timeout_s, do_not_open=True)
            if hasattr(port, "exclusive") and not scheme_of(self.address):
                port.exclusive = True  # two uploads must not interleave frames on one serial port
            # pyserial's socket handler bounds its connect by its own POLL_TIMEOUT (5 s)
            port.open()
        except (serial.SerialException, ValueError, OSError) as exc:
            raise TransportError(f"cannot open the link: {_reason(exc)}") from None
        self._port = port
        self._timeout = timeout_s
        try:
            port.reset_input_buffer()
        except Exception:
            pass

    def _set_timeout(self, timeout_s: float) -> None:
        if self._timeout != timeout_s:
            self._port.timeout = timeout_s
            self._timeout = timeout_s

    def write(self, data: bytes) -> None:
        import serial

        if self._port is None:
            raise TransportClosed("the link is not open")
        try:
            self._port.write(data)
            self._port.flush()
        except serial.SerialTimeoutException:
            raise TransportError(f"write timed out after {self.write_timeout_s:g} s") from None
        except (serial.SerialException, OSError) as exc:
            raise TransportClosed(f"link lost: {_reason(exc)}") from None

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        import serial

        if self._port is None:
            raise TransportClosed("the link is not open")
        try:
            self._set_timeout(max(0.0, timeout_s))
            first = self._port.read(1)
            if not first:
                return b""
            self._set_timeout(0)  # then whatever else is already there, without waiting
            return first + self._port.read(max_bytes - 1)
        except (serial.SerialException, OSError) as exc:
            raise TransportClosed(f"link lost: {_reason(exc)}") from None

    def close(self) -> None:
        port, self._port = self._port, None
        if port is None:
            return
        sock = getattr(port, "_socket", None)
        if scheme_of(self.address) == "socket" and sock is not None:
            # pyserial's socket close() sleeps 0.3 s "in case of quick reconnects"; a robot needs no
            # such pause, so close the socket here and leave pyserial nothing to do
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()
            port._socket = None
            port.is_open = False
            return
        try:
            port.close()
        except Exception:
            pass


def _reason(exc: BaseException) -> str:
    text = str(exc)
    # pyserial wraps the OS error: "Could not open port X: [Errno 111] Connection refused"
    m = re.search(r"\[Errno -?\d+\] (.*)$", text)
    return m.group(1) if m else (text or type(exc).__name__)


# scheme -> (module, class) of transports that are not pyserial's; the class takes (address, **options)
# and implements Transport. BLE (bleak, Nordic UART Service) goes here as ergoplan/link/ble.py.
OPENERS: dict[str, tuple[str, str]] = {"ble": ("ergoplan.link.ble", "BleTransport")}


def _opener_available(scheme: str) -> bool:
    try:
        return importlib.util.find_spec(OPENERS[scheme][0]) is not None
    except (ImportError, ValueError):
        return False


def make_transport(address: str, baudrate: int = DEFAULT_BAUD) -> Transport:
    """The transport for an address (checked with `check_address`); not yet opened."""
    addr = check_address(address)
    scheme = scheme_of(addr)
    if scheme in OPENERS:
        module, name = OPENERS[scheme]
        return getattr(importlib.import_module(module), name)(addr)
    return SerialTransport(addr, baudrate=baudrate)
