"""Shared fixtures: the PUMA 560 and random states within its limits."""

from __future__ import annotations

# isort: off
import torqueopt_cli  # noqa: F401 (first: it has proxsuite load its portable build)

# isort: on
import copy
import math
import os
import re
import shutil
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import qpsolvers
import tomli_w
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from typer.testing import CliRunner

from torqueopt_cli import methods as registry
from torqueopt_cli.cli import app
from torqueopt_cli.core.config import CriterionConfig, JointLimitsConfig
from torqueopt_cli.core.criteria import resolve
from torqueopt_cli.core.limits import acceleration_bounds
from torqueopt_cli.core.loading import parse_config
from torqueopt_cli.core.robots import load_robot
from torqueopt_cli.methods import METHODS, StepProblem
from torqueopt_cli.methods.base import CompiledStep, Method, StepSolution
from torqueopt_cli.methods.pseudoinverse import InertiaWeightedPseudoinverse
from torqueopt_cli.paper import experiments as paper
from torqueopt_cli.runner.case import run_case
from torqueopt_cli.runner.plan import make_plan


@pytest.fixture(scope="session")
def puma():
    return load_robot("puma560")


#: A run long enough to be stopped part-way (2 scenarios × 2 methods, 200 steps each).
LONG = """
name = "long"
[simulation]
dt = 1e-3
duration = 0.2
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.3 }
[[scenarios]]
name = "circle"
trajectory = { kind = "circle", radius = 0.1 }
[[methods]]
name = "pseudoinverse"
[[methods]]
name = "qp:daqp"
"""

#: The smallest useful config (one short line, one method): tests derive theirs from it.
TINY = {
    "name": "tiny",
    "simulation": {"dt": 0.05, "duration": 0.1},
    "scenarios": [{"name": "line", "trajectory": {"kind": "line", "length": 0.01}}],
    "methods": [{"name": "pseudoinverse"}],
}


def tiny(**changes) -> dict:
    """A deep copy of `TINY` with top-level tables replaced (None: removed)."""
    import copy

    data = copy.deepcopy(TINY)
    data.update(changes)
    return {k: v for k, v in data.items() if v is not None}


