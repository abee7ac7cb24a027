"""The direct QP (9) through every installed backend: KKT, agreement, failures, APIs."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import (
    AGREEMENT,
    QP_METHODS,
    STATIONARITY,
    _make,
    _solve_reference,
    _split,
    _write,
    active_rows,
    kkt_residual,
    kkt_residual_rows,
    make_method,
    one_error_line,
    reference,
    runner,
    step_problems,
    tiny,
    torque_problems,
)

from torqueopt_cli.cli import app
from torqueopt_cli.exceptions import StepFailure
from torqueopt_cli.methods import METHODS
from torqueopt_cli.methods.qp import NATIVE
from torqueopt_cli.runner.optimality import inequalities

#: Agreement with proxqp on bounded problems: interior-point and ADMM backends
#: stop at their (tight) tolerances, active-set backends are exact.


@pytest.mark.parametrize("name", QP_METHODS)
@pytest.mark.parametrize("tight", [False, True])
def test_qp_variants_satisfy_kkt_and_agree_with_proxqp(puma, name, tight):
    method = make_method(name)
    tol = AGREEMENT.get(name, 1e-8)
    for p in step_problems(puma, 20, bounded=True, seed=1, tight=tight):
        qdd = method.solve(p).qdd
        np.testing.assert_allclose(qdd, reference(p), atol=tol)
        assert kkt_residual(p, qdd) < max(tol, 1e-7) * 10


def test_tight_problems_have_active_bounds(puma):
    active = 0
    probs = step_problems(puma, 20, bounded=True, seed=1, tight=True)
    assert len(probs) >= 10
    for p in probs:
        x = reference(p)
        active += int(((x <= p.lower + 1e-9) | (x >= p.upper - 1e-9)).sum())
    assert active > 5  # the agreement test above does exercise the bounds


def test_infeasible_qp_is_reported(puma):
    p = step_problems(puma, 1, bounded=True)[0]
    p.lower, p.upper = np.zeros(6), np.zeros(6)  # θ̈ = 0 cannot give r̈_d ≠ 0
    for name in QP_METHODS:
        with pytest.raises(StepFailure) as info:
            make_method(name).solve(p)
        assert info.value.status in ("infeasible", "error"), name


def test_feasibility_check_tells_infeasible_from_backend_failure(puma):
    from torqueopt_cli.methods.qp import constraints_feasible

    p = step_problems(puma, 1, bounded=True)[0]
    assert constraints_feasible(p)
    p.lower, p.upper = np.zeros(6), np.zeros(6)
    assert not constraints_feasible(p)


@pytest.mark.parametrize("backend", sorted(set(NATIVE) & {m[3:] for m in QP_METHODS}))
def test_a_backends_infeasible_verdict_is_checked(puma, backend, monkeypatch):
    """A native backend that calls a feasible QP infeasible gives 'error' saying so; a truly
    infeasible QP stays 'infeasible'."""
    from torqueopt_cli.exceptions import Status

    method = make_method(f"qp:{backend}")
    feasible = step_problems(puma, 1, bounded=True)[0]
    infeasible = step_problems(puma, 1, bounded=True)[0]
    infeasible.lower, infeasible.upper = np.zeros(6), np.zeros(6)

    def wrong(problem):
        raise StepFailure(Status.INFEASIBLE, f"{backend}: says infeasible")

    monkeypatch.setattr(method._native, "solve", wrong)
    with pytest.raises(StepFailure) as info:
        method.solve(feasible)
    assert info.value.status == "error" and "although the QP's constraints are feasible" in str(
        info.value.message
    )
    with pytest.raises(StepFailure) as info:
        method.solve(infeasible)
    assert info.value.status == "infeasible"


@pytest.mark.parametrize("backend", sorted(set(NATIVE) & {m[3:] for m in QP_METHODS}))
def test_native_path_agrees_with_qpsolvers_path(puma, backend):
    cls = METHODS[f"qp:{backend}"]
    native, generic = cls(cls.Settings()), cls(cls.Settings(api="qpsolvers"))
    native.reset(6, 3)
    generic.reset(6, 3)
    for p in step_problems(puma, 20, bounded=True, seed=7, tight=True):
        np.testing.assert_allclose(native.solve(p).qdd, generic.solve(p).qdd, atol=1e-8)


@pytest.mark.skipif("qp:highs" not in QP_METHODS, reason="highspy not installed")
@pytest.mark.parametrize("api", ["native", "qpsolvers"])
def test_highs_prints_nothing_on_stdout(puma, capfd, api):
    import subprocess
    import sys

    # A fresh process: HiGHS prints its banner only for the first Highs object of a process.
    code = (
        "from torqueopt_cli.methods import METHODS, StepProblem; import numpy as np;"
        f"m = METHODS['qp:highs'](METHODS['qp:highs'].Settings(api='{api}')); m.reset(6, 3);"
        "p = StepProblem(np.eye(6), np.ones(6), np.eye(3, 6), np.ones(3), -9 * np.ones(6),"
        " 9 * np.ones(6)); print(round(float(m.solve(p).qdd[0]), 6), end='')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout == "1.0"  # the solution, and nothing else


# General rows: joint-torque limits τ⁻ ≤ Hθ̈ + b ≤ τ⁺ as rows H, bounds τ± − b.

APIS = ["native", "qpsolvers"]
_TORQUE_SETS: dict = {}


def _torque_set(puma, tight, one_sided):
    """`torque_problems` with their references, made once per session and kind."""
    key = (tight, one_sided)
    if key not in _TORQUE_SETS:
        probs = torque_problems(puma, 30, seed=2, tight=tight, one_sided=one_sided)
        _TORQUE_SETS[key] = [(p, reference(p)) for p in probs]
    return _TORQUE_SETS[key]


def _without_rows(p):
    from dataclasses import replace

    return replace(p, rows=None, rows_lower=None, rows_upper=None)


def test_qp_variants_honour_rows():
    for name in QP_METHODS:
        assert METHODS[name].constraints == frozenset({"bounds", "rows"}), name
        assert METHODS[name].uses_bounds


@pytest.mark.parametrize("one_sided", [False, True])
@pytest.mark.parametrize("tight", [False, True])
def test_torque_rows_bind_and_the_reference_satisfies_kkt(puma, tight, one_sided):
    pairs = _torque_set(puma, tight, one_sided)
    assert len(pairs) >= 10
    active = 0
    for p, x in pairs:
        assert kkt_residual_rows(p, x) < 1e-9
        active += active_rows(p, x)
    assert active > 10  # many rows hold with equality: the tests below do exercise them
    # Without its rows the optimum breaks them in most problems (so ignoring them shows).
    broken = 0
    for p, _ in pairs:
        a = p.rows @ reference(_without_rows(p))
        broken += bool(((a < p.rows_lower - 1e-6) | (a > p.rows_upper + 1e-6)).any())
    assert broken > len(pairs) // 2


@pytest.mark.parametrize("api", APIS)
@pytest.mark.parametrize("name", QP_METHODS)
@pytest.mark.parametrize("one_sided", [False, True])
@pytest.mark.parametrize("tight", [False, True])
def test_qp_variants_with_torque_rows_agree_and_satisfy_kkt(puma, name, api, tight, one_sided):
    method = _make(name, api)
    tol = AGREEMENT.get(name, 1e-8)
    for p, x in _torque_set(puma, tight, one_sided):
        qdd = method.solve(p).qdd
        np.testing.assert_allclose(qdd, x, atol=tol, rtol=0)
        assert kkt_residual_rows(p, qdd, active_tol=max(tol, 1e-7) * 10) < max(tol, 1e-7) * 10


@pytest.mark.parametrize("api", APIS)
@pytest.mark.parametrize("name", QP_METHODS)
def test_no_rows_and_zero_rows_behave_identically(puma, name, api):
    """rows = None and rows of shape (0, n) are the same box-only problem on every path."""
    from dataclasses import replace

    none, empty = _make(name, api), _make(name, api)
    for p in step_problems(puma, 10, bounded=True, seed=4, tight=True):
        q = replace(p, rows=np.zeros((0, 6)), rows_lower=np.zeros(0), rows_upper=np.zeros(0))
        assert not q.has_rows
        a, b = none.solve(p), empty.solve(q)
        # (proxqp's last digits depend on its buffers' alignment: not bit for bit.)
        np.testing.assert_allclose(a.qdd, b.qdd, atol=1e-13, rtol=0)
        assert a.iterations == b.iterations


@pytest.mark.parametrize("api", APIS)
@pytest.mark.parametrize("name", QP_METHODS)
def test_rows_that_contradict_the_task_or_the_box_are_infeasible(puma, name, api):
    from torqueopt_cli.methods.qp import constraints_feasible

    p = torque_problems(puma, 3, seed=2)[0]
    task = _without_rows(p)  # rows J with an upper side below r̈_d: no Jθ̈ = r̈_d
    task.rows, task.rows_lower, task.rows_upper = p.jacobian.copy(), np.full(3, -np.inf), p.rdd - 1
    box = _without_rows(p)  # a torque interval no θ̈ in the box reaches
    box.rows, box.rows_lower, box.rows_upper = p.rows, p.rows_lower + 1e3, p.rows_upper + 1e3
    for q in (task, box):
        assert not constraints_feasible(q)
        with pytest.raises(StepFailure) as info:
            _make(name, api).solve(q)
        assert info.value.status == "infeasible", info.value.message


@pytest.mark.parametrize("api", APIS)
@pytest.mark.parametrize("name", QP_METHODS)
def test_rows_changing_within_a_run(puma, name, api):
    """One method instance through steps whose rows come, go and change shape or free sides:
    every step agrees with the reference (the native paths rebuild what changed)."""
    from dataclasses import replace

    tol = AGREEMENT.get(name, 1e-8)
    method = _make(name, api)
    pairs = _torque_set(puma, False, False)
    # proxqp through qpsolvers calls some of the box-free ones infeasible (see below).
    box_free = (name, api) != ("qp:proxqp", "qpsolvers")
    steps = []
    for i, (p, _) in enumerate(pairs[:8]):
        lower, upper = p.rows_lower.copy(), p.rows_upper.copy()
        lower[1], upper[1] = -np.inf, np.inf  # a row free on both sides
        half = {"rows": p.rows[::2], "rows_lower": p.rows_lower[::2]}
        steps += [
            p,
            _without_rows(p),  # box only
            replace(p, **half, rows_upper=p.rows_upper[::2]),  # fewer rows
            replace(p, rows_lower=lower, rows_upper=upper),
            replace(p, lower=None, upper=None) if i % 2 and box_free else p,  # no box
        ]
    for q in steps:
        np.testing.assert_allclose(method.solve(q).qdd, reference(q), atol=tol, rtol=0)


def test_feasibility_check_includes_the_rows(puma):
    from torqueopt_cli.methods.qp import constraints_feasible

    p = torque_problems(puma, 3, seed=2)[0]
    assert constraints_feasible(p) and constraints_feasible(_without_rows(p))
    p.rows_lower, p.rows_upper = p.rows_lower + 1e3, p.rows_upper + 1e3
    assert not constraints_feasible(p) and constraints_feasible(_without_rows(p))
    p.rows_lower[:] = -np.inf  # only the upper sides left, all far above: feasible again
    assert constraints_feasible(p)
    p.rows_upper[:] = np.inf  # every side free
    assert constraints_feasible(p)


@pytest.mark.skipif("qp:proxqp" not in QP_METHODS, reason="proxsuite not installed")
@pytest.mark.xfail(strict=True, reason="proxqp 0.8 with each row twice (qpsolvers' G, h)")
def test_proxqp_through_qpsolvers_on_rows_without_a_box(puma):
    """A known backend limitation, kept in view: through qpsolvers the rows reach proxqp as
    G = [A; −A], and on this feasible step (no box) it stops PRIMAL_INFEASIBLE after 6
    iterations ('error' after the LP check); its native path (two-sided C, l, u) solves it."""
    from dataclasses import replace

    p = replace(_torque_set(puma, False, False)[1][0], lower=None, upper=None)
    np.testing.assert_allclose(_make("qp:proxqp", "native").solve(p).qdd, reference(p), atol=1e-8)
    _make("qp:proxqp", "qpsolvers").solve(p)  # raises StepFailure('error')


# HiGHS: hot starts from the previous step (its cold start breaks the equality rows of
# feasible steps: docs/paper.md, "HiGHS's starting point").

needs_highs = pytest.mark.skipif("qp:highs" not in QP_METHODS, reason="highspy not installed")


def _paper_line(duration, methods):
    """The paper's line with μ = 2, η = 0.8 for its first `duration` [s], in memory."""
    import torqueopt_cli as to
    from torqueopt_cli.paper.experiments import CONFIG_DIR

    config = to.load_config(CONFIG_DIR / "line_mu2_eta08.toml").override(
        {"simulation.duration": duration, "methods": [{"name": m} for m in methods]}
    )
    return to.run(config, timeseries=True)


