"""The ergodic planner's options (planners/ergodic.py's docstring says what each does and what was
measured), apart so that the planner's parts (checkpoint, finishing window) can name them."""

from __future__ import annotations

from dataclasses import dataclass, field

from ._nlp import NlpSettings


@dataclass(frozen=True)
class ErgodicSettings:
    """Planner options: the NLP's tuning, how many worker processes solve a round's robots, the
    history gain (alpha) with an optional cap on the known time it scales, and whether the separation
    weight follows the ergodic term (see the module docstring)."""

    nlp: NlpSettings = field(default_factory=NlpSettings)
    workers: int = 1
    history_cap_s: float | None = None
    history_gain: float = 20.0
    scale_separation: bool = False
    cluster: str | None = None
    repair_separation: bool = True
    checkpoint: str | None = None        # file the run's state is saved to between rounds
    checkpoint_every_s: float = 60.0     # wall time between saves
    resume: bool = False                 # start from `checkpoint` instead of the beginning
    finish_s: float = 60.0               # the last finish_s (at most a fifth of the run, at least 20 s)
    finish_passes: int = 3               # ... are re-planned on the final metric in this many turns of every robot
    finish_iter: int = 300               # ... each a solve capped at this many iterations
    refine_sweeps: int = 1               # then the whole run, in blocks of about refine_s, is re-planned on
    refine_s: float = 60.0               # ... the final metric this many times over (runs with a window)
    refine_iter: int = 300               # ... each a solve capped at this many iterations
    escape_stand_s: float = 6.0          # a robot whose tool went less than escape_stand_mm in this long
    escape_stand_mm: float = 30.0        # ... (tool on) escapes (planners/_escape.py; 0 s: off)
    escape_s: float = 20.0               # ... for at most this long (planners/_escape.py)
