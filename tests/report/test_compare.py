"""`torqueopt compare` (`report/`: compare, gather, selection, metrics, numbers, status,
aggregates, ranking, tables, markdown, latex, tidy) on results written by a real (tiny) run."""

from __future__ import annotations

import io
import json
import math
import re
import shutil
import subprocess
import textwrap

import numpy as np
import pandas as pd
import pytest
from conftest import invoke, one_error_line, runner

from torqueopt_cli.cli import app
from torqueopt_cli.exceptions import COMPLETED
from torqueopt_cli.figures.scatter import scatter_figure
from torqueopt_cli.report.aggregates import shifted_geometric_mean
from torqueopt_cli.report.latex import latex_escape
from torqueopt_cli.report.markdown import markdown_escape
from torqueopt_cli.report.metrics import METRICS, display_unit
from torqueopt_cli.report.numbers import format_number
from torqueopt_cli.report.tidy import AGGREGATE_SCENARIO
from torqueopt_cli.store.schema import SUMMARY_COLUMNS, TEXT_COLUMNS

# Three scenarios × four methods, 20 steps each (≈ 2 s). In `tight`, joint-limit bounds
# μ = 1e6, η = 0.01 make the QP infeasible at the third step for both QP backends, while
# the methods that ignore bounds go on: a real failure, not an edited row.
CONFIG = """
name = "tiny"
[robot]
name = "puma560"
[simulation]
dt = 1e-2
duration = 0.2
[[scenarios]]
name = "line"
trajectory = { kind = "line", length = 0.30, duration = 10.0 }
[[scenarios]]
name = "circle"
trajectory = { kind = "circle", radius = 0.10, duration = 10.0 }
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
METHODS = ["pseudoinverse", "null_space", "qp:proxqp", "qp:daqp"]
SCENARIOS = ["line", "circle", "tight"]
NUMERIC = [c for c in SUMMARY_COLUMNS if c not in TEXT_COLUMNS]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("compare")
    cfg = root / "tiny.toml"
    cfg.write_text(CONFIG, encoding="utf-8")
    out = root / "results"
    res = runner.invoke(app, ["run", str(cfg), "--out", str(out), "--force", "--quiet"])
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def summary(results):
    return pd.read_csv(results / "summary.csv")


def compare(*args):
    return runner.invoke(app, ["compare", *map(str, args)])


def run_of(summary, scenario, method):
    return summary[(summary.scenario == scenario) & (summary.method == method)].iloc[0]


def status_of(row) -> str:
    return f"{row.status} @ {row.failure_time_s:.4g} s"


def md_tables(text: str) -> list[list[list[str]]]:
    """Markdown tables of `text`: lists of rows of stripped cells (separator row dropped)."""
    tables, current = [], []
    for line in text.splitlines():
        if line.startswith("|"):
            current.append(line)
        elif current:
            tables.append(current)
            current = []
    if current:
        tables.append(current)
    parsed = []
    for lines in tables:
        rows = [[c.strip() for c in re.split(r"(?<!\\)\|", ln)[1:-1]] for ln in lines]
        parsed.append([rows[0], *rows[2:]])
    return parsed


def cell_number(text: str) -> float:
    """A Markdown cell's number: strips bold, reads ×10⁻ⁿ."""
    text = text.strip("*")
    sup = str.maketrans("⁻⁰¹²³⁴⁵⁶⁷⁸⁹", "-0123456789")
    if "×10" in text:
        mantissa, exponent = text.split("×10")
        return float(mantissa) * 10.0 ** int(exponent.translate(sup))
    return float(text)


def sgm(values, shift):
    return math.exp(sum(math.log(v + shift) for v in values) / len(values)) - shift


def hand_aggregates(summary):
    """Aggregates computed here from the summary, independently of `report`."""
    out = {}
    for method in METHODS:
        rows = summary[summary.method == method]
        times, errors = [], []
        for r in rows.itertuples():
            if r.status == "ok":
                times.append(r.solve_time_median_us)
                errors.append(r.max_position_error_m)
            else:  # documented penalties: the control period, 1 m
                times.append(max(r.solve_time_median_us, r.dt_s * 1e6))
                errors.append(max(r.max_position_error_m, 1.0))
        out[method] = {
            "success_rate": float((rows.status == "ok").mean()),
            "time": sgm(times, 10.0),
            "error": sgm(errors, 1e-6),
        }
    best_t = min(v["time"] for v in out.values())
    best_e = min(v["error"] for v in out.values())
    for v in out.values():
        v["time_rel"] = v["time"] / best_t
        v["error_rel"] = v["error"] / best_e
    return out


# --------------------------------------------------------------------------- the run itself