def _nearby_steps(problems, count=6, seed=3):
    """Each problem followed by `count` small changes of it (r̈_d, b, the box, the rows'
    bounds): consecutive steps of a trajectory, where a hot start applies."""
    from dataclasses import replace

    rng = np.random.default_rng(seed)
    out = []
    for p in problems:
        for k in range(count + 1):
            s = 1e-3 * k
            change = {
                "rdd": p.rdd + s * rng.normal(size=p.m),
                "bias": p.bias + s * rng.normal(size=p.n),
                "lower": p.lower - s * rng.uniform(size=p.n),
                "upper": p.upper + s * rng.uniform(size=p.n),
            }
            if p.has_rows:
                change["rows_lower"] = p.rows_lower - s
                change["rows_upper"] = p.rows_upper + s
            q = replace(p, **change)
            if _solve_reference(q) is not None:  # the change kept it feasible
                out.append(q)
    return out


#: The first highspy release whose cold start completes the paper's line (measured: 1.15.1
#: and 1.16.0 stop at 0.845 s with 'Solve error', 1.16.1 runs through; docs/paper.md).
HIGHS_COLD_START_FIXED = "1.16.1"


def _highspy_version():
    from importlib.metadata import version

    from packaging.version import Version

    return Version(version("highspy"))


@needs_highs
def test_highs_completes_the_paper_line_and_its_cold_start_as_its_version_does(monkeypatch):
    """The paper's μ = 2, η = 0.8 line, first 1.2 s: with hot starts HiGHS runs through,
    θ̈ as daqp's within AGREEMENT. Started cold at every step (as before the hot start), a
    highspy before 1.16.1 stops with 'Solve error' on a feasible step (at 0.845 s; its
    starting point, docs/paper.md); 1.16.1 completes it cold, as close to daqp."""
    from torqueopt_cli.methods.qp import highs_

    res = _paper_line(1.2, ["qp:highs", "qp:daqp"])
    rows = res.summary.set_index("method")
    assert (rows["status"] == "ok").all(), rows["message"].to_dict()
    qdd = [f"qdd{i}_rad_s2" for i in range(1, 7)]
    highs, daqp = (res.timeseries["line_mu2_eta08", m][qdd].to_numpy() for m in rows.index)
    # Two closed-loop runs (their states part by the solvers' tolerances): still within
    # AGREEMENT over these 1.2 s (measured 2.7e-6 rad/s²).
    np.testing.assert_allclose(highs, daqp, atol=AGREEMENT["qp:highs"], rtol=0)

    monkeypatch.setattr(highs_, "highs_hot_start", lambda *args, **kw: None)
    cold_res = _paper_line(1.2, ["qp:highs"])
    cold = cold_res.summary.iloc[0]
    from packaging.version import Version

    if _highspy_version() < Version(HIGHS_COLD_START_FIXED):
        assert cold["status"] == "error" and "highs: Solve error" in cold["message"]
        assert 0.8 < cold["failure_time_s"] < 0.9
    else:
        assert cold["status"] == "ok", cold["message"]
        cold_qdd = cold_res.timeseries["line_mu2_eta08", "qp:highs"][qdd].to_numpy()
        np.testing.assert_allclose(cold_qdd, daqp, atol=AGREEMENT["qp:highs"], rtol=0)


