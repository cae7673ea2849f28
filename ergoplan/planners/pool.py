"""Where a round's robot steps run: in this process, in local worker processes, or on a Dask cluster.

A step is a robot's solve with its checks, retry and fallback (planners/_step.py). Every worker builds
its stepper (the horizon NLP: CasADi build and, with jit, compile) once, as `type(local)(problem,
settings)` of the planner's own, and keeps it for the whole run; per round only the step inputs
(parameters, warm start, bounds, state) and the results travel. A step is a pure function of its
inputs, so the plan does not depend on where it ran: a Dask run is byte-identical to a local one, and
a round whose worker died is simply run again elsewhere.
"""

from __future__ import annotations

import multiprocessing
import os
import time

from ..errors import InputError
from ._nlp import NlpSettings

CLUSTER_ENV = "ERGOPLAN_CLUSTER"
DASK_RETRIES = 3


class ClusterError(InputError, RuntimeError):
    """The Dask cluster could not be used (unreachable, no workers, workers lost); a one-line message, exit 2
    (a bad --cluster / ERGOPLAN_CLUSTER, like any bad flag)."""


def one_line(error: BaseException) -> str:
    """An exception as `Type: first line of its message`."""
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0] if text else ''}".rstrip(": ")


def connect(address: str, timeout_s: float):
    """A distributed.Client of the scheduler at address, or a one-line ClusterError."""
    try:
        from distributed import Client
    except ImportError as exc:
        raise ClusterError("a Dask cluster needs the 'distributed' package (pip install "
                           "'dask[distributed]')") from exc
    try:
        return Client(address, timeout=f"{timeout_s:g}s")
    except OSError as exc:   # TimeoutError included
        raise ClusterError(f"cannot reach the Dask cluster at {address}: {one_line(exc)}") from None


def _run_each(stepper, tasks: list) -> list:
    return [stepper(task) for task in tasks]


def _serve(conn, kind, problem, settings: NlpSettings) -> None:
    """A local solver process: build its stepper once, then run batches until told to stop."""
    stepper = kind(problem, settings)
    conn.send("ready")
    while True:
        tasks = conn.recv()
        if tasks is None:
            break
        try:
            conn.send(("ok", _run_each(stepper, tasks)))
        except Exception as exc:  # reported to the planner, which fails the run with it
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
    conn.close()


class InlinePool:
    """Runs the steps in this process with the planner's own stepper."""

    def __init__(self, stepper):
        self.stepper = stepper

    def solve_all(self, tasks: list) -> list:
        return _run_each(self.stepper, tasks)

    def shutdown(self) -> None:
        pass


class ProcessPool:
    """`workers` solvers on this machine: this process and workers - 1 child processes, each with its
    own stepper. Robot i is stepped by solver i mod workers (0 is this process), so per round each
    child gets one batch over a pipe and returns one; this process runs its share meanwhile instead of
    waiting (measured: a task queue per solve cost about a third of the round's time)."""

    def __init__(self, problem, settings: NlpSettings, stepper, workers: int):
        self.stepper = stepper
        ctx = multiprocessing.get_context("fork")
        self.conns, self.procs = [], []
        for _ in range(workers - 1):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=(child, type(stepper), problem, settings), daemon=True)
            proc.start()
            child.close()
            self.conns.append(parent)
            self.procs.append(proc)
        for conn in self.conns:
            self._receive(conn)

    def _receive(self, conn):
        try:
            return conn.recv()
        except (EOFError, OSError):
            raise RuntimeError("a local solver process died; the plan was not written") from None

    def solve_all(self, tasks: list) -> list:
        solvers = len(self.conns) + 1
        for w, conn in enumerate(self.conns, start=1):
            conn.send(tasks[w::solvers])
        results = [None] * len(tasks)
        results[0::solvers] = _run_each(self.stepper, tasks[0::solvers])
        for w, conn in enumerate(self.conns, start=1):
            status, batch = self._receive(conn)
            if status != "ok":
                raise RuntimeError(f"a local solver process failed: {batch}")
            results[w::solvers] = batch
        return results

    def shutdown(self) -> None:
        for conn in self.conns:
            try:
                conn.send(None)
            except OSError:
                pass
        for proc in self.procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()


class SolverActor:
    """A Dask actor holding one built stepper on its worker."""

    def __init__(self, kind, problem, settings: NlpSettings):
        self.stepper = kind(problem, settings)

    def solve_batch(self, tasks: list) -> list:
        """A round's steps for this actor's robots in one call (one message each way per round)."""
        return _run_each(self.stepper, tasks)


