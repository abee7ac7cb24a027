"""Exceptions raised by torqueopt, all derived from one base class.

Each exception carries the data that caused it, so that the CLI can print a
one-line message and a run can record a precise status.
"""

from __future__ import annotations

from enum import StrEnum


class Status(StrEnum):
    """How a run ended: the `status` column of the summary (a str, so it compares and
    writes as its value)."""

    #: The whole task ran.
    OK = "ok"
    #: The QP's constraints have no solution (bounds contradict the task).
    INFEASIBLE = "infeasible"
    #: The Jacobian's σ_min/σ_max fell below the threshold, or a task matrix lost its factor.
    SINGULAR = "singular"
    #: The desired point left the robot's reach.
    UNREACHABLE = "unreachable"
    #: The dual network's flow provably has no resting point.
    NO_EQUILIBRIUM = "no_equilibrium"
    #: Non-finite accelerations or joint state.
    DIVERGED = "diverged"
    #: A backend failed on a feasible problem, or a method raised an unexpected exception.
    ERROR = "error"
    #: The whole task ran, but some step's optimality conditions exceed the tolerances of
    #: the method's accuracy profile (`optimality`; counted apart from failures).
    INACCURATE = "inaccurate"
    #: The whole task ran, but a limit its scenario enables (position, velocity,
    #: acceleration, torque) was broken beyond its tolerance (`runner.metrics.limit_verdict`;
    #: counted apart from failures, as ``inaccurate`` is, and before it).
    VIOLATED = "violated"


#: The statuses of runs that ran the whole task (`failed_count` counts the others). Only
#: ``ok`` is a success: within every enabled limit and accurate under its profile.
COMPLETED = (Status.OK, Status.INACCURATE, Status.VIOLATED)


def failed_count(statuses) -> int:
    """Runs that failed among `statuses` (a pandas Series or an iterable of statuses): not
    ``ok``, ``inaccurate`` or ``violated`` (which ran the whole task, and are counted
    apart)."""
    return sum(1 for s in statuses if s not in COMPLETED)


def inaccurate_count(statuses) -> int:
    """Runs among `statuses` that are ``inaccurate``."""
    return sum(1 for s in statuses if s == Status.INACCURATE)


def violated_count(statuses) -> int:
    """Runs among `statuses` that are ``violated`` (completed beyond an enabled limit)."""
    return sum(1 for s in statuses if s == Status.VIOLATED)


class TorqueoptError(Exception):
    """Base class of every error raised on purpose by torqueopt.

    Every one is built the same way, ``Error(where, reason, value=None)``, carries those
    fields, and reads ``"<where>: <reason>"`` (`` (got <value>)`` when a value is given;
    the reason alone when `where` is empty), so that the CLI prints one line and a worker's
    error crosses a process boundary whole.

    Attributes:
        where: What the error is about: a config field, a file, an option, an argument, or
            for a `StepFailure` the run's status ("" when the reason says it all).
        reason: What is wrong and, where it helps, what is allowed.
        value: The offending value, or None.
    """

    def __init__(self, where: str, reason: str, value: object = None):
        self.where = where
        self.reason = reason
        self.value = value
        shown = f" (got {value!r})" if value is not None else ""
        super().__init__(f"{where}: {reason}{shown}" if where else f"{reason}{shown}")

    def __reduce__(self):
        # Rebuilt from its fields when it crosses a process boundary (a worker's error).
        return (type(self), (self.where, self.reason, self.value))


class ConfigError(TorqueoptError):
    """A configuration value is invalid (`where`: the file, field path, line when known)."""


class RobotError(ConfigError):
    """A robot could not be loaded or does not fit the requested task."""


class UnknownMethodError(ConfigError):
    """A method name is not registered or its backend is not installed."""


class RegistrationError(ConfigError):
    """A method class cannot be registered (`torqueopt_cli.api.register_method`): not a
    `Method`, a name a row label cannot have, or a name already taken."""


class ResultsError(TorqueoptError):
    """A results directory or file is missing, malformed or would be overwritten
    (`where`, also `path`: the file or folder)."""

    @property
    def path(self) -> str:
        return self.where


class CompareError(TorqueoptError):
    """A comparison request does not fit the results (unknown metric, method, scenario…)."""


class PaletteError(TorqueoptError):
    """A malformed ``--color`` or ``--method-label`` value (`where`: the option)."""


class SweepError(TorqueoptError):
    """A sweep could not be carried out (lost workers, unreachable scheduler, …)."""


class StepFailure(TorqueoptError):
    """A control step could not be computed; ends only the run it happens in.

    ``StepFailure(status, reason)``: `where` is the run's status, a `Status` other than
    ``ok`` (also `status`); `reason` the human-readable detail (also `message`).
    """

    def __init__(self, status: Status | str, reason: str, value: object = None):
        if Status(status) is Status.OK:  # a failure cannot say the run went well
            status, reason = Status.ERROR, f"StepFailure raised with status 'ok': {reason}"
        super().__init__(Status(status), reason, value)

    @property
    def status(self) -> Status:
        return self.where

    @property
    def message(self) -> str:
        return self.reason
