"""One robot's part of a planner round, run wherever its solve runs (this process, a local solver
process or a Dask worker): solve the horizon NLP, check the steps to be executed, solve again with
more iterations if they are rejected, else fall back to a safe action; and the shifted warm start for
the next round. It is a pure function of its task, so where it runs never changes the plan, and the
round's checks and retries are shared between the solvers instead of queuing in the planner."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from ._nlp import HorizonNlp, NlpJob, NlpSettings
from .base import PlanningProblem, SafetyChecker, brake
from .stats import SolverStats

# the finishing window's objective is small (alpha = 1): unscaled, IPOPT called it acceptable after as
# few as 6 iterations (dog, two passes: 8.7e-6 against 8.3e-6 scaled). A block's ergodic term couples all
# its stages, so an exact or Gauss-Newton Hessian is a dense (2m)^2 block that MUMPS factorizes every
# iteration; IPOPT's limited-memory (L-BFGS) Hessian keeps the KKT system banded. Measured on one 300-step
# block (K = 8): Gauss-Newton 100 iterations 54 s, cost 0.112 -> 2.1e-2; L-BFGS 100 iterations 8.7 s,
# 2.2e-2; 300 iterations 25 s, 4.5e-3 (a history of 20 instead of 6: 4.0e-3 in 67 s)
FINISH_IPOPT = (("ipopt.obj_scaling_factor", 100.0), ("ipopt.hessian_approximation", "limited-memory"))
ACCEPT_STATUS = {"Solve_Succeeded", "Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded",
                 "Search_Direction_Becomes_Too_Small"}


@dataclass
class Warm:
    """A warm start: decision vector and multipliers."""

    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray


@dataclass(frozen=True)
class StepTask:
    """What a robot's step needs: the NLP's inputs, its state, last command and tool flag at the round's
    start, the steps it executes, and its previous plan's controls for the fallback."""

    job: NlpJob
    x0: np.ndarray
    u_prev: np.ndarray
    tool_on: bool
    steps: int
    plan_u: np.ndarray | None


@dataclass(frozen=True)
class FinishTask:
    """A block's solve on the final metric (planners/_finish.py): the robot's pose and last command at
    the block's start, the offset P of the known sums, the nearest peers' block centres (p, m, 2), its
    current block plan (controls (m, 2), states (m, 3)) as the warm start, the iteration cap, and the
    block's pinned end (the pose after it (3,) and the command that follows (2,)), or None at the run's
    end, where the robot brakes to rest."""

    x0: np.ndarray
    u_prev: np.ndarray
    P: np.ndarray
    peers: np.ndarray
    controls: np.ndarray
    states: np.ndarray
    max_iter: int
    end: tuple[np.ndarray, np.ndarray] | None = None


class StepResult(NamedTuple):
    """A robot's round: its plan's controls (n, 2) and states (n, 3) from the round's start, the tool
    flag, the next round's warm start (None when the whole horizon is executed) and the solver counts."""

    controls: np.ndarray
    states: np.ndarray
    tool_on: bool
    warm: Warm | None
    stats: SolverStats


class FinishResult(NamedTuple):
    """A finishing solve: its controls (m, 2) (None if not finite), IPOPT's status and iterations; the
    planner checks them."""

    controls: np.ndarray | None
    status: str
    iterations: int