def one_error_line(result, *fragments) -> str:
    """The single `error: …` line of a refused command (exit 2, no traceback, not an
    internal error), holding every fragment."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ") and "internal error" not in lines[0], lines[0]
    assert "Traceback" not in result.output
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def random_state(robot, rng, speed=1.0):
    q = rng.uniform(0.9 * robot.lower, 0.9 * robot.upper)
    qd = rng.uniform(-speed, speed, robot.n)
    return q, qd


# Step problems of the PUMA 560 at random states, their reference solutions and the KKT
# residual of (9) (tests of the methods and of the QP backends).
QP_METHODS = [name for name in METHODS if name.startswith("qp:")]


def make_method(name):
    cls = METHODS[name]
    method = cls(cls.Settings())
    method.reset(6, 3)
    return method


def step_problems(puma, count, bounded, seed=0, tight=False):
    rng = np.random.default_rng(seed)
    out = []
    limits = JointLimitsConfig(mu=20.0, eta=0.9)
    for _ in range(count):
        q, qd = random_state(puma, rng)
        t = puma.terms(q, qd)
        rdd = rng.normal(scale=0.5, size=3)
        lo = hi = None
        if bounded:
            lo, hi = acceleration_bounds(q, puma.lower, puma.upper, limits)
            if tight:  # bounds that bind: a box around 0 narrower than the free optimum
                lo, hi = np.maximum(lo, -2.0), np.minimum(hi, 2.0)
        p = StepProblem(t.inertia, t.bias, t.jacobian, rdd, lo, hi)
        if tight and _solve_reference(p) is None:
            continue  # the box made this one infeasible: not a test of agreement
        out.append(p)
    return out


def _solve_reference(p: StepProblem) -> np.ndarray | None:
    if p.has_rows:
        # proxqp's own API with the rows two-sided: through qpsolvers (G, h: each row twice,
        # once per side) it can call a feasible problem infeasible. The duality-gap test
        # keeps it from stopping with θ̈ a little inside an active bound.
        from proxsuite import proxqp

        from torqueopt_cli.methods.qp.rows import row_bounds

        box = {} if p.lower is None else {"l_box": p.lower, "u_box": p.upper}
        res = proxqp.dense.solve(
            p.W, p.c, p.jacobian, p.rdd, p.rows, *row_bounds(p), **box,
            eps_abs=1e-12, eps_rel=0.0, check_duality_gap=True, eps_duality_gap_abs=1e-12,
            eps_duality_gap_rel=0.0,
        )  # fmt: skip
        return res.x if res.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED else None
    return qpsolvers.solve_qp(
        p.W, p.c, A=p.jacobian, b=p.rdd, lb=p.lower, ub=p.upper,
        solver="proxqp", eps_abs=1e-12, eps_rel=0.0,
    )  # fmt: skip


def reference(p: StepProblem) -> np.ndarray:
    x = _solve_reference(p)
    assert x is not None
    return x


def kkt_residual(p: StepProblem, qdd: np.ndarray) -> float:
    """Residual of the KKT conditions of (9) with the problem's cost ½θ̈ᵀWθ̈ + cᵀθ̈ (W = H,
    c = b: the paper's), with multipliers recovered by least squares."""
    grad = p.W @ qdd + p.c  # = Jᵀλ + ν, ν ≥ 0 at upper, ≤ 0 at lower bounds
    n = p.n
    if p.lower is None:
        active = np.zeros(n, bool)
    else:
        active = (qdd <= p.lower + 1e-7) | (qdd >= p.upper - 1e-7)
    A = np.hstack([p.jacobian.T, np.eye(n)[:, active]])
    mult, *_ = np.linalg.lstsq(A, grad, rcond=None)
    stationarity = np.abs(A @ mult - grad).max()
    nu = mult[p.m :]
    dual = 0.0
    if active.any():
        # Wθ̈ + c = Jᵀλ + ν_lower − ν_upper with ν ≥ 0: ν ≥ 0 at a lower bound, ≤ 0 at an upper.
        sign = np.where(qdd[active] >= p.upper[active] - 1e-7, -1.0, 1.0)
        dual = max(0.0, (-(sign * nu)).max())
    primal = np.abs(p.jacobian @ qdd - p.rdd).max()
    if p.lower is not None:
        primal = max(primal, (p.lower - qdd).max(), (qdd - p.upper).max())
    return max(stationarity, dual, primal)


def torque_problems(puma, count, seed=0, tight=False, fraction=0.6, margin=0.5, one_sided=False):
    """Bounded step problems with joint-torque rows τ⁻ ≤ Hθ̈ + b ≤ τ⁺ that bind.

    The rows are H with bounds τ± − b, the torque interval [τ⁻, τ⁺] centred on b (the
    torque at θ̈ = 0) with half-width `fraction`·|τ − b| + `margin` per joint, τ that of
    the solution without rows: so the rows cut into the free optimum. (An interval
    around 0 of `fraction`·|τ| is infeasible with the PUMA's gravity torques: θ̈ would have
    to go far outside its box.) The margin keeps the intervals from nearly closing, where
    the interior-point backends lose digits and HiGHS's QP solver can cycle. Problems
    whose rows make them infeasible are dropped (`constraints_feasible`).

    Args:
        fraction: Half-width of the torque interval relative to |τ − b|.
        margin: Added half-width in [N·m].
        one_sided: Free one side of every other row (alternately τ⁻ = −∞, τ⁺ = +∞).
    """
    from torqueopt_cli.methods.qp import constraints_feasible

    out = []
    for p in step_problems(puma, count, bounded=True, seed=seed, tight=tight):
        half = fraction * np.abs(p.inertia @ reference(p)) + margin
        p.rows, p.rows_lower, p.rows_upper = p.inertia.copy(), -half, half.copy()
        if one_sided:
            p.rows_lower[0::4] = -np.inf
            p.rows_upper[2::4] = np.inf
        if constraints_feasible(p) and _solve_reference(p) is not None:
            out.append(p)
    return out


def active_rows(p: StepProblem, qdd: np.ndarray, tol: float = 1e-7) -> int:
    """How many of the rows' sides hold with equality (within `tol`) at θ̈."""
    a = p.rows @ qdd
    return int(((a <= p.rows_lower + tol) | (a >= p.rows_upper - tol)).sum())