def test_fixture_has_a_real_failure(summary):
    assert list(dict.fromkeys(summary.scenario)) == SCENARIOS
    assert list(dict.fromkeys(summary.method)) == METHODS
    failed = summary[~summary.status.isin(COMPLETED)]
    assert set(failed.scenario) == {"tight"}
    assert set(failed.method) == {"qp:proxqp", "qp:daqp"}
    assert set(failed.status) == {"infeasible"}
    # null_space ignores the limits by design: on `tight` it ran through beyond one
    # (`violated`, not a success), as its own columns say.
    (broken,) = summary[summary.status == "violated"].itertuples()
    assert (broken.scenario, broken.method) == ("tight", "null_space")
    assert broken.violated_limits == "position" and broken.limit_violation_rad > 1e-6
    assert broken.message.startswith("position limit: ")


# --------------------------------------------------------------------------- Markdown


def test_markdown_default_layout(results, summary):
    res = compare(results)
    assert res.exit_code == 0, res.output
    assert res.stderr == ""
    tables = md_tables(res.stdout)
    assert len(tables) == 2  # main table, aggregates (3 scenarios)
    for lines in re.findall(r"(?:^\|.*\n)+", res.stdout, flags=re.M):
        counts = {len(re.findall(r"(?<!\\)\|", ln)) for ln in lines.splitlines()}
        assert len(counts) == 1, lines  # well-formed: same number of | on every row
    main = tables[0]
    assert main[0] == ["max pos. err. [mm]", *METHODS]  # unit in the header
    assert [r[0] for r in main[1:]] == SCENARIOS
    for row in main[1:]:
        for method, cell in zip(METHODS, row[1:], strict=True):
            run = run_of(summary, row[0], method)
            if run.status not in COMPLETED:
                assert cell == status_of(run)
                continue
            if run.status != "ok":  # ran through, not a success: its figure, its status
                number, word = cell.rsplit(" ", 1)
                assert word == f"({run.status})" and not cell.startswith("**")
                assert cell_number(number) == pytest.approx(run.max_position_error_m * 1e3,
                                                            rel=5e-3)  # fmt: skip
                continue
            # mm, 3 significant figures, never a raw float
            assert not re.search(r"\d\.\d{5,}[1-9]", cell)
            value = run.max_position_error_m * 1e3
            assert cell_number(cell) == pytest.approx(value, rel=5e-3)
    # best per row (lower is better) in bold, failed cells never bold
    line = main[1]
    values = {m: run_of(summary, "line", m).max_position_error_m for m in METHODS}
    best = min(values.values())
    for method, cell in zip(METHODS, line[1:], strict=True):
        is_best = float(f"{values[method]:.2e}") == float(f"{best:.2e}")
        assert cell.startswith("**") == is_best, (method, cell)


def test_failed_runs_show_status_not_numbers(results, summary):
    tight = {m: run_of(summary, "tight", m) for m in METHODS}
    res = compare(results, "--by", "method", "--scenario", "tight")
    assert res.exit_code == 0, res.output
    (table,) = md_tables(res.stdout)  # one scenario: no aggregates
    assert table[0][1] == "max pos. err. [mm]"
    assert table[0][-1] == "solve time (median) [µs]"
    rows = {r[0]: r[1:] for r in table[1:]}
    assert set(rows) == set(METHODS)
    for method in ("qp:proxqp", "qp:daqp"):
        assert rows[method][0] == status_of(tight[method]) == "infeasible @ 0.02 s"
        assert all(c == "—" for c in rows[method][1:])
    for method in ("pseudoinverse", "null_space"):
        assert all(re.search(r"\d", c) for c in rows[method])
    # LaTeX: the status spans the row, and the row holds no number in math mode
    res = compare(results, "--by", "method", "--scenario", "tight", "--format", "latex")
    assert res.exit_code == 0, res.output
    row = next(ln for ln in res.stdout.splitlines() if ln.strip().startswith("qp:daqp"))
    assert "\\multicolumn{6}{c}{infeasible @ 0.02 s}" in row
    assert "$" not in row


def test_compare_says_why_each_run_failed(results, summary):
    """A note under the table names each failed run, its status and the message of its row
    (the backend's own status: daqp's exit flag, proxqp's status), in both layouts; the
    runs that did not fail are not named in it, and a table of ok runs has no such note."""
    failed = summary[~summary.status.isin(COMPLETED)]
    for args in ([], ["--by", "method", "--scenario", "tight"]):
        res = compare(results, *args)
        assert res.exit_code == 0, res.output
        (note,) = [ln for ln in res.stdout.splitlines() if "Failed runs: " in ln]
        for run in failed.itertuples():
            assert isinstance(run.message, str) and run.message.startswith(run.method[3:])
            said = f"{run.scenario} × {run.method}, {status_of(run)}: {run.message}"
            assert markdown_unescape(said) in markdown_unescape(note), (said, note)
        assert "pseudoinverse" not in note.split("Failed runs: ")[1]
    res = compare(results, "--scenario", "line,circle")
    assert res.exit_code == 0 and "Failed runs" not in res.stdout