@needs_highs
@pytest.mark.parametrize("with_rows", [False, True])
def test_highs_hot_starts_agree_with_daqp_and_proxqp(puma, with_rows):
    """Steps a little apart, as along a trajectory: most are hot-started, and every one
    agrees with proxqp and daqp within AGREEMENT and satisfies the KKT conditions."""
    tol = AGREEMENT["qp:highs"]
    if with_rows:
        base = [p for p, _ in _torque_set(puma, True, False)[:6]]
    else:
        base = step_problems(puma, 6, bounded=True, seed=5, tight=True)
    method, daqp = make_method("qp:highs"), make_method("qp:daqp")
    steps = _nearby_steps(base)
    for q in steps:
        qdd = method.solve(q).qdd
        np.testing.assert_allclose(qdd, reference(q), atol=tol, rtol=0)
        np.testing.assert_allclose(qdd, daqp.solve(q).qdd, atol=tol, rtol=0)
        assert kkt_residual_rows(q, qdd, active_tol=10 * tol) < 10 * tol
    native = method._native
    assert native.hot_steps + native.cold_steps == len(steps)
    assert native.hot_steps >= len(steps) // 2  # the hot path is what ran


def test_hot_start_correction_matches_lstsq(puma):
    """The hot start's correction: the Gram solve gives lstsq's least-norm answer where E
    has full row rank; a tall E (more active rows than free joints) goes to lstsq."""
    from torqueopt_cli.methods.qp.highs_ import _least_norm

    rng = np.random.default_rng(3)
    for p in step_problems(puma, 4, bounded=False, seed=8):
        for E in (p.jacobian, p.jacobian[:, :4], np.vstack([p.jacobian, rng.normal(size=(2, 6))])):
            r = rng.normal(size=E.shape[0])
            want = np.linalg.lstsq(E, r, rcond=None)[0]
            np.testing.assert_allclose(_least_norm(E, r), want, atol=1e-12 * (1 + abs(want).max()))
    tall = rng.normal(size=(4, 2))
    r = rng.normal(size=4)
    np.testing.assert_array_equal(_least_norm(tall, r), np.linalg.lstsq(tall, r, rcond=None)[0])


