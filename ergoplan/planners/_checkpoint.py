"""The ergodic planner's run state between rounds, and its checkpoint: that state pickled with a
fingerprint of the problem and the settings, so `--resume` continues only the very run it saved."""

from __future__ import annotations

import dataclasses
import hashlib
import pickle
from dataclasses import dataclass, replace

import numpy as np
import shapely

from ..files import atomic_write_bytes
from .base import PlanningError, PlanningProblem
from .ergodic_settings import ErgodicSettings
from .stats import SolverStats

CHECKPOINT_FORMAT = "ergoplan-checkpoint/7"      # 7: with the held rounds (6: the escapes' state)


@dataclass
class RunState:
    """What a run carries from one round to the next; a checkpoint is this state, pickled, with the
    output's (its sums and where its files end). A solve is a pure function of its inputs, so a run
    resumed from it ends with the same files. Only the held rounds (those the finishing window and the
    refinement re-plan before they are written) grow with the run's length."""

    rnd: int
    x_now: np.ndarray          # (N, 3) poses at the round's start
    tool_last: np.ndarray      # (N,) tool flag of the last executed step
    hist_sum: np.ndarray       # (N, K, K) time-weighted tool-on coefficient sums
    hist_time: np.ndarray      # (N,)
    u_prev: np.ndarray         # (N, 2)
    plan_u: list               # current plan per robot: controls (n, 2) from the round's start
    plan_x: list               # ... and the states (n, 3) after each step
    warm: list
    stats: SolverStats
    output: dict | None = None
    escapes: object | None = None       # _escape.EscapeState (None: a fresh one)
    held: list = dataclasses.field(default_factory=list)   # rounds (poses, wheels, tools) not yet written
    held_known: object | None = None    # _finish.Known: what lies before the held rounds

    @classmethod
    def initial(cls, problem: PlanningProblem) -> "RunState":
        """A fresh run; a continuation's history (problem.prior_coefficients over prior_time_s) is known
        history from the start: shared out equally with full communication (the collective sum is the
        whole prior), each robot's own without (each was told, offline, what had been placed)."""
        N, K = problem.n_robots, problem.basis.K
        hist_sum, hist_time = np.zeros((N, K, K)), np.zeros(N)
        prior_s = float(problem.prior_time_s) if problem.prior_coefficients is not None else 0.0
        if prior_s > 0:
            share = prior_s / N if problem.communication == "full" else prior_s
            hist_sum += share * np.asarray(problem.prior_coefficients, float)
            hist_time += share
        return cls(0, np.array(problem.start_poses, float), np.zeros(N, dtype=bool), hist_sum,
                   hist_time, np.zeros((N, 2)), [None] * N, [None] * N, [None] * N, SolverStats())


def run_fingerprint(problem: PlanningProblem, settings: ErgodicSettings) -> str:
    """Hash of what the plan depends on (not where it is solved or how often it is saved), from the
    values themselves: pickle's bytes also depend on which equal objects happen to be shared and on
    state a geometry carries (a prepared region), so the same job could fingerprint differently."""
    relevant = replace(settings, workers=1, cluster=None, checkpoint=None, resume=False, checkpoint_every_s=0.0)
    return hashlib.sha256(repr(canonical((problem, relevant))).encode()).hexdigest()


def canonical(value):
    """A plain, deterministic description of a value: dataclasses field by field, arrays by their bytes."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return (type(value).__name__,) + tuple((f.name, canonical(getattr(value, f.name)))
                                               for f in dataclasses.fields(value))
    if isinstance(value, np.ndarray):
        data = np.ascontiguousarray(value)
        return ("array", str(data.dtype), data.shape, hashlib.sha256(data.tobytes()).hexdigest())
    if isinstance(value, shapely.Geometry):
        return ("geometry", shapely.to_wkb(value, hex=True))
    if isinstance(value, (list, tuple)):
        return tuple(canonical(v) for v in value)
    if isinstance(value, dict):
        return tuple(sorted((str(k), canonical(v)) for k, v in value.items()))
    if isinstance(value, (bool, int, float, str, type(None))):
        return value
    raise TypeError(f"run_fingerprint: no canonical form for {type(value).__name__}")


def save_checkpoint(path: str, fingerprint: str, state: RunState) -> None:
    """Written to a temporary file and renamed: an interrupt never leaves half a checkpoint."""
    atomic_write_bytes(path, pickle.dumps({"format": CHECKPOINT_FORMAT, "fingerprint": fingerprint,
                                           "state": state}, protocol=4))


def load_checkpoint(path: str, fingerprint: str) -> RunState:
    """The saved state, if it is a checkpoint of this very problem and these settings."""
    try:
        with open(path, "rb") as fh:
            saved = pickle.load(fh)
    except FileNotFoundError:
        raise PlanningError(f"{path}: no checkpoint to resume from") from None
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ValueError) as exc:
        raise PlanningError(f"{path}: not a readable checkpoint ({exc})") from None
    if not isinstance(saved, dict) or saved.get("format") != CHECKPOINT_FORMAT:
        raise PlanningError(f"{path}: not an ergoplan checkpoint of this version")
    if saved["fingerprint"] != fingerprint:
        raise PlanningError(f"{path}: the checkpoint is of a different job or planner settings")
    return saved["state"]
