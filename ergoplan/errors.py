"""Typed errors with the exit code each one ends the program with (the same for every command)."""

from __future__ import annotations

EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_INVALID_INPUT = 2
EXIT_SOLVER_FAILED = 3
EXIT_ROBOT_ERROR = 4
EXIT_INTERRUPTED = 130


class ErgoplanError(Exception):
    """Base of every error a user can cause or meet; printed as one line, never a traceback."""

    exit_code = EXIT_INVALID_INPUT

    def __init__(self, message: str, problems: list[str] | None = None):
        super().__init__(message)
        self.problems = list(problems or [message])


class InputError(ErgoplanError):
    """Bad flags, job spec, image or plan folder (exit 2). May carry several problems at once."""


class JobError(InputError):
    """The job file is invalid; `problems` lists every one, each `file:line:col: field: what`."""

    def __init__(self, problems: list[str]):
        head = problems[0] if len(problems) == 1 else f"{len(problems)} problems in the job"
        super().__init__(head, problems)


class SolverError(ErgoplanError):
    """The planner could not produce a safe plan (exit 3)."""

    exit_code = EXIT_SOLVER_FAILED


class CheckFailed(ErgoplanError):
    """A verification check failed (exit 1)."""

    exit_code = EXIT_CHECK_FAILED


class RobotError(ErgoplanError):
    """A robot or transport failed (exit 4)."""

    exit_code = EXIT_ROBOT_ERROR