@needs_highs
def test_highs_hot_start_is_feasible_and_on_the_active_set(puma):
    from torqueopt_cli.methods.qp.highs_ import HOT_START_TOL, highs_hot_start

    p, x = _torque_set(puma, True, False)[0]
    q = _nearby_steps([p], count=1)[1]
    tol = 1e-9
    col = np.where(x <= p.lower + tol, -1, np.where(x >= p.upper - tol, 1, 0))
    a = p.rows @ x
    row = np.where(a <= p.rows_lower + tol, -1, np.where(a >= p.rows_upper - tol, 1, 0))
    assert np.abs(col).sum() + np.abs(row).sum() > 0  # some constraint is active
    start = highs_hot_start(q, x, col, row)
    assert start is not None
    np.testing.assert_allclose(q.jacobian @ start, q.rdd, atol=HOT_START_TOL)
    np.testing.assert_array_equal(start[col < 0], q.lower[col < 0])
    np.testing.assert_array_equal(start[col > 0], q.upper[col > 0])
    b = q.rows @ start
    np.testing.assert_allclose(b[row < 0], q.rows_lower[row < 0], atol=1e-12)
    np.testing.assert_allclose(b[row > 0], q.rows_upper[row > 0], atol=1e-12)
    # Rows the projected start breaks (an interval moved past it): no hot start.
    moved = _nearby_steps([p], count=1)[1]
    free = row == 0
    moved.rows_lower = np.where(free, b + 1.0, moved.rows_lower)
    moved.rows_upper = np.where(free, b + 2.0, moved.rows_upper)
    assert highs_hot_start(moved, x, col, row) is None
    # A bound active in the basis but gone (no box): no hot start.
    from dataclasses import replace

    assert highs_hot_start(replace(q, lower=None, upper=None), x, col, row) is None