class RobotStepper:
    """A built NLP and safety checker that run robots' steps; `RobotStepper(problem, settings)` is
    how every solver process builds its own."""

    def __init__(self, problem: PlanningProblem, settings: NlpSettings):
        self.nlp = HorizonNlp(problem, settings)
        self.checker = SafetyChecker(problem, self.nlp.sagitta_mm)
        self.E, self.n = problem.execute_steps, problem.horizon_steps
        self.problem, self._finishing = problem, {}

    def checked(self, w: np.ndarray, status: str, x0, u_prev, steps: int, tool_on: bool):
        """A solution's (controls, states) if IPOPT's answer is usable and its first `steps` are safe
        (the planner's acceptance test, also for the separation repair's re-solves), else None."""
        if status not in ACCEPT_STATUS or not np.all(np.isfinite(w)):
            return None
        cmd = self.checker.clip(u_prev, self.nlp.split(w)[0])
        states = self.checker.simulate(x0, cmd)
        return (cmd, states) if self.checker.safe(x0, cmd[:steps], states[:steps], tool_on) else None

    def finishing_nlp(self, steps: int, max_iter: int) -> HorizonNlp:
        """The NLP over a block of `steps`, capped at max_iter (built on first use; interpreted, since
        compiling a 300-step NLP takes minutes, and with IPOPT's limited-memory Hessian, FINISH_IPOPT)."""
        if (steps, max_iter) not in self._finishing:
            settings = self.nlp.settings
            self._finishing[steps, max_iter] = HorizonNlp(
                replace(self.problem, horizon_s=steps * self.problem.timestep_s),
                replace(settings, jit=False, hessian="ad", max_iter=max_iter,
                        ipopt_options=settings.ipopt_options + FINISH_IPOPT))
        return self._finishing[steps, max_iter]

    def finish(self, task: FinishTask) -> FinishResult:
        """A block's solve (the planner checks its answer): braking to rest at the run's end, else with
        the last pose fixed and the last command within an acceleration step of the next one."""
        m = len(task.controls)
        nlp = self.finishing_nlp(m, task.max_iter)
        a_dt, vmax = self.checker.a_dt, self.checker.vmax
        params = nlp.params(task.x0, task.u_prev, task.P, task.peers)
        w0 = nlp.pack(task.controls, task.states)
        if task.end is None:
            job = nlp.job(params, w0, nlp.lbg(0.0, 0.0), speed_limit=np.clip((m - np.arange(m)) * a_dt, 0.0, vmax))
        else:
            job = nlp.job(params, w0, nlp.lbg(0.0, 0.0))
            pose, u_next = task.end
            lbx, ubx = job.lbx.copy(), job.ubx.copy()
            last = nlp.stage_slice(m - 1)
            lbx[last] = np.r_[np.maximum(u_next - a_dt, -vmax), pose]
            ubx[last] = np.r_[np.minimum(u_next + a_dt, vmax), pose]
            job = replace(job, lbx=lbx, ubx=ubx)
        sol = nlp.solve(job)
        return FinishResult(nlp.split(sol.w)[0] if np.all(np.isfinite(sol.w)) else None, sol.status, sol.iterations)

    def __call__(self, task: StepTask | FinishTask) -> StepResult | FinishResult:
        """The robot's round; a FinishTask goes to `finish`."""
        if isinstance(task, FinishTask):
            return self.finish(task)
        nlp = self.nlp
        stats = SolverStats()
        for max_iter in (None, nlp.settings.retry_iter):   # a rejected step is solved again, longer (rare)
            sol = nlp.solve(task.job, max_iter=max_iter)
            stats += SolverStats(solves=1, iterations=sol.iterations, retries=int(max_iter is not None))
            accepted = self.checked(sol.w, sol.status, task.x0, task.u_prev, task.steps, task.tool_on)
            if accepted is not None:
                cmd, states = accepted
                return StepResult(cmd, states, task.tool_on, self._warm(cmd, states, sol.lam_x, sol.lam_g), stats)
        cmd, states, tool, used = fallback(self.checker, task.plan_u, task.x0, task.u_prev, self.E, self.n,
                                           task.tool_on)
        stats += used + SolverStats(failures=1)
        return StepResult(cmd, states, tool, self._warm(cmd, states, np.zeros(nlp.nw), np.zeros(nlp.ng)), stats)

    def _warm(self, cmd, states, lam_x, lam_g) -> Warm | None:
        """The next round's warm start: plan and multipliers shifted by the executed steps, the tail
        repeating the last stage (None when the whole horizon is executed)."""
        E = self.E
        if E >= self.n:
            return None
        shifted_u = np.vstack([cmd[E:], np.repeat(cmd[-1:], E, axis=0)])
        return Warm(self.nlp.pack(shifted_u, self.checker.simulate(states[E - 1], shifted_u)),
                    *self.nlp.shift_multipliers(lam_x, lam_g, E))


def fallback(checker: SafetyChecker, plan_u, x0, u_prev, E, n, tool_on):
    """A safe action when a solve fails: the previous plan's tail, else braking, else braking with
    the tool lifted. Returns controls (n, 2), states (n, 3), the tool flag and the fallback's count."""
    if plan_u is not None and len(plan_u) >= 2 * E:
        cmd = checker.clip(u_prev, np.vstack([plan_u[E:], np.repeat(plan_u[-1:], E, axis=0)]))
        states = checker.simulate(x0, cmd)
        if checker.safe(x0, cmd[:E], states[:E], tool_on):
            return cmd, states, tool_on, SolverStats(fallbacks_shift=1)
    cmd = brake(u_prev, n, checker.a_dt)
    states = checker.simulate(x0, cmd)
    if checker.safe(x0, cmd[:E], states[:E], tool_on):
        return cmd, states, tool_on, SolverStats(fallbacks_stop=1)
    return cmd, states, False, SolverStats(fallbacks_stop=1, fallbacks_lifted=1)
