"""Where results come from: the commit, the installed versions, the machine.

`metadata` is what travels with every result (``metadata.json``): schema version, time,
config hash, git commit (`git_commit`), Python, platform, CPU, and the versions of the
distributions the results depend on (`package_versions`).

As qpbenchmark's reports do, a table of times says where it was measured: the CPU
(model and logical cores), the QP solvers' versions and the accuracy profile the rows
ran with. `current` describes this process; `of_metadata` the machine a results
directory's ``metadata.json`` recorded (``cpu_model`` since it records it; older results
say "unknown CPU"), and `machine_warning` names what differs between inputs.
"""

from __future__ import annotations

import contextlib
import functools
import os
import platform
import re
import subprocess
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

from torqueopt_cli.methods.qp import BACKENDS
from torqueopt_cli.runtime.proxsuite import proxsuite_build
from torqueopt_cli.store.schema import SCHEMA_VERSION

#: Distributions whose versions a report lists as "solvers": qpsolvers, then the backends'
#: distributions (`methods.qp.BACKENDS`, the one list of them): those torqueopt calls
#: natively, the others with an install hint alphabetically, then the rest.
SOLVER_DISTRIBUTIONS = (
    "qpsolvers",
    *(b.distribution for b in BACKENDS if b.native is not None),
    *sorted(b.distribution for b in BACKENDS if b.native is None and b.install is not None),
    *(b.distribution for b in BACKENDS if b.native is None and b.install is None),
)
#: The accuracy profile reported when results do not record one.
DEFAULT_PROFILE = "default"


@functools.cache
def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, macOS's sysctl, else `platform.processor`).

    Returns:
        E.g. ``"AMD EPYC 7B13"``, or ``"unknown CPU"`` when none of them says.
    """
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() in ("model name", "Model", "cpu model") and value.strip():
                    return value.strip()
    except OSError:
        pass
    if platform.system() == "Darwin":
        try:
            query = ["sysctl", "-n", "machdep.cpu.brand_string"]
            out = subprocess.run(query, capture_output=True, text=True, timeout=5, check=False)
            if out.stdout.strip():
                return out.stdout.strip()
        except (OSError, subprocess.SubprocessError):
            pass
    return platform.processor() or "unknown CPU"


@functools.cache
def git_commit(start: Path | None = None) -> str:
    """The git commit of the source tree (with ``-dirty``), or ``unknown``.

    Read once per process, so every file of one command names the same commit
    even if the tree changes while it runs.
    """
    where = start or Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=40"],
            cwd=where,
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


#: Extras of torqueopt whose requirements are tools, not part of what computes results.
_TOOL_EXTRAS = frozenset({"test"})
#: Distributions of qpsolvers backends whose name is not the backend's.
BACKEND_DISTRIBUTIONS = {b.name: b.distribution for b in BACKENDS if b.distribution != b.name}
#: The entry-point group of method plug-ins (`methods.registry`).
PLUGIN_GROUP = "torqueopt.methods"


def _canonical(name: str) -> str:
    """A distribution name in its normalised form (PEP 503: ``tomli_w`` → ``tomli-w``)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def _requirements(dist: str, extras: frozenset[str] | None = None) -> list[str]:
    """Names of the requirements of installed distribution `dist` that apply here.

    Args:
        dist: The distribution.
        extras: Extras whose requirements count too (None: every extra but `_TOOL_EXTRAS`;
            pass an empty set for none).
    """
    from packaging.requirements import InvalidRequirement, Requirement

    try:
        lines = importlib_metadata.requires(dist) or []
    except importlib_metadata.PackageNotFoundError:
        return []
    envs = [{"extra": e} for e in ["", *(_extras_of(dist) if extras is None else extras)]]
    names = []
    for line in lines:
        try:
            req = Requirement(line)
        except InvalidRequirement:
            continue
        if req.marker is None or any(req.marker.evaluate(env) for env in envs):
            names.append(req.name)
    return names


def _extras_of(dist: str) -> list[str]:
    """The extras `dist` declares, less `_TOOL_EXTRAS`."""
    try:
        meta = importlib_metadata.metadata(dist)
    except importlib_metadata.PackageNotFoundError:
        return []
    return [e for e in (meta.get_all("Provides-Extra") or []) if e not in _TOOL_EXTRAS]


def _plugin_distributions() -> list[str]:
    """Distributions that provide a `PLUGIN_GROUP` entry point (method plug-ins)."""
    names = []
    for ep in importlib_metadata.entry_points(group=PLUGIN_GROUP):
        dist = getattr(ep, "dist", None)
        if dist is not None and dist.metadata["Name"]:
            names.append(dist.metadata["Name"])
    return names


def _backend_distributions() -> list[str]:
    """Distributions of every installed qpsolvers backend."""
    try:
        import qpsolvers
    except ImportError:  # pragma: no cover - a core dependency
        return []
    return [BACKEND_DISTRIBUTIONS.get(b, b) for b in sorted(qpsolvers.available_solvers)]