@needs_highs
@pytest.mark.parametrize("with_rows", [False, True])
def test_highs_falls_back_to_a_cold_start(puma, with_rows, monkeypatch):
    """A start that is not feasible (here: the kept θ̈ moved far off) sends the step the cold
    way, and so does a hot run that fails; both still give the reference's θ̈."""

    tol = AGREEMENT["qp:highs"]
    base = (
        [p for p, _ in _torque_set(puma, False, False)[:2]]
        if with_rows
        else step_problems(puma, 2, bounded=True, seed=6, tight=True)
    )
    first, second, third = _nearby_steps(base[:1], count=2)
    method = make_method("qp:highs")
    native = method._native
    method.solve(first)
    x, basis = native.warm
    native.warm = (x + 1e3, basis)  # infeasible for the next step's box and task
    np.testing.assert_allclose(method.solve(second).qdd, reference(second), atol=tol, rtol=0)
    assert (native.hot_steps, native.cold_steps) == (0, 2)
    # A hot run that HiGHS does not finish: the step is redone cold from a fresh model.
    calls, starts, start = [], [], native._start

    def failing_run():
        calls.append(1)
        native.solver.clearSolver()  # its model status: not optimal
        return native._hs.HighsStatus.kError

    def spied_start(problem):
        starts.append(start(problem))
        return starts[-1]

    monkeypatch.setattr(native, "_start", spied_start)
    native.solver.run = failing_run  # this model's only: the cold retry makes a fresh one
    np.testing.assert_allclose(method.solve(third).qdd, reference(third), atol=tol, rtol=0)
    assert starts == [True] and calls == [1]  # hot-started, failed, redone cold
    assert (native.hot_steps, native.cold_steps) == (0, 3)
    np.testing.assert_allclose(method.solve(first).qdd, reference(first), atol=tol, rtol=0)
    assert starts == [True, True] and native.hot_steps == 1  # hot again on the fresh model


