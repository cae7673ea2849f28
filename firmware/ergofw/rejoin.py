"""After a bump: where the robot rejoins its plan, and the plan's schedule from then on.

The plan clock stops while the robot is away (the bump manoeuvre, the drive back) and catches up
(bounded) afterwards. Where it rejoins is `bump_rejoin`:
- "shift": it rejoins where it left and its plan's schedule is delayed by the time it was
  away plus a random shift, uniform on [0, shift_max_ms x 2^min(attempt - 1, shift_doublings)):
  no catch-up, so two robots whose plans crossed at the same moment now reach the crossing at
  independent times (the paper's random-wait protocol applied to the plan clock), and no part of
  the plan is skipped;
- "skip": it rejoins where its plan is now (the plan clock skips ahead to the schedule, at most
  `max_skip_ms`): the spot each robot left is on the other's way, and going back there
  re-creates the collision, but the schedule stays correlated with the other robots';
- "schedule" (default): it rejoins its plan where the schedule is now (the skip unbounded) and
  catches up the drive back: the robots' plans keep clear of each other only on their common
  schedule (without communication they share the whole sheet and pass within a few mm much of the
  time), so a robot that falls out of step, or stands in a long manoeuvre, is in the others' way;
  back in step, it is not. The part skipped goes to the make-up list. With the default manoeuvre
  (`escape_from` 0) that is a short straight back-off and a short random wait, the window doubling
  with each bump in a row (the tie-break when the contact persists), so the robot barely leaves
  its path: the paper's random-heading escape, in a crowd, drives it into the next robot
  (bench/results/nocomm.md). Two plans through one point at one moment are not resolved so (the
  robots press against each other until a fault).
The executive logs what is decided here (EV_SKIP, EV_SHIFT) and tells the dimpler of a skip.
"""


class Rejoin:
    """One run's schedule after bumps. cfg: the robot's config (bump_rejoin, max_skip_ms, shift_*).
    rng: the robot's bump.XorShift32. plan_clock: the executive's tracking.PlanClock (a skip moves
    it). skipped_ms: plan time skipped in this run; shifted_ms: schedule delay added in this run
    (shift); schedule_offset_ms: the plan's schedule is run time minus this; shift_pending_ms:
    shift's random delay, added when the robot is back on its plan."""

    def __init__(self, cfg, rng, plan_clock):
        self.cfg = cfg
        self.rng = rng
        self.plan_clock = plan_clock
        self.reset()

    def reset(self):
        """A new run: on schedule, nothing skipped or shifted."""
        self.skipped_ms = 0
        self.shifted_ms = 0
        self.schedule_offset_ms = 0
        self.shift_pending_ms = 0

    def recovered(self, run_ms, end_ms, bumps_in_row):
        """The bump manoeuvre is over (the bumps_in_row-th bump in a row): shift draws its delay (and,
        from shift_skip_after bumps in a row, a random skip); skip and schedule move the plan clock
        to the schedule, skip at most max_skip_ms ahead. A skip stops at the plan's end (end_ms).
        Returns the plan time skipped (ms), 0 if none."""
        cfg = self.cfg
        if cfg.bump_rejoin == "shift":
            n = bumps_in_row - 1
            n = 0 if n < 0 else (cfg.shift_doublings if n > cfg.shift_doublings else n)
            self.shift_pending_ms = 1 + int(cfg.shift_max_ms * (1 << n) * self.rng.uniform())
            k = bumps_in_row - cfg.shift_skip_after
            if cfg.shift_skip_after > 0 and k >= 0:
                span = cfg.shift_skip_ms * (1 << (k if k < 8 else 8))
                if span > cfg.shift_skip_max_ms:
                    span = cfg.shift_skip_max_ms
                return self._skip_by(span * self.rng.uniform(), end_ms)
            return 0
        skip = run_ms - self.schedule_offset_ms - self.plan_clock.t_ms
        if cfg.bump_rejoin != "schedule" and skip > cfg.max_skip_ms:
            skip = cfg.max_skip_ms
        return self._skip_by(skip, end_ms)

    def _skip_by(self, skip, end_ms):
        if self.plan_clock.t_ms + skip > end_ms:
            skip = end_ms - self.plan_clock.t_ms
        if skip < 1.0:
            return 0
        self.plan_clock.t_ms += skip
        self.skipped_ms += int(skip)
        return skip

    def shift(self, run_ms):
        """Back on the plan after a bump (shift): the schedule is delayed so that it is the plan
        clock plus the random delay drawn (the plan clock holds for that long, then runs on).
        Returns the delay added (ms)."""
        old = self.schedule_offset_ms
        self.schedule_offset_ms = int(run_ms - self.plan_clock.t_ms) + self.shift_pending_ms
        self.shifted_ms += self.schedule_offset_ms - old
        self.shift_pending_ms = 0
        return self.schedule_offset_ms - old
