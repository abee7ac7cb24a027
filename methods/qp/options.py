"""Each backend's `solver_options` checked by name and type before anything runs.

The backends' own messages on a bad option are raw and differ (OSQP's ``TypeError: ():
incompatible function arguments``, proxsuite's ``AttributeError: 'Settings' object has no
attribute``, daqp's ``unexpected keyword argument``), and two of them on qpsolvers' path
ignore an unknown option silently (piqp, HiGHS). Where a backend has a settings object, its
attributes and their defaults' types are the reference (`option_problem`); for the others
(daqp, quadprog: keyword arguments only) a trivial QP with the option alone decides
(`runner.plan.check_solver_options`), its exception read by `refusal`.
"""

from __future__ import annotations

import difflib
from typing import Any

#: OSQP's options that are no attribute of its settings object (`OSQP.update_settings`).
_OSQP_EXTRA = {"solver_type": str, "cg_preconditioner": str, "polish": bool, "warm_start": bool}


def _osqp_settings() -> tuple[dict[str, Any], Any]:
    import osqp

    solver = osqp.OSQP()
    settings = solver.ext.OSQPSettings()
    solver.ext.osqp_set_default_settings(settings)
    names = [k for k in type(settings).__dict__ if not k.startswith("_")]
    return {k: getattr(settings, k) for k in names}, settings


def _object_settings(obj: Any) -> tuple[dict[str, Any], Any]:
    names = [k for k in dir(obj) if not k.startswith("_") and not callable(getattr(obj, k))]
    return {k: getattr(obj, k) for k in names}, obj


def settings_object(backend: str) -> tuple[dict[str, Any], Any] | None:
    """A backend's settings as (name → default value, a fresh settings object to try a value
    on), or None where the backend takes keyword arguments only (daqp, quadprog) or is not
    one torqueopt knows (its own trivial QP then decides)."""
    try:
        if backend == "proxqp":
            from proxsuite import proxqp

            return _object_settings(proxqp.Settings())
        if backend == "clarabel":
            import clarabel

            return _object_settings(clarabel.DefaultSettings())
        if backend == "piqp":
            import piqp

            return _object_settings(piqp.DenseSolver().settings)
        if backend == "osqp":
            return _osqp_settings()
    except ImportError:  # not installed: building the method says so
        return None
    return None


def _kind(value: Any) -> str:
    """'a boolean', 'an integer', 'a number', 'a string' (the TOML value's kind)."""
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}.get(
        type(value), f"a {type(value).__name__}"
    )


def _type_problem(backend: str, key: str, value: Any, default: Any) -> str | None:
    """Why `value` does not fit an option whose default is `default` (None: it fits).

    Stricter than the bindings where they coerce silently: a boolean is no number (pybind
    takes True for a float tolerance as 1.0); an integer option takes a boolean only where
    the backend's default is a C int used as a flag (OSQP's ``polishing``)."""
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int)  # OSQP's flags are C ints: true/false is meant
    elif isinstance(default, float):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
    elif isinstance(default, str):
        ok = isinstance(value, str)
    else:
        return None  # an enum or another object: the binding decides (`setattr` below)
    if ok:
        return None
    return f"{backend} takes {_kind(default)} for {key}, not {_kind(value)}"


def _highs_problem(key: str, value: Any) -> str | None:
    try:
        import highspy
    except ImportError:
        return None
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)  # HiGHS would print its own error to stdout
    status, _ = h.getOptionValue(key)
    if status != highspy.HighsStatus.kOk:
        return f"highs has no option '{key}'"
    if h.setOptionValue(key, value) != highspy.HighsStatus.kOk:
        _, kind = h.getOptionType(key)
        wanted = {"kBool": "a boolean", "kInt": "an integer", "kDouble": "a number",
                  "kString": "a string"}.get(kind.name, kind.name)  # fmt: skip
        return f"highs refused this value (it takes {wanted} in its range for {key})"
    return None


def option_problem(backend: str, key: str, value: Any) -> str | None:
    """Why a backend would refuse, or silently ignore, one of its `solver_options`.

    Args:
        backend: The qpsolvers name (``osqp``, ``proxqp``, …).
        key: The option's name.
        value: Its value as the config gives it.

    Returns:
        A reason naming the backend (an unknown name with a did-you-mean, a value of the
        wrong type), or None when nothing is known against it (a backend without a
        settings object: its trivial QP decides).
    """
    if backend == "highs":
        return _highs_problem(key, value)
    found = settings_object(backend)
    if found is None:
        return None
    defaults, obj = found
    if backend == "osqp" and key in _OSQP_EXTRA:
        wanted = _OSQP_EXTRA[key]
        return None if type(value) is wanted else (
            f"osqp takes {_kind(wanted())} for {key}, not {_kind(value)}")  # fmt: skip
    if key not in defaults:
        close = difflib.get_close_matches(key, list(defaults), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        return f"{backend} has no option '{key}'{hint}"
    problem = _type_problem(backend, key, value, defaults[key])
    if problem is not None:
        return problem
    try:
        setattr(obj, key, value)  # an enum's value, an integer out of a C int's range
    except (TypeError, ValueError, OverflowError) as exc:
        return f"{backend} refused this value ({type(exc).__name__})"
    return None


def refusal(backend: str, key: str, exc: BaseException) -> str:
    """A one-line reason from a backend's exception on a trivial QP with the option `key`
    alone (the backends without a settings object)."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    if "unexpected keyword argument" in text or "no attribute" in text:
        return f"{backend} has no option '{key}'"
    if "incompatible function arguments" in text:
        return f"{backend} refused it (an option it does not take, or a value of the wrong type)"
    # the backend's own words, without the exception names a failed step wraps them in
    # ("error: daqp: TypeError: must be real number, not str")
    words = text.rsplit("Error: ", 1)[-1]
    return f"{backend} refused this value: {words}"


__all__ = ["option_problem", "refusal", "settings_object"]