@pytest.mark.parametrize("api", APIS)
@pytest.mark.parametrize("name", QP_METHODS)
def test_a_failure_message_names_the_backend_and_its_own_status(puma, name, api):
    """A failed step's message (the row's `message`) starts with the backend's name and
    carries the backend's own status, after the LP check as before it."""
    p = step_problems(puma, 1, bounded=True)[0]
    p.lower, p.upper = np.zeros(6), np.zeros(6)  # infeasible
    with pytest.raises(StepFailure) as info:
        _make(name, api).solve(p)
    backend = name[3:]
    message = info.value.message
    assert message.startswith(backend), message
    assert len(message) > len(backend) + 2, message  # something after the name


@pytest.mark.parametrize("backend", ["clarabel", "osqp", "piqp", "proxqp"])
def test_the_generic_path_keeps_the_backends_own_status(puma, backend):
    """Through qpsolvers too, where it passes the backend's status on (clarabel, osqp, piqp,
    proxqp): an infeasible step's message holds it beside the LP's verdict."""
    if f"qp:{backend}" not in QP_METHODS:
        pytest.skip(f"{backend} not installed")
    p = step_problems(puma, 1, bounded=True)[0]
    p.lower, p.upper = np.zeros(6), np.zeros(6)
    with pytest.raises(StepFailure) as info:
        _make(f"qp:{backend}", "qpsolvers").solve(p)
    message = info.value.message
    assert info.value.status == "infeasible" and "checked by an LP" in message
    own = message.removeprefix(f"{backend}: ").split(":")[0]
    assert own and own != "no solution" and "infeasible" in own.lower(), message


@pytest.mark.parametrize("api", ["native", "qpsolvers"])
def test_an_undecided_lp_never_confirms_infeasible(puma, monkeypatch, api):
    # linprog's status 1 (iteration limit) or 4 (numerical trouble) was taken as a proof of
    # infeasibility ("checked by an LP").
    import scipy.optimize

    from torqueopt_cli.methods import qp
    from torqueopt_cli.methods.dual_network_discrete import DiscreteDualNetwork

    p = step_problems(puma, 1, bounded=True)[0]
    p.lower, p.upper = np.zeros(6), np.zeros(6)  # infeasible
    assert qp.lp_verdict(p) is False
    real = scipy.optimize.linprog

    def stopped(*args, **kwargs):
        res = real(*args, **kwargs)
        res.status = 1  # HiGHS at its iteration limit
        return res

    monkeypatch.setattr(scipy.optimize, "linprog", stopped)
    assert qp.lp_verdict(p) is None
    solvers = [_make("qp:proxqp", api)]
    if api == "native":
        solvers.append(DiscreteDualNetwork(DiscreteDualNetwork.Settings(max_iter=200)))
    for solver in solvers:
        with pytest.raises(StepFailure) as info:
            solver.reset(puma.n, 3)
            solver.solve(p)
        assert info.value.status in ("error", "diverged"), info.value.message
        if info.value.status == "error":
            assert "could not decide" in info.value.message, info.value.message


