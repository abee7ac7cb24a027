"""The machine and solver versions behind a set of figures, as every report states them.

As qpbenchmark's reports do, a table of times says where it was measured: the CPU
(model and logical cores), the QP solvers' versions and the accuracy profile the rows
ran with. `current` describes this process; `of_metadata` the machine a results
directory's ``metadata.json`` recorded (``cpu_model`` since it records it; older results
say "unknown CPU"), and `machine_warning` names what differs between inputs.
"""

from __future__ import annotations

import functools
import os
import platform
import subprocess
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

#: Distributions whose versions a report lists as "solvers" (qpsolvers and its backends'
#: distributions as `results.package_versions` names them).
SOLVER_DISTRIBUTIONS = (
    "qpsolvers", "proxsuite", "clarabel", "daqp", "osqp", "quadprog", "piqp", "highspy",
    "cvxopt", "ecos", "gurobipy", "mosek", "qpalm", "qpoases", "scs", "sip", "kvxopt",
)  # fmt: skip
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
    from torqueopt_cli.store.results import package_versions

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
