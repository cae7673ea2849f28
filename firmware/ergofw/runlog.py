"""The run's log on the robot: one RAM buffer for the run, written to flash only while halted.

No flash in the control path: on the ESP32-S3 a flash write stalls the cache, both cores and the
bump interrupt, so the executive logs to a `log.RamLog` (allocated at START, big enough for the
plan, reused between runs) and asks `RunLog.save` only while the robot is halted (a stopping fault,
a pause, STOP, DONE). The first save of a run moves the previous run.log to run.prev. A log that
cannot be kept (no RAM for it, entries dropped, flash full) sets F_LOG_LOST.
"""
import os

from ergofw import faults as faults_mod
from ergofw import log as log_mod

LOG_FILE = "run.log"
PREV_LOG_FILE = "run.prev"


class RunLog:
    """cfg: the robot's config (robot_id, log_ram_entries, pose_log_ms, dimple_rate_hz). faults: the
    executive's faults.FaultMonitor (F_LOG_LOST). log_dir: folder for run.log (None: no log).
    `current` is the log being written (a log.RamLog) or None."""

    def __init__(self, cfg, faults, log_dir=None):
        self.cfg = cfg
        self.faults = faults
        self.log_dir = log_dir
        self.current = None
        self._ram = None  # log.RamLog, kept between runs (allocated once)

    def path(self):
        if self.log_dir is None:
            return None
        return self.log_dir.rstrip("/") + "/" + LOG_FILE

    def capacity(self, end_ms, position_trigger):
        """Entries for a plan of end_ms: poses and dimples (and, with the position trigger, every
        planned dimple's fate) over 1.5 times its duration, plus events."""
        cfg = self.cfg
        if cfg.log_ram_entries:
            return cfg.log_ram_entries
        per_s = 1000.0 / cfg.pose_log_ms + cfg.dimple_rate_hz * (2 if position_trigger else 1)
        return int(1.5 * end_ms * 0.001 * per_s) + 256

    def prepare(self, end_ms, position_trigger):
        """At START, before the run: a RAM log big enough for the plan (allocated once, reused)."""
        if self.log_dir is None:
            return
        need = self.capacity(end_ms, position_trigger)
        if self._ram is not None and self._ram.capacity >= need:
            return
        self._ram = None
        while True:
            try:
                self._ram = log_mod.RamLog(need)
                return
            except MemoryError:
                if need < 512:
                    return  # no log this run: F_LOG_LOST at its start
                need //= 2

    def open(self, plan_sha256):
        """A new run: close the last log and start one in the RAM buffer; returns it (None if there is
        no buffer)."""
        self.close()
        if self._ram is None:
            if self.log_dir is not None:
                self.faults.set(faults_mod.F_LOG_LOST)  # no RAM for a log
            return None
        self._ram.reset(self.cfg.robot_id, plan_sha256)
        self.current = self._ram
        return self.current

    def save(self):
        """Write the current log's new bytes to log_dir/run.log (the first save of a run moves the
        previous run.log to run.prev). Only while halted. An OSError (ENOSPC) sets F_LOG_LOST and
        leaves the bytes in RAM; the robot stays as it is."""
        lg = self.current
        if lg is None:
            return
        if lg.dropped:
            self.faults.set(faults_mod.F_LOG_LOST)
        if not lg.unsaved():
            return
        path = self.path()
        try:
            if lg.saved() == 0:
                prev = self.log_dir.rstrip("/") + "/" + PREV_LOG_FILE
                try:
                    os.remove(prev)
                except OSError:
                    pass
                try:
                    os.rename(path, prev)
                except OSError:
                    pass
            f = open(path, "wb" if lg.saved() == 0 else "ab")
            try:
                lg.save(f)
            finally:
                f.close()
        except OSError:
            self.faults.set(faults_mod.F_LOG_LOST)

    def close(self):
        """The run is over: save what is left (the bytes stay in RAM if they cannot be saved)."""
        if self.current is not None:
            self.save()
            self.current = None

    def data(self):
        """The run's log from RAM (a memoryview) while it is being written or could not be saved;
        None when the file holds it all."""
        if self.current is not None:
            return self.current.data()
        if self._ram is not None and self._ram.unsaved():
            return self._ram.data()
        return None