@pytest.mark.parametrize("value", [float("nan"), float("inf"), [1.0, float("-inf")]])
def test_a_solver_option_that_is_not_finite_is_refused(tmp_path, value):
    # A NaN tolerance validated, ran every step and then broke the resolved config.toml.
    data = tiny(methods=[{"name": "qp:proxqp", "solver_options": {"eps_abs": value}}])
    line = one_error_line(runner.invoke(app, ["validate", str(_write(tmp_path, data))]))
    assert "solver_options" in line and "eps_abs: should be a finite number" in line


def test_valid_solver_options_still_pass(tmp_path):
    data = tiny(methods=[{"name": "qp:proxqp", "solver_options": {"eps_abs": 1e-9}}])
    assert runner.invoke(app, ["validate", str(_write(tmp_path, data))]).exit_code == 0


#: Stationarity of the returned multipliers, relative to ‖Wθ̈ + c‖∞: active-set backends are
#: exact, interior-point and ADMM ones stop at their tolerances.


def _check(p, sol, tol):
    """Stationarity Wθ̈ + c + Jᵀy + z_box + Rᵀz_rows = 0, and each multiplier's sign on
    the side it holds (+ upper, − lower, 0 on an inactive side)."""
    x = sol.qdd
    mult = sol.multiplier_values()
    assert mult is not None and mult.shape == (p.m + p.n + (p.rows.shape[0] if p.has_rows else 0),)
    y, z_box, z_rows = _split(p, mult)
    g = p.W @ x + p.c
    scale = 1.0 + np.abs(g).max()
    r = g + p.jacobian.T @ y + z_box + (p.rows.T @ z_rows if p.has_rows else 0.0)
    assert np.abs(r).max() <= tol * scale, np.abs(r).max()
    zmax = max(np.abs(z_box).max(), np.abs(z_rows).max(initial=0.0), 1.0)
    big = 1e-3 * zmax  # a multiplier clearly nonzero: its side must hold
    sides = []
    if p.lower is not None:
        sides.append((z_box, x, p.lower, p.upper))
    else:
        assert not z_box.any()
    if p.has_rows:
        sides.append((z_rows, p.rows @ x, p.rows_lower, p.rows_upper))
    for z, a, lo, up in sides:
        width = 1e-4 * (1.0 + np.abs(np.where(np.isfinite(up), up, 0.0)))
        assert np.all((z < big) | (a >= up - width)), (z, a, up)
        assert np.all((z > -big) | (a <= lo + width)), (z, a, lo)
    return np.abs(z_box).max() + np.abs(z_rows).max(initial=0.0)


def _free_sides(p):
    """`p` with joint 4's lower side and joint 6 free (±∞), as a continuous joint's."""
    from dataclasses import replace

    lower, upper = p.lower.copy(), p.upper.copy()
    lower[3], lower[5], upper[5] = -np.inf, -np.inf, np.inf
    return replace(p, lower=lower, upper=upper)


@pytest.mark.parametrize("api", APIS)
@pytest.mark.parametrize("name", QP_METHODS)
def test_every_backends_multipliers_satisfy_stationarity_and_signs(puma, name, api):
    method = _make(name, api)
    tol = STATIONARITY.get(name, 1e-8)
    active = 0.0
    problems = step_problems(puma, 15, bounded=True, seed=4, tight=True)
    problems += step_problems(puma, 5, bounded=False, seed=5)
    problems += torque_problems(puma, 15, seed=2, tight=True)
    problems += torque_problems(puma, 10, seed=3, tight=True, one_sided=True)
    for p in problems:
        active += _check(p, method.solve(p), tol)
    assert active > 1.0  # some bounds and rows are active: their signs were checked


