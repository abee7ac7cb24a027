"""Configs for the Python API: loaded from a file or a dict, overridden, validated as the CLI.

A `Config` is immutable: `Config.override` returns a new one. Every config, loaded or
overridden, goes through the CLI's own checks (`loading.parse_config`, then
`runner.plan.make_plan`: robot, methods, initial states), so a bad value raises the
`ConfigError` that ``torqueopt run`` would print, naming the field.

Override paths are those of a sweep grid (`sweep.resolve_grid`, docs/sweep.md):
``simulation.dt`` (a top-level section), ``scenarios.line.trajectory.length`` (one
scenario; ``*`` for every scenario that has the field), ``methods.dual_network.c`` (every
method entry with this name or label); a key without a dot (``name``, ``methods``, …)
replaces that top-level entry whole.
"""

from __future__ import annotations

import contextlib
import copy
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from torqueopt_cli.core.config import LoadedConfig
from torqueopt_cli.core.loading import load_config as load_config_file
from torqueopt_cli.core.loading import parse_config
from torqueopt_cli.exceptions import ConfigError, UnknownMethodError
from torqueopt_cli.methods import METHODS
from torqueopt_cli.runner.plan import Plan, make_plan, resolved_config
from torqueopt_cli.sweep.spec import apply_param, resolve_grid

#: The name of a config given as a dict, in error messages.
DICT_SOURCE = "<dict>"