def kkt_residual_rows(p: StepProblem, qdd: np.ndarray, active_tol: float = 1e-7) -> float:
    """Residual of the KKT conditions of (9) with its bounds and general rows.

    Every inequality is taken as gᵀθ̈ ≤ h (θ̈ ≤ ξ⁺: g = e_i; ξ⁻ ≤ θ̈: g = −e_i; a row's upper
    side: g = a, its lower side: g = −a); those holding within `active_tol` form the active
    set G_act. Stationarity Hθ̈ + b = Jᵀλ − G_actᵀμ with μ ≥ 0 is solved by NNLS (λ = λ⁺ − λ⁻),
    so dual feasibility and complementarity hold by construction and the residual is
    max(stationarity, primal infeasibility). Counting a nearly active side as active is
    harmless (its μ comes out 0).
    """
    from scipy.optimize import nnls

    n = p.n
    normals, slacks = [], []
    if p.lower is not None:
        normals += [np.eye(n), -np.eye(n)]
        slacks += [p.upper - qdd, qdd - p.lower]
    if p.has_rows:
        a = p.rows @ qdd
        up, lo = np.isfinite(p.rows_upper), np.isfinite(p.rows_lower)
        normals += [p.rows[up], -p.rows[lo]]
        slacks += [p.rows_upper[up] - a[up], a[lo] - p.rows_lower[lo]]
    G = np.vstack(normals) if normals else np.zeros((0, n))
    slack = np.concatenate(slacks) if slacks else np.zeros(0)
    active = slack <= active_tol
    grad = p.W @ qdd + p.c  # the problem's cost (W = H, c = b: the paper's)
    columns = np.hstack([p.jacobian.T, -p.jacobian.T, -G[active].T])
    _, stationarity = nnls(columns, grad)
    primal = np.abs(p.jacobian @ qdd - p.rdd).max()
    if slack.size:
        primal = max(primal, -slack.min())
    return max(stationarity, primal)


# A `torqueopt` process that stops at a chosen point of its own code, so that a test can
# kill it there: deterministic on any machine, unlike a kill after a sleep.
_PAUSE_HOOK = """
import functools, importlib, sys, time
signal_file, target, when, nth, match = sys.argv[1:6]
del sys.argv[1:6]
module_name, attr = target.split(":")
owner = importlib.import_module(module_name)
for part in attr.split(".")[:-1]:
    owner = getattr(owner, part)
name = attr.split(".")[-1]
real = getattr(owner, name)
calls = [0]

def pause():
    open(signal_file, "w").close()
    time.sleep(600)

@functools.wraps(real)
def hooked(*args, **kwargs):
    counted = match in " ".join(map(str, args)) if match else True
    calls[0] += counted
    hit = counted and calls[0] == int(nth)
    if hit and when == "before":
        pause()
    result = real(*args, **kwargs)
    if hit and when == "after":
        pause()
    return result

setattr(owner, name, hooked)
from torqueopt_cli.cli import main
main()
"""