@functools.cache
def package_versions() -> dict[str, str]:
    """Versions of the installed distributions the results depend on, by normalised name.

    Read once per process (~0.4 s of metadata parsing; what is installed does not change
    while a command runs).

    torqueopt; its requirements (those of its extras too, but the test tools') and theirs,
    one level down; every installed qpsolvers backend; numba and example-robot-data; every
    distribution providing a method plug-in (`PLUGIN_GROUP` entry point). torqueopt first,
    then sorted by name; what is not installed is left out.
    """
    names = ["torqueopt", *_requirements("torqueopt")]
    for name in list(names[1:]):
        names += _requirements(name, frozenset())  # one level down, no extras
    names += [*_backend_distributions(), "numba", "example-robot-data", *_plugin_distributions()]
    found: dict[str, str] = {}
    for name in names:
        key = _canonical(name)
        if key in found:
            continue
        with contextlib.suppress(importlib_metadata.PackageNotFoundError):
            found[key] = importlib_metadata.version(name)
    first = {k: found.pop(k) for k in ["torqueopt"] if k in found}
    return {**first, **dict(sorted(found.items()))}


def metadata(config_digest: str, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """What travels with every result: versions, platform, commit, time, config hash."""
    return {
        "schema_version": SCHEMA_VERSION,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "config_sha256": config_digest,
        "git_commit": git_commit(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "cpu_model": cpu_model(),
        "packages": dict(package_versions()),
        **({"proxsuite_build": build} if (build := proxsuite_build()) else {}),
        **(extra or {}),
    }


@dataclass(frozen=True)
class Machine:
    """Where figures were measured.

    Attributes:
        cpu: CPU model name.
        cores: Logical CPUs (None: unknown).
        arch: Processor architecture (``x86_64``).
        solvers: Solver distribution → version.
        profiles: Accuracy profiles the rows ran with (`DEFAULT_PROFILE` when unrecorded).
    """

    cpu: str
    cores: int | None
    arch: str = ""
    solvers: Mapping[str, str] = field(default_factory=dict)
    profiles: tuple[str, ...] = (DEFAULT_PROFILE,)

    @property
    def key(self) -> tuple[str, int | None]:
        """What makes two machines the same for timing: CPU model and core count."""
        return (self.cpu, self.cores)

    def cpu_text(self) -> str:
        cores = "? cores" if self.cores is None else f"{self.cores} cores"
        return f"{self.cpu} ({cores}{', ' + self.arch if self.arch else ''})"

    def solver_text(self) -> str:
        return ", ".join(f"{k} {v}" for k, v in self.solvers.items()) or "none recorded"

    def line(self) -> str:
        """One line: ``CPU: … (2 cores, x86_64); solvers: …; accuracy profile: default``."""
        return (f"CPU: {self.cpu_text()}; solvers: {self.solver_text()}; accuracy profile: "
                f"{', '.join(self.profiles)}")  # fmt: skip


def _solvers(packages: Mapping[str, Any]) -> dict[str, str]:
    return {name: str(packages[name]) for name in SOLVER_DISTRIBUTIONS if name in packages}


def current(profiles: Iterable[str] = ()) -> Machine:
    """This process's machine and installed solver versions."""
    return Machine(cpu_model(), os.cpu_count(), platform.machine(),
                   _solvers(package_versions()), tuple(profiles) or (DEFAULT_PROFILE,))  # fmt: skip


def profiles_of(meta: Mapping[str, Any], summary=None) -> tuple[str, ...]:
    """The accuracy profiles results ran with: a summary's ``accuracy`` column or
    metadata's ``accuracy`` field when present, else `DEFAULT_PROFILE`."""
    found: list[str] = []
    if summary is not None:
        for col in ("accuracy", "accuracy_profile"):
            if col in getattr(summary, "columns", ()):
                found += [str(v) for v in summary[col].dropna() if str(v)]
    value = meta.get("accuracy")
    if isinstance(value, str) and value:
        found.append(value)
    elif isinstance(value, Mapping):
        found += [str(v) for v in value.values()]
    return tuple(dict.fromkeys(found)) or (DEFAULT_PROFILE,)


def of_metadata(meta: Mapping[str, Any], summary=None) -> Machine:
    """The machine a results directory's ``metadata.json`` recorded (empty: unknown)."""
    packages = meta.get("packages") if isinstance(meta.get("packages"), Mapping) else {}
    cores = meta.get("cpu_count")
    return Machine(
        str(meta.get("cpu_model") or "unknown CPU"),
        cores if isinstance(cores, int) and not isinstance(cores, bool) else None,
        str(meta.get("machine") or ""),
        _solvers(packages),
        profiles_of(meta, summary),
    )


def machine_warning(machines: list[tuple[str, Machine]]) -> str | None:
    """One line naming the different machines results come from, or None.

    Args:
        machines: (source, machine) pairs; a machine whose CPU model is unknown (results
            written before it was recorded, or without metadata) is left out.
    """
    known = [m for _, m in machines if m.cpu != "unknown CPU"]
    keys = list(dict.fromkeys(m.key for m in known))
    if len(keys) < 2:
        return None
    texts = " vs ".join(Machine(cpu, cores).cpu_text() for cpu, cores in keys)
    return f"results come from different machines ({texts}); their times are not comparable"


def report_lines(machines: list[tuple[str, Machine]]) -> list[str]:
    """The machine lines of a report: one when every input agrees, else one per input."""
    lines = list(dict.fromkeys(m.line() for _, m in machines))
    if len(lines) <= 1:
        return lines
    return [f"{source}: {m.line()}" for source, m in machines]
