"""Bumps: stop at once, then a back-off and a random wait (the paper's full protocol, with the turn
and escape, on request), then rejoin the plan.

The interrupt handler (`BumpMonitor.hit`) only stops the wheels and sets a flag: no allocation;
the control task debounces and confirms the contact (`BumpMonitor.take`).
`Recovery` then runs from the control task: back off from the contact (the back-off doubling with
each bump in a row, `backoff_doublings` times at most, and going on while a switch still reads
closed, up to `backoff_max_ms`: the wheels, slewed at the acceleration limit behind the motors' lag,
may not have reversed when the time is up, and a contact that never opened closes no new switch
edge, so the robot would drive on into what it hit without another bump); from the
`escape_from`-th bump in a row on (1: always, the paper's protocol; 0: never, the default: in a
crowd the escape drives the robot into the next one, bench/results/nocomm.md) turn to a new
heading drawn uniformly from the half plane pointing away from the contact (for a frontal contact,
away from the current heading, as in the paper) and drive that way briefly; wait a random time, and
hand back to the executive, which rejoins the plan. The wait is uniform on [0, wait_max_ms x 2^(attempt - 1)) (the
window doubling, up to `wait_doublings` times, with each bump in a row that did not get the robot
back onto its plan: binary exponential back-off, as on a shared Ethernet). Heading and wait come
from a per-robot seeded xorshift generator, so robots that collide together draw independent
directions and leave at independent times (two robots whose plans cross at the same moment stop
coming back to the crossing together), and a run is reproducible in the simulator.
"""
import math
from array import array

from ergofw import clock

try:
    from micropython import const
except ImportError:  # CPython
    def const(x):
        return x

MASK32 = const(0xFFFFFFFF)

# recovery phases
P_IDLE = const(0)
P_BACKOFF = const(1)
P_TURN = const(2)
P_ESCAPE = const(3)
P_WAIT = const(4)


def mix32(h):
    """MurmurHash3's 32-bit finaliser: spreads nearby seeds (robot ids) apart."""
    h &= MASK32
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & MASK32
    h ^= h >> 13
    h = (h * 0xC2B2AE35) & MASK32
    h ^= h >> 16
    return h


class XorShift32:
    """Marsaglia's xorshift32 (13, 17, 5): same numbers under CPython and MicroPython."""

    def __init__(self, seed):
        s = mix32(seed)
        self.state = s if s else 0x9E3779B9

    def next_u32(self):
        x = self.state
        x ^= (x << 13) & MASK32
        x ^= x >> 17
        x ^= (x << 5) & MASK32
        self.state = x
        return x

    def uniform(self):
        """A float in [0, 1) with 24 random bits."""
        return (self.next_u32() >> 8) * (1.0 / 16777216.0)


def robot_rng(robot_id, seed=0):
    """The generator of robot robot_id for a run seed: distinct, reproducible streams."""
    return XorShift32(mix32(robot_id * 0x9E3779B1 + 0x632BE5AB) ^ mix32(seed + 0x5BD1E995))


def escape_heading(rng, contact_world_rad):
    """A heading uniform over the open half plane facing away from the contact direction."""
    return _wrap(contact_world_rad + 0.5 * math.pi + math.pi * rng.uniform())


def _wrap(a):
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


class BumpMonitor:
    """Collects switch hits from interrupts. `switch_angles_rad[i]`: direction of switch i's
    contact in the robot frame (0 = straight ahead, counter-clockwise positive).

    Once `attach(pressed)` gives it the pins (pressed(i) -> True while switch i is closed), it
    debounces: edges within `debounce_ms` of a switch's first edge are bounce; a contact counts
    only if the switch still reads closed when `take` runs after that settle time (else it was
    noise and the wheels resume); and a switch that made a contact is ignored until it has read
    open for `debounce_ms` (its release bounce, while the robot backs away, is not a new bump).
    Without pins every hit is a contact (unit tests); the simulator attaches its bodies' switches.
    """

    def __init__(self, switch_angles_rad, stop_wheels, debounce_ms=40, ticks_ms=clock.ticks_ms,
                 ticks_diff=clock.ticks_diff):
        self.switch_angles_rad = switch_angles_rad
        self._stop = stop_wheels
        self.debounce_ms = debounce_ms
        self._ticks_ms = ticks_ms
        self._ticks_diff = ticks_diff
        self._pressed = None
        n = len(switch_angles_rad)
        self._edge_ms = array("i", [0] * n)  # first edge of a pending hit / last edge while held
        self.held = 0      # switches in contact: edges ignored until they read open again
        self.pending = False
        self.mask = 0
        self.hits = 0      # edges seen
        self.ignored = 0   # edges taken as bounce

    def attach(self, pressed, ticks_ms=None):
        """pressed(index) -> bool: read switch index now (from the control task, not the IRQ).
        ticks_ms: the clock of the edges, if not the board's (the simulator's)."""
        self._pressed = pressed
        if ticks_ms is not None:
            self._ticks_ms = ticks_ms

    def hit(self, index):
        """Interrupt context: stop the wheels, note the switch. No allocation."""
        self.hits += 1
        bit = 1 << index
        if self._pressed is not None:
            if self.held & bit or self.mask & bit:
                if self.held & bit:
                    self._edge_ms[index] = self._ticks_ms()
                self.ignored += 1
                return
            self._edge_ms[index] = self._ticks_ms()
        self._stop()
        self.mask |= bit
        self.pending = True

    def handler(self, index):
        """A `Pin.irq` callback for switch index (built once, at setup, outside the interrupt)."""
        def _irq(pin):
            self.hit(index)
        return _irq

    def _settle(self, now_ms):
        # release held switches that have read open since their last edge settled; confirm or
        # drop pending hits whose settle time is over. Returns the confirmed mask.
        td = self._ticks_diff
        confirmed = 0
        for i in range(len(self.switch_angles_rad)):
            bit = 1 << i
            if self.held & bit and not self._pressed(i) and td(now_ms, self._edge_ms[i]) >= self.debounce_ms:
                self.held &= ~bit
            if self.mask & bit and td(now_ms, self._edge_ms[i]) >= self.debounce_ms:
                self.mask &= ~bit
                if self._pressed(i):
                    confirmed |= bit
                    self.held |= bit
                    self._edge_ms[i] = now_ms
        self.pending = self.mask != 0
        return confirmed

    def take(self, now_ms=None):
        """-> contact direction in the robot frame of the switches hit since the last take, or None."""
        if self._pressed is not None:
            if not self.pending and not self.held:
                return None
            mask = self._settle(self._ticks_ms() if now_ms is None else now_ms)
            if not mask:
                return None
        else:
            if not self.pending:
                return None
            mask = self.mask
            self.mask = 0
            self.pending = False
        cx = 0.0
        cy = 0.0
        for i in range(len(self.switch_angles_rad)):
            if mask & (1 << i):
                cx += math.cos(self.switch_angles_rad[i])
                cy += math.sin(self.switch_angles_rad[i])
        if cx == 0.0 and cy == 0.0:
            return 0.0
        return math.atan2(cy, cx)