class DaskPool:
    """One solver actor per Dask worker; robot i's solves go to actor i mod the actor count, one batch
    per actor and round.

    A lost worker (killed, crashed, gone) costs time, never the plan. While it waits on a round the pool
    watches the scheduler's worker list, so a call whose worker has gone is noticed within POLL_S
    rather than hanging; it then waits up to WORKER_WAIT_S for the cluster to regain its size (a
    Nanny restarting the worker), keeps the actors on live workers, builds new ones on the live
    workers without one, and runs the round's unanswered steps again: same inputs, same results, so
    the plan stays byte-identical. After DASK_RETRIES failed attempts at one round the run fails with
    a RuntimeError naming the last error."""

    CONNECT_TIMEOUT_S = 20.0  # reaching the scheduler
    POLL_S = 0.5              # how often a wait checks that the workers it waits on are alive
    WORKER_WAIT_S = 30.0      # after a loss: how long to wait for the cluster to regain its size
    BUILD_TIMEOUT_S = 600.0   # building the NLP on a worker (CasADi build; with jit, the C compile)
    ROUND_TIMEOUT_S = 900.0   # no answer to a round's solves for this long: a failed attempt

    def __init__(self, problem, settings: NlpSettings, address: str, kind):
        self.problem, self.settings, self.address, self.kind = problem, settings, address, kind
        self.client = connect(address, self.CONNECT_TIMEOUT_S)
        self.slots: list = []     # (worker address, actor future, actor), by worker address
        self.size = 1             # workers to wait for after a loss
        try:
            self._rebuild()
        except BaseException:
            self.client.close()
            raise

    def _live(self) -> list[str]:
        return sorted(self.client.nthreads())

    def _rebuild(self, suspect=frozenset()) -> None:
        """Keep the actors on live workers (but those in suspect), release the others, build one on
        every live worker without one; at least one actor or a RuntimeError."""
        deadline = time.monotonic() + self.WORKER_WAIT_S
        live = self._live()
        while len(live) < self.size and time.monotonic() < deadline:
            time.sleep(0.1)
            live = self._live()
        if not live:
            raise ClusterError(f"the Dask cluster at {self.address} has no workers "
                               f"(waited {self.WORKER_WAIT_S:g} s)")
        self.size = len(live)
        keep = [s for s in self.slots if s[0] in live and s[0] not in suspect and s[1].status == "finished"]
        self._release([s[1] for s in self.slots if not any(s is k for k in keep)])
        taken = {s[0] for s in keep}
        free = [w for w in live if w not in taken]
        futures = [self.client.submit(SolverActor, self.kind, self.problem, self.settings, actor=True,
                                      workers=[w], pure=False) for w in free]
        got, errors = self._gather(futures, free, self.BUILD_TIMEOUT_S)
        self._release([f for j, f in enumerate(futures) if j not in got])
        self.slots = sorted(keep + [(free[j], futures[j], actor) for j, actor in got.items()],
                            key=lambda s: s[0])
        if not self.slots:
            error = next(iter(errors.values()), None)
            raise RuntimeError(f"could not build the solver on any worker of the Dask cluster at "
                               f"{self.address}: {type(error).__name__}: {error}")

    def _release(self, futures: list) -> None:
        if futures:
            try:
                self.client.cancel(futures)
            except Exception:   # releasing is best effort: the scheduler forgets them with the client
                pass

    def _gather(self, calls: list, workers: list[str], timeout_s: float) -> tuple[dict, dict]:
        """({j: result}, {j: error}) of calls (futures or actor calls) running on workers[j]: a call
        whose worker leaves the cluster fails at the next check, and so does every call still
        unanswered after timeout_s."""
        deadline = time.monotonic() + timeout_s
        results, errors = {}, {}
        pending = list(range(len(calls)))
        while pending:
            j = pending[0]
            try:
                results[j] = calls[j].result(timeout=self.POLL_S)
            except TimeoutError:
                live = set(self._live())
                for k in [k for k in pending if workers[k] not in live]:
                    errors[k] = ConnectionError(f"the worker {workers[k]} left the cluster")
                    pending.remove(k)
                if time.monotonic() > deadline:
                    for k in pending:
                        errors[k] = TimeoutError(f"no answer from the worker {workers[k]} in {timeout_s:g} s")
                    pending = []
                continue
            except Exception as exc:   # a lost worker surfaces as one of several distributed errors
                errors[j] = exc
            pending.remove(j)
        return results, errors

    def solve_all(self, tasks: list) -> list:
        outs: dict = {}
        suspect, last_error = frozenset(), None
        for attempt in range(DASK_RETRIES):
            todo = [i for i in range(len(tasks)) if i not in outs]
            try:
                if attempt:
                    self._rebuild(suspect)
                n = len(self.slots)
                groups: dict[int, list[int]] = {}
                for i in todo:
                    groups.setdefault(i % n, []).append(i)
                batches = list(groups.items())
                where = [self.slots[slot][0] for slot, _ in batches]
                calls = [self.slots[slot][2].solve_batch([tasks[i] for i in members]) for slot, members in batches]
                got, errors = self._gather(calls, where, self.ROUND_TIMEOUT_S)
            except Exception as exc:
                suspect, last_error = frozenset(), exc
                continue
            for j, results in got.items():
                outs.update(zip(batches[j][1], results))
            if not errors:
                return [outs[i] for i in range(len(tasks))]
            suspect, last_error = frozenset(where[j] for j in errors), next(iter(errors.values()))
        raise RuntimeError(f"the Dask cluster at {self.address} failed a round {DASK_RETRIES} times in a row "
                           f"(lost or unreachable workers); last error: {type(last_error).__name__}: "
                           f"{last_error}") from last_error

    def shutdown(self) -> None:
        self.client.close()


def make_pool(problem, settings: NlpSettings, stepper, workers: int, cluster: str | None):
    """The pool for a run of `stepper` (the planner's own; other workers build theirs alike): a Dask
    cluster when an address is given (or ERGOPLAN_CLUSTER is set), local processes when more than one
    worker helps (not from a daemonic process, such as a Dask worker running a trial, which may not
    have children), else this process."""
    cluster = cluster or os.environ.get(CLUSTER_ENV) or None
    if cluster:
        return DaskPool(problem, settings, cluster, type(stepper))
    if workers > 1 and problem.n_robots > 1 and not multiprocessing.current_process().daemon:
        return ProcessPool(problem, settings, stepper, workers)
    return InlinePool(stepper)