def markdown_unescape(text):
    return re.sub(r"\\(.)", r"\1", text)


def test_higher_is_better_for_margin(results, summary):
    res = compare(results, "--by", "method", "-s", "tight", "-m", "min_limit_margin_rad")
    assert res.exit_code == 0, res.output
    (table,) = md_tables(res.stdout)
    rows = {r[0]: r[1] for r in table[1:]}
    margins = {m: run_of(summary, "tight", m).min_limit_margin_rad for m in METHODS[:2]}
    best = max(margins, key=margins.get)
    assert rows[best].startswith("**")
    assert not rows[min(margins, key=margins.get)].startswith("**")


# --------------------------------------------------------------------------- CSV


def test_csv_round_trips_full_precision(results, summary, tmp_path):
    target = tmp_path / "sub" / "tidy.csv"
    res = compare(results, "--format", "csv", "--output", target)
    assert res.exit_code == 0, res.output
    assert res.stdout == ""
    assert [p.name for p in target.parent.iterdir()] == ["tidy.csv"]  # no temporary left
    tidy = pd.read_csv(target)
    assert list(tidy.columns) == ["scenario", "method", "metric", "value", "unit", "status"]
    runs = tidy[tidy.scenario != AGGREGATE_SCENARIO]
    assert len(runs) == len(summary) * len(NUMERIC)
    for r in summary.itertuples():
        mine = runs[(runs.scenario == r.scenario) & (runs.method == r.method)]
        assert set(mine.status) == {r.status}
        for metric in NUMERIC:
            got = mine[mine.metric == metric]
            assert len(got) == 1
            expected = getattr(r, metric)
            value = got.value.iloc[0]
            assert (math.isnan(value) and math.isnan(expected)) or value == expected, metric
            assert (got.unit.fillna("").iloc[0]) == SUMMARY_COLUMNS[metric][0]


def test_aggregates_match_hand_computation(results, summary):
    hand = hand_aggregates(summary)
    res = compare(results, "--format", "csv", "--metrics", "max_position_error_m")
    assert res.exit_code == 0, res.output
    tidy = pd.read_csv(io.StringIO(res.stdout))
    agg = tidy[tidy.scenario == "*"]
    assert set(agg.status) == {"aggregate"}

    def get(method, metric):
        return agg[(agg.method == method) & (agg.metric == metric)].value.iloc[0]

    for method, v in hand.items():
        assert get(method, "success_rate") == pytest.approx(v["success_rate"], rel=1e-12)
        assert get(method, "sgm_solve_time_median_us") == pytest.approx(v["time"], rel=1e-12)
        assert get(method, "sgm_solve_time_median_us_rel") == pytest.approx(v["time_rel"])
        assert get(method, "sgm_max_position_error_m") == pytest.approx(v["error"], rel=1e-12)
        assert get(method, "sgm_max_position_error_m_rel") == pytest.approx(v["error_rel"])
    assert min(v["time_rel"] for v in hand.values()) == 1.0
    # the Markdown aggregate table shows the same, rounded, with its note
    res = compare(results)
    main, aggregate = md_tables(res.stdout)
    assert aggregate[0][:2] == ["method", "loop"]
    loops = {m: ", ".join(sorted(set(summary[summary["method"] == m]["loop"]))) for m in hand}
    for row in aggregate[1:]:
        v = hand[row[0]]
        ok = int(round(v["success_rate"] * 3))
        assert row[1] == loops[row[0]]  # the loop that measured its solve times
        assert row[2] == f"{ok}/3"
        assert cell_number(row[3]) == pytest.approx(100 * v["success_rate"], rel=5e-3)
        assert cell_number(row[4]) == pytest.approx(v["time_rel"], rel=5e-3)
        assert cell_number(row[5]) == pytest.approx(v["error_rel"], rel=5e-3)
    assert "s = 10 µs" in res.stdout and "s = 1 µm" in res.stdout
    assert "control period" in res.stdout and "1 m for position error" in res.stdout