class Recovery:
    """The de-correlation manoeuvre as a state machine stepped by the control task."""

    def __init__(self, rng, backoff_ms=400, backoff_mm_s=40.0, escape_ms=800, escape_mm_s=60.0,
                 turn_rad_s=2.0, turn_tol_rad=0.08, turn_timeout_ms=3000, wait_max_ms=0, wait_doublings=0,
                 escape_from=1, backoff_doublings=0, backoff_max_ms=0):
        self.rng = rng
        self.backoff_max_ms = backoff_max_ms  # the back-off goes on while in contact, up to this long
        self.backoff_doublings = backoff_doublings  # the back-off doubles with each bump in a row, this many times
        self.escape_from = escape_from  # the turn and escape from this bump in a row on (0: never)
        self._escape = True
        self.backoff_ms = backoff_ms
        self.backoff_mm_s = backoff_mm_s
        self.escape_ms = escape_ms
        self.escape_mm_s = escape_mm_s
        self.turn_rad_s = turn_rad_s
        self.turn_tol_rad = turn_tol_rad
        self.turn_timeout_ms = turn_timeout_ms
        self.wait_max_ms = wait_max_ms
        self.wait_doublings = wait_doublings
        self.wait_ms = 0
        self.phase = P_IDLE
        self.heading = 0.0
        self.contact = 0.0
        self._backoff_dir = -1.0
        self._elapsed = 0
        self._backoff_ms = backoff_ms
        self.count = 0

    def active(self):
        return self.phase != P_IDLE

    def wait_window_ms(self, attempt):
        """The wait is drawn uniform on [0, this) for the attempt-th bump in a row (1, 2, ...)."""
        n = attempt - 1
        if n < 0:
            n = 0
        elif n > self.wait_doublings:
            n = self.wait_doublings
        return self.wait_max_ms * (1 << n)

    def start(self, contact_robot_rad, heading_rad, attempt=1):
        """A new contact at contact_robot_rad (robot frame) while heading heading_rad (world);
        attempt: how many bumps in a row this is (the executive counts them)."""
        self.contact = _wrap(heading_rad + contact_robot_rad)
        self.heading = escape_heading(self.rng, self.contact)
        self.wait_ms = int(self.wait_window_ms(attempt) * self.rng.uniform())
        self._backoff_dir = -1.0 if math.cos(contact_robot_rad) >= 0.0 else 1.0
        self._escape = 0 < self.escape_from <= attempt
        n = attempt - 1 if attempt > 1 else 0
        self._backoff_ms = self.backoff_ms << (n if n < self.backoff_doublings else self.backoff_doublings)
        self.phase = P_BACKOFF
        self._elapsed = 0
        self.count += 1
        return self.heading

    def step(self, dt_ms, heading_rad, in_contact=False):
        """-> (v, w) to apply for the next dt_ms; the phase returns to P_IDLE when done. in_contact:
        a bump switch still reads closed (the back-off goes on, up to backoff_max_ms)."""
        self._elapsed += dt_ms
        if self.phase == P_BACKOFF:
            if self._elapsed < self._backoff_ms or (in_contact and self._elapsed < self.backoff_max_ms):
                return self._backoff_dir * self.backoff_mm_s, 0.0
            self.phase = P_TURN if self._escape else P_WAIT
            self._elapsed = 0
        if self.phase == P_TURN:
            err = _wrap(self.heading - heading_rad)
            if abs(err) > self.turn_tol_rad and self._elapsed < self.turn_timeout_ms:
                w = 4.0 * err
                if w > self.turn_rad_s:
                    w = self.turn_rad_s
                elif w < -self.turn_rad_s:
                    w = -self.turn_rad_s
                return 0.0, w
            self.phase = P_ESCAPE
            self._elapsed = 0
        if self.phase == P_ESCAPE:
            if self._elapsed < self.escape_ms:
                return self.escape_mm_s, 2.0 * _wrap(self.heading - heading_rad)
            self.phase = P_WAIT
            self._elapsed = 0
        if self.phase == P_WAIT:
            if self._elapsed < self.wait_ms:
                return 0.0, 0.0
            self.phase = P_IDLE
        return 0.0, 0.0
