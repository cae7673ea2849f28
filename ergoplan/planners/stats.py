"""What a planner's solver did: a typed record of counts, summed round by round and written whole into
the plan's manifest ("solver"). The counts are fixed by the run, not by where or how fast it was
solved, so the manifest stays deterministic; the wall time and the notes travel alongside, for the
build record and the compile's messages, and stay out of the manifest."""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass(frozen=True)
class SolverStats:
    """Counts of one run (or one step of it: records add up with `+`)."""

    solves: int = 0                # NLP solves (ergodic), candidate evaluations (raster)
    failures: int = 0              # steps no solve answered (ergodic), steps with no admissible command (smc)
    wall_s: float = 0.0            # time spent planning; not in the manifest
    iterations: int = 0            # IPOPT iterations over all solves
    retries: int = 0               # solves again with more iterations after a rejected step
    fallbacks_shift: int = 0       # failed steps answered by the previous plan's tail
    fallbacks_stop: int = 0        # failed steps answered by braking to a stop
    fallbacks_lifted: int = 0      # ... of which braking was not provably safe, so the tool was lifted
    separation_repairs: int = 0    # re-solves of a robot that came too close to a peer
    separation_brakes: int = 0     # ... of which the robot braked instead
    notes: tuple[str, ...] = ()    # what a planner reports beyond the counts (e.g. dimples that do not fit)

    def __add__(self, other: "SolverStats") -> "SolverStats":
        return SolverStats(**{name: getattr(self, name) + getattr(other, name) for name in _SUMMED})

    @property
    def mean_iterations(self) -> float:
        return self.iterations / max(self.solves, 1)

    def manifest_entry(self) -> dict[str, int]:
        """Every count, for the manifest's "solver" entry (not the wall time, not the notes)."""
        return {name: int(getattr(self, name)) for name in COUNTS}


_SUMMED = tuple(f.name for f in fields(SolverStats))
COUNTS = tuple(name for name in _SUMMED if name not in ("wall_s", "notes"))