def test_aggregates_count_violations_apart_and_leave_out_the_closed_forms_residuals(
    results, summary
):
    """The violated runs: counted per method beside its successes, with the worst excursion
    and the longest time beyond a limit (from its rows); the optimality residuals averaged
    only for the methods that solve the step QP (n/a for the closed forms, said once)."""
    res = compare(results)
    _, aggregate = md_tables(res.stdout)
    header = aggregate[0]
    rows = {r[0]: dict(zip(header, r, strict=True)) for r in aggregate[1:]}
    broken = run_of(summary, "tight", "null_space")
    ns = rows["null_space"]
    assert ns["violated"] == "1" and ns["runs ok"] == "2/3"
    assert cell_number(ns["worst pos. violation [rad]"]) == pytest.approx(
        broken.limit_violation_rad, rel=5e-3
    )
    assert cell_number(ns["longest violation [s]"]) == pytest.approx(
        broken.violation_duration_s, rel=5e-3
    )
    residual_columns = [h for h in header if h.startswith("max ") and "res." in h or "gap" in h]
    assert len(residual_columns) == 3
    for method in ("pseudoinverse", "null_space"):  # closed forms: n/a, though measured
        assert all(rows[method][h] == "—" for h in residual_columns)
        assert summary[summary.method == method].max_duality_gap.notna().all()
    for method in ("qp:proxqp", "qp:daqp"):
        assert rows[method]["violated"] == "0"
        assert all(rows[method][h] != "—" for h in residual_columns)
    assert res.stdout.count("Residuals n/a: pseudoinverse, null_space") == 1


# --------------------------------------------------------------------------- baseline


