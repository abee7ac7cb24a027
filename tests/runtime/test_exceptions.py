"""The exceptions (`torqueopt_cli/exceptions.py`)."""

from __future__ import annotations

import pickle


def test_errors_cross_process_boundaries():
    """A worker's error reaches the command intact (pickled as its fields)."""
    from torqueopt_cli.exceptions import ConfigError, ResultsError, StepFailure

    errors = [ResultsError("a/b.csv", "cannot write: Permission denied"),
              ConfigError("cfg.toml: x", "bad", 3), StepFailure("singular", "σ small")]  # fmt: skip
    for exc in errors:
        back = pickle.loads(pickle.dumps(exc))
        assert type(back) is type(exc) and str(back) == str(exc)


def test_a_step_failure_cannot_say_ok():
    from torqueopt_cli.exceptions import Status, StepFailure

    exc = StepFailure("ok", "all good")
    assert exc.status is Status.ERROR and "status 'ok'" in exc.message
