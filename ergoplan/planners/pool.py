"""Where a round's horizon solves run: in this process, in local worker processes, or on a Dask cluster.

Every worker builds the horizon NLP once (CasADi build and, with jit, compile) and keeps it for the
whole run; per round only the solve inputs (parameters, warm start, bounds) and the solutions travel.
A solve is a pure function of its inputs, so the plan does not depend on where it ran: a Dask run is
byte-identical to a local one, and a round whose worker died is simply solved again elsewhere.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor

from ._nlp import HorizonNlp, NlpSettings

CLUSTER_ENV = "ERGOPLAN_CLUSTER"
DASK_RETRIES = 3

_WORKER_NLP: HorizonNlp | None = None


def _worker_init(problem, settings: NlpSettings) -> None:
    global _WORKER_NLP
    _WORKER_NLP = HorizonNlp(problem, settings)


def _worker_solve(job):
    return _WORKER_NLP.solve(*job)


class InlinePool:
    """Solves in this process with the planner's own NLP."""

    def __init__(self, nlp: HorizonNlp):
        self.nlp = nlp

    def solve_all(self, jobs: list) -> list:
        return [self.nlp.solve(*job) for job in jobs]

    def shutdown(self) -> None:
        pass


class ProcessPool:
    """Local worker processes (both cores of a laptop), each with its own NLP."""

    def __init__(self, problem, settings: NlpSettings, workers: int):
        self.executor = ProcessPoolExecutor(max_workers=workers, initializer=_worker_init,
                                            initargs=(problem, settings))

    def solve_all(self, jobs: list) -> list:
        return list(self.executor.map(_worker_solve, jobs))

    def shutdown(self) -> None:
        self.executor.shutdown()


class SolverActor:
    """A Dask actor holding one built NLP on its worker."""

    def __init__(self, problem, settings: NlpSettings):
        self.nlp = HorizonNlp(problem, settings)

    def solve(self, job):
        return self.nlp.solve(*job)


class DaskPool:
    """One solver actor per Dask worker; robot i's solves go to actor i mod the actor count. If a worker
    dies, its actor is rebuilt on a live worker and the round is solved again (same inputs, same
    result); after DASK_RETRIES failed rounds in a row the run fails with a clear error."""

    def __init__(self, problem, settings: NlpSettings, address: str):
        try:
            from distributed import Client
        except ImportError as exc:
            raise RuntimeError("a Dask cluster needs the 'distributed' package (pip install "
                               "'dask[distributed]')") from exc
        self.problem, self.settings = problem, settings
        try:
            self.client = Client(address, timeout="20s")
        except OSError as exc:
            raise RuntimeError(f"cannot reach the Dask cluster at {address}: {exc}") from None
        self.actors = self._build_actors()

    def _build_actors(self) -> list:
        workers = sorted(self.client.scheduler_info()["workers"])
        if not workers:
            raise RuntimeError("the Dask cluster has no workers")
        futures = [self.client.submit(SolverActor, self.problem, self.settings, actor=True, workers=[w],
                                      pure=False) for w in workers]
        return [f.result(timeout=300) for f in futures]

    def solve_all(self, jobs: list) -> list:
        last_error = None
        for _ in range(DASK_RETRIES):
            try:
                calls = [self.actors[i % len(self.actors)].solve(job) for i, job in enumerate(jobs)]
                return [call.result() for call in calls]
            except Exception as exc:  # a lost worker surfaces as one of several distributed errors
                last_error = exc
                self.actors = self._build_actors()
        raise RuntimeError(f"the Dask cluster lost workers {DASK_RETRIES} rounds in a row: {last_error}")

    def shutdown(self) -> None:
        self.client.close()


def make_pool(problem, settings: NlpSettings, nlp: HorizonNlp, workers: int, cluster: str | None):
    """The pool for a run: a Dask cluster when an address is given (or ERGOPLAN_CLUSTER is set), local
    processes when more than one worker helps, else this process."""
    cluster = cluster or os.environ.get(CLUSTER_ENV) or None
    if cluster:
        return DaskPool(problem, settings, cluster)
    if workers > 1 and problem.n_robots > 1:
        return ProcessPool(problem, settings, workers)
    return InlinePool(nlp)