def test_baseline_columns(results, summary):
    res = compare(
        results, "-f", "csv", "--baseline", "pseudoinverse",
        "-m", "max_position_error_m,solve_time_median_us", "-m", "torque_cost",
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    tidy = pd.read_csv(io.StringIO(res.stdout))
    for r in summary.itertuples():
        base = run_of(summary, r.scenario, "pseudoinverse")
        mine = tidy[(tidy.scenario == r.scenario) & (tidy.method == r.method)]
        ratio = mine[mine.metric == "max_position_error_m / pseudoinverse"].value.iloc[0]
        time = mine[mine.metric == "solve_time_median_us / pseudoinverse"].value.iloc[0]
        diff = mine[mine.metric == "torque_cost - pseudoinverse"].value.iloc[0]
        if r.status not in COMPLETED or base.status not in COMPLETED:
            assert math.isnan(ratio) and math.isnan(diff)
            continue
        assert ratio == r.max_position_error_m / base.max_position_error_m
        assert time == r.solve_time_median_us / base.solve_time_median_us
        assert diff == r.torque_cost - base.torque_cost
    # Markdown, by method: ratio and difference columns, values as computed by hand
    res = compare(
        results, "--by", "method", "-s", "line", "--baseline", "pseudoinverse",
        "-m", "max_position_error_m", "-m", "torque_cost",
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    (table,) = md_tables(res.stdout)
    assert table[0] == [
        "method",
        "max pos. err. [mm]",
        "torque cost [J·s]",
        "max pos. err. ÷ pseudoinverse",
        "torque cost − pseudoinverse [J·s]",
    ]
    base = run_of(summary, "line", "pseudoinverse")
    for row in table[1:]:
        run = run_of(summary, "line", row[0])
        ratio = run.max_position_error_m / base.max_position_error_m
        assert cell_number(row[3]) == pytest.approx(ratio, rel=5e-3)
        diff = run.torque_cost - base.torque_cost
        if abs(diff) < 0.05:  # below the last digit shown for ~32.5 J·s: shown as 0
            assert row[4] == "0"
        else:
            assert cell_number(row[4]) == pytest.approx(diff, rel=5e-3)
    # by scenario: one ratio column per other method, — where a run failed
    res = compare(results, "--baseline", "null_space")
    main = md_tables(res.stdout)[0]
    assert main[0][5:] == [f"{m} ÷ null_space" for m in ("pseudoinverse", "qp:proxqp", "qp:daqp")]
    tight = next(r for r in main if r[0] == "tight")
    assert tight[6:] == ["—", "—"]
    ratio = (
        run_of(summary, "tight", "pseudoinverse").max_position_error_m
        / run_of(summary, "tight", "null_space").max_position_error_m
    )
    assert cell_number(tight[5]) == pytest.approx(ratio, rel=5e-3)


# --------------------------------------------------------------------------- LaTeX


def test_latex(results, tmp_path):
    caption = r"Errors_1 at 50% & #2 {x} ~ ^ \ $"
    res = compare(
        results, "-f", "latex", "--baseline", "pseudoinverse", "--caption", caption,
        "--label", "tab:errors",
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    tex = res.stdout
    for token in (r"\begin{tabular}", r"\end{tabular}", r"\toprule", r"\midrule", r"\bottomrule"):
        assert token in tex
    assert tex.count(r"\begin{tabular}{") == tex.count(r"\end{tabular}") - tex.count(
        r"\begin{tabular}[b]"
    )
    assert r"\label{tab:errors}" in tex
    assert (
        r"\caption{Errors\_1 at 50\% \& \#2 \{x\} \textasciitilde{} \textasciicircum{} "
        r"\textbackslash{} \$}" in tex
    )
    assert r"null\_space" in tex and r"\mathbf{" in tex
    # every symbol through a macro, the messages' too (the violated null_space's "θ±", the
    # infeasible steps' "θ̈"): pdflatex stops at the first raw non-ASCII character
    assert tex.isascii(), sorted({c for c in tex if not c.isascii()})
    assert r"$\theta$$\pm$" in tex
    body = re.sub(r"\$[^$]*\$", "", tex.replace(r"\$", ""))  # outside math mode
    assert not re.search(r"(?<!\\)_", body.replace(r"\label{tab:errors}", ""))
    assert not re.search(r"(?<!\\)[%&#]", "\n".join(
        ln for ln in body.splitlines() if not ln.startswith("%")
    ).replace("&", ""))  # fmt: skip
    for line in tex.splitlines():  # every body row has as many cells as its tabular's columns
        if line.rstrip().endswith(r"\\") and "&" in line and "tabular}[b]" not in line:
            cells = re.split(r"(?<!\\)&", line)
            spans = sum(int(m) - 1 for m in re.findall(r"\\multicolumn\{(\d+)\}", line))
            assert len(cells) + spans in (8, 15), line  # main (1 + 4 + 3), aggregates (15)
    if shutil.which("pdflatex") is None:
        pytest.skip("pdflatex not installed: structure checked, not compiled")
    (tmp_path / "table.tex").write_text(tex, encoding="utf-8")
    (tmp_path / "doc.tex").write_text(
        textwrap.dedent(r"""
        \documentclass{article}
        \usepackage[T1]{fontenc}
        \usepackage{booktabs}
        \begin{document}
        \input{table.tex}
        \end{document}
        """),
        encoding="utf-8",
    )
    done = subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "doc.tex"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stdout[-3000:]
    assert (tmp_path / "doc.pdf").is_file()


# --------------------------------------------------------------------------- plot


def test_plot(results, tmp_path):
    target = tmp_path / "scatter.png"
    res = compare(results, "--plot", target, "--output", tmp_path / "t.md")
    assert res.exit_code == 0, res.output
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "t.md").read_text(encoding="utf-8").startswith("*max pos. err.")
    fig = scatter_figure(pd.read_csv(results / "summary.csv"))
    ax = fig.axes[0]
    assert ax.get_xscale() == ax.get_yscale() == "log"
    assert "[µs]" in ax.get_xlabel() and "[mm]" in ax.get_ylabel()
    assert len(ax.collections) == 10  # 12 runs, 2 failed ones left out (listed in the title)
    assert "infeasible" in ax.get_title(loc="left")
    # the violated run (null_space on tight) is drawn hollow, in its method's colour
    faces = [tuple(c.get_facecolors()[0][:3]) for c in ax.collections]
    assert faces.count((1.0, 1.0, 1.0)) == 1 and "hollow" in ax.get_title(loc="left")
    titles = {lg.get_title().get_text() for lg in fig.legends}
    assert titles == {"method", "scenario"}
    res = compare(results, "--plot", tmp_path / "scatter.bmp")
    assert res.exit_code == 2 and "unsupported file type" in res.stderr


# --------------------------------------------------------------------------- errors


def copy_results(results, tmp_path, name="copy"):
    target = tmp_path / name
    shutil.copytree(results, target)
    return target


def test_missing_column(results, tmp_path):
    bad = copy_results(results, tmp_path)
    frame = pd.read_csv(bad / "summary.csv").drop(columns=["torque_cost"])
    frame.to_csv(bad / "summary.csv", index=False)
    one_error_line(compare(bad), "summary.csv", "'torque_cost'")


def test_non_numeric_value(results, tmp_path):
    bad = copy_results(results, tmp_path)
    text = (bad / "summary.csv").read_text(encoding="utf-8").splitlines()
    header = text[0].split(",")
    cells = text[2].split(",")
    cells[header.index("solve_time_median_us")] = "fast"
    text[2] = ",".join(cells)
    (bad / "summary.csv").write_text("\n".join(text) + "\n", encoding="utf-8")
    one_error_line(compare(bad), "summary.csv", "'solve_time_median_us'", "row 2")


def test_missing_directory(tmp_path):
    one_error_line(compare(tmp_path / "nowhere"), "nowhere", "no summary.csv")


def test_wrong_schema_version(results, tmp_path):
    bad = copy_results(results, tmp_path)
    meta = json.loads((bad / "metadata.json").read_text(encoding="utf-8"))
    meta["schema_version"] = 99
    (bad / "metadata.json").write_text(json.dumps(meta), encoding="utf-8")
    one_error_line(compare(bad), "metadata.json", "schema version 99")


def test_same_run_twice(results):
    one_error_line(compare(results, results), "line / pseudoinverse", "also in")


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--metrics", "max_position_err"], ["max_position_err", "did you mean"]),
        (["--metrics", "status"], ["'status' is not a numeric summary column"]),
        (["--baseline", "qp:osqp"], ["--baseline", "qp:osqp"]),
        (["--scenario", "square"], ["--scenario", "square"]),
        (["--by", "method"], ["--by method", "--scenario"]),
        (["-m", "torque_cost", "-m", "peak_torque_Nm"], ["--by scenario shows one metric"]),
        (["-f", "latex", "--label", "tab:{x}"], ["--label"]),
    ],
)
def test_bad_requests(results, args, fragments):
    one_error_line(compare(results, *args), *fragments)