def _start_paused(tmp_path, args, target, when="after", nth=1, match="", timeout=120.0, **popen):
    """Start ``torqueopt ARGS`` in a subprocess that pauses at a given call.

    Args:
        args: Command-line arguments of `torqueopt`.
        tmp_path: Folder for the signal file.
        target: ``module:attribute`` (e.g. ``torqueopt_cli.runner.execute:write_csv``) to pause at.
        when: ``before`` or ``after`` the call.
        nth: Pause at the nth call (counting only calls whose arguments contain `match`).
        match: Substring of the call's arguments that makes a call count ('' counts all).
        timeout: Seconds to wait for the pause before failing the test, in [s].
        popen: Further `subprocess.Popen` arguments (stdout and stderr default to DEVNULL).

    Returns:
        The process, paused (it sleeps until killed).
    """
    import subprocess
    import sys
    import time

    signal_file = tmp_path / f".paused-{time.monotonic_ns()}"
    popen = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, **popen}
    proc = subprocess.Popen(
        [sys.executable, "-c", _PAUSE_HOOK, str(signal_file), target, when, str(nth), match,
         *map(str, args)],
        **popen,
    )  # fmt: skip
    deadline = time.monotonic() + timeout
    while not signal_file.exists():
        if proc.poll() is not None:
            raise AssertionError(f"torqueopt ended (exit {proc.returncode}) before {target}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"torqueopt did not reach {target} within {timeout} s")
        time.sleep(0.005)
    return proc


@pytest.fixture
def start_paused(tmp_path):
    """`_start_paused` with the test's tmp_path; the process is killed at teardown if alive."""
    procs = []

    def start(args, target, when="after", nth=1, match="", **popen):
        procs.append(_start_paused(tmp_path, args, target, when, nth, match, **popen))
        return procs[-1]

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.fixture
def clean_registry():
    """The method registry restored in place after each test (registrations are global)."""
    saved = (dict(registry.METHODS), dict(registry.RUNTIME_METHODS), list(registry.PLUGIN_NOTES),
             dict(registry.PLUGIN_SOURCES), dict(registry.PLUGIN_ORIGINS))  # fmt: skip
    yield
    for live, old in zip(
        (registry.METHODS, registry.RUNTIME_METHODS, registry.PLUGIN_NOTES,
         registry.PLUGIN_SOURCES, registry.PLUGIN_ORIGINS), saved, strict=True,
    ):  # fmt: skip
        live.clear()
        live.extend(old) if isinstance(live, list) else live.update(old)


# Helpers shared by several test files.

cli = CliRunner()


CIRCLE = {"kind": "circle", "radius": 0.10, "tilt": 0.5235987755982988, "duration": 10.0}


runner = CliRunner()


def _write(tmp_path, data, filename="c.toml"):
    path = tmp_path / filename
    path.write_text(tomli_w.dumps(data))
    return path


def _text_config(tmp_path, text, name="cfg.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail the test if anything is simulated (a refusal must come before any allocation)."""
    from torqueopt_cli.runner import case as case_module

    def refuse(*args, **kwargs):
        raise AssertionError("simulate was called")

    monkeypatch.setattr(case_module, "simulate", refuse)


def _tiny_config(tmp_path, filename="tiny.toml", **changes):
    data = tiny(**changes)
    path = tmp_path / filename
    path.write_text(tomli_w.dumps(data))
    return path


TINY_SWEEP = """
name = "tinysweep"
[simulation]
dt = 0.05
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.01, duration = 0.1 }
[[methods]]
name = "pseudoinverse"
[sweep.grid]
"joint_limits.mu" = [20, 200]
"""


@pytest.fixture
def configs(tmp_path):
    """A tiny run config, a tiny sweep config and a one-experiment paper config dir (0.05 s)."""
    cfg = tmp_path / "cfg"
    (cfg / "paper").mkdir(parents=True)
    run = _tiny_config(cfg)
    sweep = cfg / "sweep.toml"
    sweep.write_text(TINY_SWEEP)
    text = (paper.CONFIG_DIR / "line_limits.toml").read_text(encoding="utf-8")
    text, k = re.subn(r"(?m)^duration = 10\.0", "duration = 0.05", text)
    assert k == 1
    (cfg / "paper" / "line_limits.toml").write_text(text, encoding="utf-8")
    return {"run": run, "sweep": sweep, "paper": cfg / "paper"}


def _write_args(command, configs, out, *extra):
    """Arguments of `command` (run, reproduce or sweep) writing to `out`."""
    if command == "run":
        return ["run", str(configs["run"]), "--out", str(out), "-q", *extra]
    if command == "sweep":
        return ["sweep", str(configs["sweep"]), "--out", str(out), "-q", "-j", "1", *extra]
    return ["reproduce", "--quick", "--configs", str(configs["paper"]), "-e", "line_limits",
            "--no-figures", "--jobs", "1", "--out", str(out), "-q", *extra]  # fmt: skip


CLI_SMALL = """
name = "small"
[simulation]
dt = 0.01
duration = 0.5
[joint_limits]
mu = 20.0
eta = 0.9
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.05, duration = 0.5 }
[[scenarios]]
name = "circle"
trajectory = { kind = "circle", radius = 0.05, duration = 0.5 }
joint_limits = { enabled = false }
[[methods]]
name = "pseudoinverse"
[[methods]]
name = "qp:proxqp"
[[methods]]
name = "qp:daqp"
label = "daqp_fast"
"""


@pytest.fixture
def small_config(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(CLI_SMALL)
    return path


VALID = tiny(
    robot={"name": "puma560"},
    joint_limits={"enabled": True, "mu": 20.0, "eta": 0.9},
    feedback={"kp": 0.0, "kd": 0.0},
)


LABEL = "dual_network_with_a_long_label"


CONFIG = f"""
name = "printed"
[simulation]
dt = 0.02
duration = 0.4
[[scenarios]]
name = "line_with_a_long_name"
trajectory = {{ kind = "line", length = 0.05, duration = 0.4 }}
[[scenarios]]
name = "tight"
trajectory = {{ kind = "line", length = 0.05, duration = 1.0 }}
joint_limits = {{ mu = 1e6, eta = 0.01 }}
simulation = {{ dt = 0.01, duration = 1.0 }}
[[methods]]
name = "dual_network"
label = "{LABEL}"
[[methods]]
name = "qp:daqp"
[[methods]]
name = "null_space"
"""


def run(tmp_path, *extra, columns="100"):
    tmp_path.mkdir(exist_ok=True)
    cfg = tmp_path / "printed.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "my results"  # a space: the next commands quote it
    args = ["run", str(cfg), "-o", str(out), *extra]
    return runner.invoke(app, args, env={"COLUMNS": columns}), out


LIMITED = {
    "name": "limited",
    "simulation": {"dt": 0.01, "duration": 0.3},
    "joint_limits": {"enabled": True, "mu": 20.0, "eta": 0.9},
    "scenarios": [{"name": "line", "trajectory": {"kind": "line", "length": 0.05}}],
}


LOOKS_BASE = """
name = "looks"
[simulation]
dt = 1e-2
duration = 0.05
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.2, duration = 5.0 }
"""


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


AGREEMENT = {"qp:osqp": 1e-5, "qp:highs": 1e-5, "qp:clarabel": 1e-6, "qp:piqp": 1e-5}


def criterion_problems(puma, name, count=8, seed=0, bounded=True, tight=False, **settings):
    """Step problems at random states with criterion `name`'s cost (θ(0) random too)."""
    rng = np.random.default_rng(seed)
    limits = JointLimitsConfig(mu=20.0, eta=0.9)
    q0 = 0.3 * rng.standard_normal(puma.n)
    crit = resolve(CriterionConfig(name=name, **settings), q0, np.asarray(puma.effort_max))
    out = []
    while len(out) < count:
        q, qd = random_state(puma, rng)
        t = puma.terms(q, qd)
        rdd = rng.normal(scale=0.5, size=3)
        p = StepProblem(t.inertia.copy(), t.bias.copy(), t.jacobian.copy(), rdd,
                        q=q.copy(), qd=qd.copy())  # fmt: skip
        crit.apply(p)
        if bounded:
            lo, hi = acceleration_bounds(q, puma.lower, puma.upper, limits)
            if tight:  # a box that cuts into this criterion's free optimum
                edge = 0.7 * np.abs(reference(p)).max()
                lo, hi = np.maximum(lo, -edge), np.minimum(hi, edge)
            p.lower, p.upper = lo, hi
        if tight:
            try:
                reference(p)
            except AssertionError:
                continue  # the box made it infeasible: not a test of agreement
        out.append(p)
    return out, crit


def config(radius, scenarios, methods, dt=2e-3):
    """Circles of one turn (the paper's, at a coarser dt) with per-scenario criteria."""
    return {
        "name": "crit",
        "simulation": {"dt": dt},
        "scenarios": [
            {"name": n, "trajectory": {**CIRCLE, "radius": radius}, "criterion": c}
            for n, c in scenarios.items()
        ],
        "methods": methods,
    }


READY = [0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4]


FAST_PANDA = {
    "name": "fast",
    "robot": {"name": "panda"},
    "simulation": {"dt": 1e-3, "q0": READY},
    "joint_limits": {"enabled": False, "reference": "midpoint"},
    "scenarios": [
        {
            "name": "line",
            "trajectory": {
                "kind": "line",
                "length": 0.3,
                "duration": 0.5,
                "direction": [0.0, 1.0, 0.0],
            },
        }
    ],  # fmt: skip
    "methods": [{"name": "pseudoinverse"}, {"name": "qp:proxqp"}, {"name": "qp:daqp"}],
}


def _plan(data):
    return make_plan(parse_config(data, "cfg.toml"))


def _rows(plan):
    return {spec.label: run_case(plan, sc.name, spec) for sc in plan.loaded.scenarios
            for spec in plan.methods}  # fmt: skip


LINE = {
    "name": "plant",
    "simulation": {"dt": 1e-3, "duration": 0.4},
    "scenarios": [
        {"name": "line", "trajectory": {"kind": "line", "length": 0.3, "duration": 10.0}}
    ],
    "methods": [{"name": "pseudoinverse"}, {"name": "qp:daqp"}],
}


def _plant_config(plant=None, feedback=None, methods=None, **tables):
    data = copy.deepcopy(LINE)
    if plant is not None:
        data["plant"] = plant
    if feedback is not None:
        data["feedback"] = feedback
    if methods is not None:
        data["methods"] = [{"name": m} for m in methods]
    data.update(tables)
    return data


def _runs(data):
    plan = make_plan(parse_config(data, "cfg.toml"))
    sc = plan.loaded.scenarios[0]
    return {spec.label: run_case(plan, sc.name, spec) for spec in plan.methods}


def _chain_urdf(joints: int, name: str = "chain") -> str:
    """A serial chain of `joints` revolute joints (alternating z and y axes) with a tip frame."""
    links = ['  <link name="base"/>']
    parent = "base"
    for i in range(joints):
        links.append(
            f'  <link name="l{i}"><inertial><mass value="1"/><origin xyz="0 0 0.2"/>'
            '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>'
            "</link>"
        )
        links.append(
            f'  <joint name="j{i}" type="revolute"><parent link="{parent}"/>'
            f'<child link="l{i}"/><origin xyz="0 0 {0.4 if i else 0}"/>'
            f'<axis xyz="{"0 0 1" if i % 2 == 0 else "0 1 0"}"/>'
            '<limit lower="-2" upper="2" effort="10" velocity="1"/></joint>'
        )
        parent = f"l{i}"
    links.append('  <link name="tip"/>')
    links.append(
        f'  <joint name="tip_joint" type="fixed"><parent link="{parent}"/><child link="tip"/>'
        '<origin xyz="0.1 0 0.4"/></joint>'
    )
    return f'<?xml version="1.0"?>\n<robot name="{name}">\n' + "\n".join(links) + "\n</robot>\n"


ROBOT_TOML = """
[robot]
name = "{urdf}"
tip_frame = "tip"
task = "{task}"
[joint_limits]
reference = "midpoint"
[simulation]
dt = 0.01
duration = 0.1
[[scenarios]]
name = "line"
trajectory = {{ kind = "line", length = 0.02, duration = 0.1 }}
[[methods]]
name = "pseudoinverse"
"""


def _python(code: str, cwd: Path, **env) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True,
        env={**os.environ, **env}, timeout=300,
    )  # fmt: skip


PATHS_SMALL = """
name = "small"
[simulation]
dt = 0.02
duration = 0.2
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.05, duration = 0.2 }
[[methods]]
name = "pseudoinverse"
[[methods]]
name = "qp:daqp"
"""


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A small results directory with CSV time series (never modified: copy it first)."""
    root = tmp_path_factory.mktemp("paths")
    cfg = root / "small.toml"
    cfg.write_text(PATHS_SMALL, encoding="utf-8")
    out = root / "res"
    res = invoke("run", cfg, "--out", out, "-q", "--timeseries", "csv")  # text to edit
    assert res.exit_code == 0, res.output
    return out


def copy_of(results, tmp_path, name="copy") -> Path:
    target = tmp_path / name
    shutil.copytree(results, target)
    return target


def edit_summary(folder: Path, row: int, column: str, value: str) -> None:
    frame = pd.read_csv(folder / "summary.csv", dtype=str, keep_default_na=False)
    frame.loc[row, column] = value
    frame.to_csv(folder / "summary.csv", index=False)


PRINT_CONFIG = """
name = "print"
[robot]
name = "puma560"
[simulation]
dt = 1e-2
duration = 0.1
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.30, duration = 10.0 }
[[scenarios]]
name = "tight"
trajectory = { kind = "line", length = 0.30, duration = 0.2 }
joint_limits = { mu = 1e6, eta = 0.01 }
[[methods]]
name = "pseudoinverse"
[[methods]]
name = "null_space"
[[methods]]
name = "qp:proxqp"
[[methods]]
name = "qp:daqp"
"""


@pytest.fixture(scope="module")
def print_results(tmp_path_factory):
    root = tmp_path_factory.mktemp("print")
    cfg = root / "print.toml"
    cfg.write_text(PRINT_CONFIG, encoding="utf-8")
    out = root / "results"
    res = runner.invoke(app, ["run", str(cfg), "--out", str(out), "--force", "--quiet"])
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture
def saved(monkeypatch):
    """Every Figure the commands save, in order (the real objects, after drawing)."""
    figures: list[Figure] = []
    original = Figure.savefig

    def record(self, *args, **kwargs):
        if not figures or figures[-1] is not self:
            figures.append(self)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", record)
    return figures


def legend_colours(fig: Figure, title: str | None = None) -> dict[str, str]:
    """label → hex colour of the entries of the figure's legend (the one titled `title`)."""
    for legend in fig.legends:
        if title is None or legend.get_title().get_text() == title:
            return {
                t.get_text(): to_hex(h.get_color())
                for t, h in zip(legend.get_texts(), legend.legend_handles, strict=True)
            }
    raise AssertionError(f"no legend {title!r}")


def png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def _make(name, api):
    cls = METHODS[name]
    method = cls(cls.Settings(api=api))
    method.reset(6, 3)
    return method


STATIONARITY = {"qp:osqp": 1e-4, "qp:highs": 1e-5, "qp:clarabel": 1e-6, "qp:piqp": 1e-5}


def _split(p, mult):
    m, n = p.m, p.n
    z_box, y, z_rows = mult[:n], mult[n : n + m], mult[m + n :]
    assert z_rows.shape == ((p.rows.shape[0],) if p.has_rows else (0,))
    return y, z_box, z_rows


def _valid_plan(extra_scenarios=None, methods_list=None, **top):
    data = copy.deepcopy(VALID)
    data["simulation"] = {"dt": 0.01, "duration": 1.0}
    data["scenarios"][0]["trajectory"] = {"kind": "line", "length": 0.05, "duration": 1.0}
    data["scenarios"] += extra_scenarios or []
    data["methods"] = methods_list or [{"name": "pseudoinverse"}, {"name": "qp:daqp"}]
    data.update(top)
    return make_plan(parse_config(data, "test"))


class _OddMultipliers(InertiaWeightedPseudoinverse):
    """The pseudoinverse's θ̈, with a state and multipliers of the wrong form."""

    name = "odd_multipliers"
    stateful = True
    form = None

    def state_size(self, n, m):
        return 3

    @classmethod
    def state_multipliers(cls, state, n, m):
        return cls.form(len(state), n, m)

    def solve(self, problem, commit=True):
        sol = super().solve(problem, commit)
        sol.state = np.zeros(3)
        return sol


SMALL = """
name = "small"
[simulation]
dt = 0.02
duration = 0.2
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.05, duration = 0.2 }
[[methods]]
name = "dual_network"
[[methods]]
name = "qp:proxqp"
"""


def _complete(row):
    assert row["status"] == "ok", row
    assert row["steps"] == 100 and np.isfinite(row["max_position_error_m"])


def _tree(root: Path) -> dict[str, bytes | None]:
    """Every path under `root` with its content (None for directories)."""
    return {
        str(p.relative_to(root)): None if p.is_dir() else p.read_bytes()
        for p in sorted(root.rglob("*"))
    }


def _returns(kind: str, problem, commit: bool):
    """What a broken `solve` returns for the step, by kind."""
    n = problem.n
    good = np.zeros(n)
    if kind == "short":
        return StepSolution(np.zeros(n - 3))
    if kind == "matrix":
        return StepSolution(np.zeros((n, 1)))
    if kind == "nan":
        return StepSolution(np.full(n, np.nan) if problem.t > 0.05 else good)
    if kind == "inf_in_stage":  # rk4: only the uncommitted stages are broken
        return StepSolution(good if commit else np.full(n, np.inf))
    if kind == "complex":
        return StepSolution(np.zeros(n, dtype=complex))
    if kind == "strings":
        return StepSolution(["0"] * n)
    if kind == "none":
        return StepSolution(None)
    if kind == "tuple":
        return (good, 0)
    if kind == "dict":
        return {"qdd": good}
    if kind == "ragged":
        return StepSolution([0.0, [1.0, 2.0]])
    if kind == "negative_iterations":
        return StepSolution(good, iterations=-1)
    if kind == "text_residual":
        return StepSolution(good, residual="small")
    if kind == "long_state":
        return StepSolution(good, state=np.zeros(50))
    if kind == "raises_in_stage":
        if not commit:
            raise ZeroDivisionError("stage bug")
        return StepSolution(good)
    raise AssertionError(kind)


def _broken(kind: str, kernel: bool = False, k_state: int = 0):
    """A plug-in method whose `solve` returns a broken value; `kernel`: one that always falls
    back to `solve` (a kernel id the compiled loop does not know)."""

    class Broken(Method):
        name = "broken"

        def state_size(self, n, m):
            return k_state

        def compiled_step(self):
            return CompiledStep(99, np.zeros(0)) if kernel else None

        def solve(self, problem, commit=True):
            return _returns(kind, problem, commit)

    return Broken


def _line_run(method, torque_max, duration=0.3, compiled=True):
    from torqueopt_cli.runner.build import build_trajectory
    from torqueopt_cli.simulation import simulate

    data = tiny(torque_limits={"enabled": True, "max": list(torque_max)},
                simulation={"dt": 1e-3, "duration": duration})  # fmt: skip
    plan = _plan(data)
    sc = plan.loaded.scenarios[0]
    q0, qd0 = plan.initial[sc.name]
    rec = simulate(plan.robot, build_trajectory(sc, plan.robot.tip_position(q0)), method, dt=1e-3,
                   duration=duration, q0=q0, qd0=qd0, limits=sc.joint_limits,
                   feedback=sc.feedback, physical=plan.limits_of(sc),
                   use_compiled=compiled)  # fmt: skip
    return rec, plan


ODD_NAMES = ["null", "NA", "None", "nan", "007", "1e3"]


AS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


needs_non_root = pytest.mark.skipif(AS_ROOT, reason="root ignores file permissions")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("fmt")
    (root / "small.toml").write_text(SMALL)
    res = invoke("run", root / "small.toml", "--out", root / "res", "-q")
    assert res.exit_code == 0, res.output
    return root / "res"


#: A config's text without methods (tests add their own `[[methods]]`).
TINY_TOML = """
[simulation]
dt = 0.05
duration = 0.1
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.05, duration = 0.1 }
"""

#: A long run's config text, `duration` and the trajectory's left to fill in.
LONG_TOML = """
[simulation]
dt = 1e-4
{duration}
[[scenarios]]
name = "long"
trajectory = {{ kind = "line", length = 0.1, duration = {trajectory} }}
[[methods]]
name = "pseudoinverse"
"""


class _RowsReference(Method):
    """proxqp through qpsolvers with the rows as G, h; keeps every problem it saw."""

    name = "rows_reference"
    constraints = frozenset({"bounds", "rows"})

    def reset(self, n, m):
        self.seen = []

    def solve(self, problem, commit=True):
        import qpsolvers

        from torqueopt_cli.exceptions import Status, StepFailure

        p = problem
        self.seen.append((p.inertia.copy(), p.bias.copy(), p.rows.copy(), p.rows_lower.copy(),
                          p.rows_upper.copy()))  # fmt: skip
        G = np.vstack([p.rows, -p.rows])
        h = np.concatenate([p.rows_upper, -p.rows_lower])
        x = qpsolvers.solve_qp(p.inertia, p.bias, G, h, p.jacobian, p.rdd, p.lower, p.upper,
                               solver="proxqp", eps_abs=1e-10, eps_rel=0)  # fmt: skip
        if x is None:
            raise StepFailure(Status.INFEASIBLE, "rows_reference: no solution")
        return StepSolution(np.ascontiguousarray(x))
