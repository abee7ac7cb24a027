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


#: The statuses of runs that ran the whole task (`failed_count` counts the others).
COMPLETED = (Status.OK, Status.INACCURATE)


def failed_count(statuses) -> int:
    """Runs that failed among `statuses` (a pandas Series or an iterable of statuses): not
    ``ok`` and not ``inaccurate`` (which ran the whole task, and is counted apart)."""
    return sum(1 for s in statuses if s not in COMPLETED)


def inaccurate_count(statuses) -> int:
    """Runs among `statuses` that are ``inaccurate``."""
    return sum(1 for s in statuses if s == Status.INACCURATE)


class TorqueoptError(Exception):
    """Base class of every error raised on purpose by torqueopt."""


class ConfigError(TorqueoptError):
    """A configuration value is invalid.

    Attributes:
        where: Where the value comes from (file, field path, line when known).
        value: The offending value (repr), or None.
        reason: What is wrong and what is allowed.
    """

    def __init__(self, where: str, reason: str, value: object = None):
        self.where = where
        self.reason = reason
        self.value = value
        shown = f" (got {value!r})" if value is not None else ""
        super().__init__(f"{where}: {reason}{shown}")

    def __reduce__(self):
        # Rebuilt from its fields when it crosses a process boundary (a worker's error).
        return (type(self), (self.where, self.reason, self.value))


class RobotError(ConfigError):
    """A robot could not be loaded or does not fit the requested task."""


class UnknownMethodError(ConfigError):
    """A method name is not registered or its backend is not installed."""


class RegistrationError(ConfigError):
    """A method class cannot be registered (`torqueopt_cli.api.register_method`): not a
    `Method`, a name a row label cannot have, or a name already taken."""


class ResultsError(TorqueoptError):
    """A results directory or file is missing, malformed or would be overwritten."""

    def __init__(self, path: str, reason: str):
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}")

    def __reduce__(self):
        # Rebuilt from its fields when it crosses a process boundary (a worker's error).
        return (type(self), (self.path, self.reason))


class CompareError(TorqueoptError):
    """A comparison request does not fit the results (unknown metric, method, scenario…)."""


class PaletteError(TorqueoptError):
    """A malformed ``--color`` or ``--method-label`` value (the message names the option)."""


class SweepError(TorqueoptError):
    """A sweep could not be carried out (lost workers, unreachable scheduler, …)."""


class StepFailure(TorqueoptError):
    """A control step could not be computed; ends only the run it happens in.

    Attributes:
        status: Why the step failed (a `Status` other than ``ok``).
        message: Human-readable detail.
    """

    def __init__(self, status: Status | str, message: str):
        if Status(status) is Status.OK:  # a failure cannot say the run went well
            status, message = Status.ERROR, f"StepFailure raised with status 'ok': {message}"
        self.status = Status(status)
        self.message = message
        super().__init__(f"{status}: {message}")

    def __reduce__(self):
        return (type(self), (self.status, self.message))