def test_mixed_versions_warn_once(results, tmp_path):
    other = copy_results(results, tmp_path, "other")
    frame = pd.read_csv(other / "summary.csv")
    frame["scenario"] = frame["scenario"] + "_b"  # distinct runs
    frame.to_csv(other / "summary.csv", index=False)
    meta = json.loads((other / "metadata.json").read_text(encoding="utf-8"))
    meta["packages"]["numpy"] = "1.0.0"
    meta["git_commit"] = "0123456789abcdef0123456789abcdef01234567"
    (other / "metadata.json").write_text(json.dumps(meta), encoding="utf-8")
    res = compare(results, other / "summary.csv")
    assert res.exit_code == 0, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("warning: results mix package versions (numpy ")
    assert "1.0.0" in lines[0] and "git commits" in lines[0] and "0123456789ab" in lines[0]
    main = md_tables(res.stdout)[0]
    assert [r[0] for r in main[1:]] == SCENARIOS + [s + "_b" for s in SCENARIOS]
    # same versions: no warning
    res = compare(results)
    assert res.stderr == ""


# --------------------------------------------------------------------------- pure helpers


@pytest.mark.parametrize(
    ("value", "markdown", "latex"),
    [
        (7.8954e-3, "0.00790", "0.00790"),
        (26.5957, "26.6", "26.6"),
        (1080.34, "1080", "1080"),
        (174.477, "174", "174"),
        (9.996, "10.0", "10.0"),
        (-0.0316197, "-0.0316", "-0.0316"),
        (4.9484e-11, "4.95×10⁻¹¹", r"4.95\times 10^{-11}"),
        (123456.0, "1.23×10⁵", r"1.23\times 10^{5}"),
        (0.0, "0", "0"),
        (float("nan"), "—", "---"),
    ],
)
def test_format_number(value, markdown, latex):
    assert format_number(value, "markdown") == markdown
    assert format_number(value, "latex") == latex


def test_units_scaled_once_from_summary_columns():
    assert display_unit("max_position_error_m") == ("mm", 1e3)
    assert display_unit("max_acceleration_error_m_s2") == ("mm/s²", 1e3)
    assert display_unit("solve_time_median_us") == ("µs", 1.0)
    assert display_unit("torque_cost") == ("J·s", 1.0)
    assert {m for m, s in METRICS.items() if s.better == "higher"} == {"min_limit_margin_rad"}
    numeric = set(NUMERIC)
    assert set(METRICS) == numeric


def test_latex_escape():
    assert latex_escape("a_b%c&d#e$f{g}h~i^j\\k") == (
        r"a\_b\%c\&d\#e\$f\{g\}h\textasciitilde{}i\textasciicircum{}j\textbackslash{}k"
    )
    assert latex_escape("µs mm/s²") == r"\textmu{}s mm/s\textsuperscript{2}"
    # OT1 prints | < > as — ¡ ¿; a newline would end a % comment, a blank line a paragraph.
    assert latex_escape("a|b<c>d") == r"a\textbar{}b\textless{}c\textgreater{}d"
    assert latex_escape("a\n\nb\tc\u2028d") == "a  b c d"
    assert markdown_escape("a\nb|c") == r"a b\|c"


def test_shifted_geometric_mean():
    assert shifted_geometric_mean(np.array([5.0, 5.0]), 10.0) == pytest.approx(5.0)
    x = np.array([1.0, 100.0])
    assert shifted_geometric_mean(x, 10.0) == pytest.approx(math.sqrt(11 * 110) - 10)