class Config:
    """A validated benchmark config: `load_config` makes one, `override` derives others.

    Attributes:
        plan: The runnable plan (`runner.plan.Plan`: robot, method specs, initial states).
    """

    def __init__(self, loaded: LoadedConfig, source: str, overridden: tuple[str, ...] = ()):
        self._loaded = loaded
        self._source = source
        self._overridden = overridden
        self.plan: Plan = make_plan(loaded)
        # The plan's robot holds Pinocchio's workspace (pin.Data), which every step writes:
        # two threads running one Config take turns (two Configs run side by side).
        self._lock = threading.Lock()

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        del state["_lock"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    @contextlib.contextmanager
    def running(self):
        """Hold this config's plan for one run (threads running it take turns)."""
        with self._lock:
            yield self.plan

    def check_registered(self) -> None:
        """Refuse to run a method class that `register_method` replaced or
        `unregister_method` removed since this config was loaded.

        Raises:
            UnknownMethodError: Naming the method entry and what to do.
        """
        for i, spec in enumerate(self.plan.methods):
            name = spec.name or spec.label
            current = METHODS.get(name)
            if current is spec.cls:
                continue
            what = "unregistered" if current is None else "registered again (another class)"
            raise UnknownMethodError(
                f"{self.where}: methods[{i}].name",
                f"method {name!r} was {what} after this config was loaded; load the config "
                "again (load_config(config.to_dict()) or the file)",
            )

    @property
    def name(self) -> str:
        """The config's name (its results folder is ``results/<name>/`` by default)."""
        return self._loaded.name

    @property
    def path(self) -> Path | None:
        """The file it was read from (relative URDF paths are resolved against its folder)."""
        return self._loaded.path

    @property
    def where(self) -> str:
        """The config's name in error messages."""
        return self._loaded.where

    @property
    def scenarios(self) -> list[str]:
        """The scenario names, in order."""
        return [s.name for s in self._loaded.scenarios]

    @property
    def methods(self) -> list[str]:
        """The method row labels, in order (``qp:*`` expanded)."""
        return [m.label for m in self.plan.methods]

    @property
    def loaded(self) -> LoadedConfig:
        """The validated config as the rest of torqueopt takes it."""
        return self._loaded

    def to_dict(self) -> dict[str, Any]:
        """The config as given (with its overrides), a fresh copy: TOML-shaped data."""
        return copy.deepcopy(self._loaded.raw)

    def resolved(self) -> dict[str, Any]:
        """The resolved config (scenario overrides merged, every method setting with its
        default, ``qp:*`` expanded), as written to ``config.toml``."""
        return resolved_config(self.plan)

    def override(self, changes: Mapping[str, Any] | None = None, /, **fields: Any) -> Config:
        """A new config with some fields changed, validated like a config file.

        Args:
            changes: Path → value, e.g. ``{"simulation.dt": 5e-4, "methods.dual_network.c":
                1e-5, "scenarios.line.trajectory.length": 0.2}``; a key without a dot
                replaces that top-level entry (``{"methods": [{"name": "pseudoinverse"}]}``).
            **fields: The same with ``__`` for the dots: ``simulation__dt=5e-4``.

        Returns:
            The new config (this one is unchanged).

        Raises:
            ConfigError: An unknown path (``<config>: override.<path>: unknown
                parameter …; did you mean …``) or a value the config refuses (named
                as in a config file, e.g. ``<config> (overridden: simulation.dt):
                simulation.dt: input should be greater than 0 (got -1.0)``).
        """
        if changes is not None and not isinstance(changes, Mapping):
            raise ConfigError(f"{self.where}: override", "expected a dict of path → value",
                              type(changes).__name__)  # fmt: skip
        items = {**dict(changes or {}), **{k.replace("__", "."): v for k, v in fields.items()}}
        for key in items:
            if not isinstance(key, str) or not key or "" in key.split("."):
                raise ConfigError(f"{self.where}: override",
                                  "a path is dotted names, e.g. 'simulation.dt'", key)  # fmt: skip
        raw = self.to_dict()
        for path, value in items.items():  # whole top-level entries first, then fields
            if "." not in path:
                raw[path] = copy.deepcopy(value)
        for path, value in items.items():
            if "." in path:
                try:
                    (param,) = resolve_grid({path: [value]}, raw, self.where, table="override")
                except ConfigError as exc:
                    raise self._row_of_an_entry(path) or exc from None
                apply_param(raw, param, value)
        overridden = self._overridden + tuple(p for p in items if p not in self._overridden)
        where = f"{self._source} (overridden: {', '.join(overridden)})" if overridden else None
        return Config(_parse(raw, where or self._source, self.path), self._source, overridden)

    def _row_of_an_entry(self, path: str) -> ConfigError | None:
        """The error for ``methods.<row>.<setting>`` where the row is one of an entry's
        rows (``qp:*``) but no entry's name or label; None for any other path."""
        parts = path.split(".")
        if len(parts) != 3 or parts[0] != "methods":
            return None
        entries = [e for e in self._loaded.raw.get("methods", []) if isinstance(e, Mapping)]
        named = {str(e.get(k)) for e in entries for k in ("name", "label") if e.get(k)}
        if parts[1] in named or parts[1] not in self.methods:
            return None
        return ConfigError(
            f"{self.where}: override.{path}",
            f"row '{parts[1]}' comes from the 'qp:*' entry: set methods.qp:*.{parts[2]} (every "
            f"backend), or give {parts[1]} an entry of its own (override 'methods')",
        )

    def __repr__(self) -> str:
        return (f"Config({self.name!r}: {len(self.scenarios)} scenarios × {len(self.methods)} "
                f"methods on {self.plan.robot.name})")  # fmt: skip


def _parse(raw: dict[str, Any], source: str, path: Path | None) -> LoadedConfig:
    """`loading.parse_config`, refusing a sweep config as ``torqueopt run`` does."""
    if "sweep" in raw:
        raise ConfigError(
            f"{source}: sweep", "a config with a [sweep] table is run by `torqueopt sweep`"
        )
    return parse_config(raw, source, path)


def load_config(
    source: str | Path | Mapping[str, Any] | Config, *, name: str | None = None
) -> Config:
    """Read a config from a TOML file or take it as a dict, and validate it as the CLI does.

    Args:
        source: A TOML file path, the config as a dict (the TOML's shape; a URDF path in
            it is relative to the working directory), or a `Config` (returned as is).
        name: How errors name a dict config (default ``<dict>``).

    Returns:
        The validated config.

    Raises:
        ConfigError: Missing file, malformed TOML, an invalid field, robot or method
            (the `torqueopt run` message, naming the field).
    """
    if isinstance(source, Config):
        return source
    if isinstance(source, Mapping):
        where = name or DICT_SOURCE
        return Config(_parse(copy.deepcopy(dict(source)), where, None), where)
    if not isinstance(source, str | Path):
        raise ConfigError(
            "load_config", "expected a TOML file path, a dict or a Config", type(source).__name__
        )
    return Config(load_config_file(source), str(source))