@pytest.mark.parametrize("api", APIS)
@pytest.mark.parametrize("name", QP_METHODS)
def test_a_box_with_free_sides_is_solved_by_every_backend(puma, name, api):
    """A joint without a side (a continuous joint's ±∞ bounds) among bounded ones: every
    path gives the reference solution and multipliers that hold (clarabel's native path
    stopped "DualInfeasible" at every such step), also after steps with a full box."""
    method = _make(name, api)
    tol = STATIONARITY.get(name, 1e-8)
    full = step_problems(puma, 6, bounded=True, seed=7, tight=True)
    rows = torque_problems(puma, 6, seed=8, tight=True)
    problems = full[:3] + [_free_sides(p) for p in full] + full[3:]
    problems += [_free_sides(p) for p in rows] + rows[:2]
    free = 0
    for p in problems:
        sol = method.solve(p)
        np.testing.assert_allclose(sol.qdd, reference(p), atol=10 * tol, rtol=0)
        _check(p, sol, tol)
        free += int(np.isinf(p.lower[3]))
    assert free == len(full) + len(rows)


@pytest.mark.parametrize("name", QP_METHODS)
def test_multipliers_agree_with_proxqps_duals_where_they_are_unique(puma, name):
    """On problems whose active constraints are independent the multipliers are unique:
    each backend's are proxqp's (through qpsolvers, an independent conversion)."""
    import qpsolvers

    if "proxqp" not in qpsolvers.available_solvers:
        pytest.skip("proxsuite not installed")
    method = _make(name, "native")
    tol = 100 * STATIONARITY.get(name, 1e-8)
    for p in torque_problems(puma, 10, seed=6, tight=True):
        sol = method.solve(p)
        G, h = inequalities(sol.qdd, p.lower, p.upper, (p.rows, p.rows_lower, p.rows_upper))
        ref = qpsolvers.solve_qp(
            p.W, p.c, G, h, p.jacobian, p.rdd, solver="proxqp", eps_abs=1e-12, eps_rel=0
        )
        assert ref is not None
        y, _, _ = _split(p, sol.multiplier_values())
        Gr = np.vstack([-np.eye(6), np.eye(6), -p.rows, p.rows])
        # proxqp's y through its own stationarity, z of the active set from it.
        g = p.W @ ref + p.c
        slack = h - G @ ref
        act = slack < 1e-7
        if np.linalg.matrix_rank(np.vstack([p.jacobian, Gr[act]])) < 3 + act.sum():
            continue  # degenerate: the multipliers are not unique
        M = np.hstack([p.jacobian.T, G[act].T])
        sol_ref = np.linalg.lstsq(M, -g, rcond=None)[0]
        scale = 1.0 + np.abs(sol_ref).max()
        assert np.abs(y - sol_ref[:3]).max() <= tol * scale


@pytest.mark.parametrize("backend", ["proxqp", "piqp"])
@pytest.mark.parametrize("rows", [False, True])
def test_the_duals_a_backend_hands_are_its_solvers_vectors_after_each_solve(puma, backend, rows):
    """proxqp and piqp hand views of their solver's dual vectors, made once per results
    object (`StepSolution.multipliers`' raw): after each of several solves (warm-started,
    updated in place) they hold what a fresh read of the results gives."""
    from torqueopt_cli.methods.qp import DEFAULT_OPTIONS

    native = NATIVE[backend](6, 3, DEFAULT_OPTIONS[backend])
    native.row_options = DEFAULT_OPTIONS[backend]
    problems = step_problems(puma, 6, bounded=True, seed=11, tight=True)
    for p in problems:
        if rows:
            p.rows, p.rows_lower, p.rows_upper = p.inertia, np.full(6, -1e3), np.full(6, 1e3)
        layout, raw = native.solve(p).multipliers
        if backend == "proxqp":
            res = native.qp.results
            fresh = (res.y, res.z)
        else:
            res = native.solver.result
            fresh = (res.y, res.z_bl, res.z_bu, *((res.z_l, res.z_u) if rows else ()))
        assert len(raw) == len(fresh)
        for got, want in zip(raw, fresh, strict=True):
            np.testing.assert_array_equal(got, want)
        assert layout.width == sum(len(piece) for piece in raw)