def test_a_tree_of_results_directories(results, tmp_path):
    """A directory without summary.csv stands for its sub-directories that have one."""
    import shutil

    tree = tmp_path / "tree"
    shutil.copytree(results, tree / "a")
    direct = compare(tree / "a", "--format", "csv")
    via_tree = compare(tree, "--format", "csv")
    assert direct.exit_code == 0 and via_tree.exit_code == 0, via_tree.output
    assert direct.stdout == via_tree.stdout
    empty = tmp_path / "empty"
    empty.mkdir()
    res = compare(empty)
    assert res.exit_code == 2 and len(res.stderr.strip().splitlines()) == 1


def test_compare_notes_inaccurate_runs_apart_from_failed_ones():
    """compare's note under a table: an inaccurate run is not listed among 'Failed runs'
    (it ran the whole task; docs/statuses.md: counted apart from failures)."""
    from torqueopt_cli.report.status import failure_note

    frame = pd.DataFrame(
        [
            {"scenario": "line", "method": "loose", "status": "inaccurate",
             "failure_time_s": float("nan"), "message": "high_accuracy: max dual residual"},
            {"scenario": "line", "method": "qp:daqp", "status": "infeasible",
             "failure_time_s": 3.2, "message": "daqp exit flag -1"},
            {"scenario": "line", "method": "pseudoinverse", "status": "ok",
             "failure_time_s": float("nan"), "message": ""},
        ]
    )  # fmt: skip
    note = failure_note(frame)
    failed, _, inaccurate = note.partition(" Inaccurate runs")
    assert failed == "Failed runs: line × qp:daqp, infeasible @ 3.2 s: daqp exit flag -1."
    assert "loose" in inaccurate and "high_accuracy: max dual residual" in inaccurate
    assert failure_note(frame.iloc[[0]]).startswith("Inaccurate runs")
    assert failure_note(frame.iloc[[2]]) is None


# Two scenarios × four methods, 10 steps each, with time series; in `tight` both QP
# backends turn infeasible (the scatter's "not shown" note has something to list).


def body_rows(tex: str) -> list[str]:
    return [ln.strip() for ln in tex.splitlines()
            if ln.rstrip().endswith(r"\\") and "&" in ln and "tabular}[b]" not in ln]  # fmt: skip


def edited(print_results, tmp_path, values: dict[tuple[str, str], dict[str, float]]):
    copy = tmp_path / "edited"
    shutil.copytree(print_results, copy)
    frame = pd.read_csv(copy / "summary.csv")
    for (scenario, method), cols in values.items():
        row = (frame.scenario == scenario) & (frame.method == method)
        for col, v in cols.items():
            frame.loc[row, col] = v
    frame.to_csv(copy / "summary.csv", index=False, float_format="%.17g")
    return copy


def bold_methods(text: str, metric_col: int) -> set[str]:
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and "**" in ln]
    return {r.split("|")[1].strip() for r in rows if "**" in r.split("|")[metric_col]}


def test_siunitx_columns(print_results):
    res = invoke(
        "compare", print_results, "-f", "latex", "--siunitx", "--by", "method", "-s", "line"
    )
    assert res.exit_code == 0, res.output
    tex = res.stdout
    assert r"\usepackage{booktabs, siunitx}" in tex
    spec = re.search(r"\\begin\{tabular\}\{(.*)\}\n", tex).group(1)
    assert spec.startswith("l") and spec.count("S[table-format=") == 6
    assert tex.count("{") == tex.count("}")
    for row in body_rows(tex)[1:]:
        cells = re.split(r"(?<!\\)&", row.removesuffix(r"\\"))
        for cell in cells[1:]:  # numbers bare (siunitx parses them), text braced
            cell = cell.strip().removeprefix(r"\bfseries ").strip()
            assert re.fullmatch(r"-?\d+(\.\d+)?(e-?\d+)?", cell) or cell.startswith("{"), cell
    assert "$" not in "".join(body_rows(tex))


def test_tabular_only(print_results):
    res = invoke("compare", print_results, "-f", "latex", "--tabular-only")
    assert res.exit_code == 0, res.output
    tex = res.stdout
    assert r"\begin{table}" not in tex and r"\caption" not in tex and r"\label" not in tex
    code = [ln for ln in tex.splitlines() if ln and not ln.startswith("%")]
    assert code[0].startswith(r"\begin{tabular}") and code[-1] == r"\end{tabular}"
    assert tex.count(r"\begin{tabular}{") == 2  # the table and the aggregates
    one_error_line(
        invoke("compare", print_results, "-f", "latex", "--tabular-only", "--caption", "x"),
        "--caption",
        "tabular-only",
    )
    one_error_line(invoke("compare", print_results, "--siunitx"), "--siunitx", "latex")


def test_text_with_newlines_stays_in_its_line_or_is_refused(print_results, tmp_path):
    """A newline ended a % comment of --tabular-only (the rest ran as LaTeX), broke
    Markdown's notes, and a blank line in a caption ended \\caption's paragraph: labels and
    captions with control characters are refused; a run's message (a plug-in's exception
    text) is written on one line."""
    frame = pd.read_csv(print_results / "summary.csv")
    copy = tmp_path / "edited"
    shutil.copytree(print_results, copy)
    frame.loc[0, "status"], frame.loc[0, "message"] = "error", "bad\n\\input{/etc/hostname}"
    frame.to_csv(copy / "summary.csv", index=False, float_format="%.17g")
    for fmt in ("latex", "markdown"):
        args = ["-f", fmt] + (["--tabular-only"] if fmt == "latex" else [])
        res = invoke("compare", copy, *args)
        assert res.exit_code == 0, res.output
        assert "bad" in res.stdout
        assert not any(ln.lstrip().startswith("\\input") for ln in res.stdout.splitlines())
    method = frame.loc[0, "method"]
    one_error_line(invoke("compare", print_results, "--method-label", f"{method}=a\nb"),
                   "--method-label", method, "one line", "'\\n'")  # fmt: skip
    one_error_line(invoke("compare", print_results, "-f", "latex", "--caption", "a\n\nb"),
                   "--caption", "one line", "'\\n'")  # fmt: skip


def test_ties_within_tolerance_and_below_the_floor_are_all_bold(print_results, tmp_path):
    copy = edited(print_results, tmp_path, {
        ("line", "pseudoinverse"): {"max_position_error_m": 1.000e-3,
                                    "max_acceleration_error_m_s2": 3.69e-15},
        ("line", "null_space"): {"max_position_error_m": 1.008e-3,
                                 "max_acceleration_error_m_s2": 4.14e-15},
        ("line", "qp:proxqp"): {"max_position_error_m": 1.2e-3,
                                "max_acceleration_error_m_s2": 2e-6},
        ("line", "qp:daqp"): {"max_position_error_m": 1.3e-3,
                              "max_acceleration_error_m_s2": 3e-6},
    })  # fmt: skip
    args = ["compare", copy, "--by", "method", "-s", "line",
            "-m", "max_position_error_m,max_acceleration_error_m_s2"]  # fmt: skip
    res = invoke(*args)
    assert res.exit_code == 0, res.output
    assert bold_methods(res.stdout, 2) == {"pseudoinverse", "null_space"}  # 0.8 % apart
    assert bold_methods(res.stdout, 3) == {"pseudoinverse", "null_space"}  # noise: equal
    strict = invoke(*args, "--tie-rtol", "0")
    assert bold_methods(strict.stdout, 2) == {"pseudoinverse"}
    assert bold_methods(strict.stdout, 3) == {"pseudoinverse", "null_space"}  # floor holds
    # Ratio of two noise values is 1, not 1.12; to a noise baseline it is not printed.
    base = invoke(*args, "--baseline", "pseudoinverse")
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[2:-1]]
            for r in base.stdout.splitlines() if r.startswith("| ") and "÷" not in r}  # fmt: skip
    assert rows["null_space"][3] == "1.00"
    assert rows["qp:proxqp"][3] == "—"
    one_error_line(invoke(*args, "--tie-rtol", "-1"), "--tie-rtol")


def test_loop_column_is_selectable(print_results):
    res = invoke("compare", print_results, "--by", "method", "-s", "line", "-m", "loop,torque_cost")
    assert res.exit_code == 0, res.output
    header = next(ln for ln in res.stdout.splitlines() if ln.startswith("| method"))
    assert "| loop |" in header
    loops = [ln.split("|")[2].strip() for ln in res.stdout.splitlines()
             if ln.startswith("| ") and ln.split("|")[1].strip() in METHODS]  # fmt: skip
    assert set(loops) <= {"compiled", "hybrid", "python"} and loops
    one_error_line(invoke("compare", print_results, "-f", "csv", "-m", "loop"), "'loop'", "text")


def test_mixing_integrators_and_dt_warns_once(print_results, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(print_results, other)
    frame = pd.read_csv(other / "summary.csv")
    frame["scenario"] = frame["scenario"] + "_b"
    frame["dt_s"] = 5e-3
    frame.to_csv(other / "summary.csv", index=False, float_format="%.17g")
    cfg = (other / "config.toml").read_text(encoding="utf-8")
    (other / "config.toml").write_text(cfg.replace('"euler"', '"rk4"'), encoding="utf-8")
    res = invoke("compare", print_results, other)
    assert res.exit_code == 0, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("warning: results mix ")
    assert "integrators (euler vs rk4)" in lines[0] and "dt (0.01 s vs 0.005 s)" in lines[0]
    assert "robots" not in lines[0]
    assert invoke("compare", print_results).stderr == ""
