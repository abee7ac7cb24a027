"""The qpbenchmark tables of docs/export.md, generated from results (never typed by hand).

    python -m torqueopt_cli.docgen.qpbench EXPORT_DIR QPBENCHMARK_CSV RESULTS... \\
        [--into docs/export.md]

EXPORT_DIR is a `torqueopt export-qps` folder, QPBENCHMARK_CSV what ``qpbenchmark
EXPORT_DIR/torqueopt_steps.py run`` wrote for it, RESULTS torqueopt results of the same
tasks (``results/paper``: a folder of results folders stands for each). Printed: qpbenchmark's
success rates and shifted-geometric-mean times per solver and settings, computed by
qpbenchmark's own `Results` with the test set's tolerances (as its report does), and,
per backend, its median time on the independent problems beside torqueopt's closed-loop
figures (runs completed, median per-step solve time); each part says the machine it was
measured on. ``--into`` replaces the text between the ``<!-- qpbench-table -->``
markers of that file.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import re
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd

from torqueopt_cli.exceptions import TorqueoptError
from torqueopt_cli.runner.export_qps import TEST_SET_MODULE
from torqueopt_cli.store.folder import expand_results
from torqueopt_cli.store.provenance import current, of_metadata, report_lines
from torqueopt_cli.store.readers import read_summary

MARKER = "<!-- qpbench-table -->"
SETTINGS = ("default", "low_accuracy", "mid_accuracy", "high_accuracy")


def _markdown(frame: pd.DataFrame, digits: str = ".1f") -> str:
    head = "| " + " | ".join(map(str, frame.columns)) + " |"
    rule = "| " + " | ".join(["---"] + ["---:"] * (len(frame.columns) - 1)) + " |"
    rows = []
    for row in frame.itertuples(index=False):
        cells = [v if isinstance(v, str) else "—" if v != v else format(v, digits) for v in row]
        rows.append("| " + " | ".join(map(str, cells)) + " |")
    return "\n".join([head, rule, *rows])


def qpbenchmark_frames(export: Path, csv: Path):
    """qpbenchmark's success-rate and time tables of an exported set, as its report makes them.

    Returns:
        (success rate [%], runtime shifted geometric mean relative to the best), both
        solver × settings, and the raw results frame.
    """
    try:
        from qpbenchmark.results import Results
    except ImportError:
        missing = "qpbenchmark is not installed: pip install 'torqueopt[bench]'"
        raise TorqueoptError("", missing) from None
    test_set = load_exported_test_set(Path(export))
    results = Results(str(csv), test_set)
    tol = test_set.tolerances
    success = results.build_success_rate_df(
        {k: t.primal for k, t in tol.items()}, {k: t.dual for k, t in tol.items()},
        {k: t.gap for k, t in tol.items()},
    )  # fmt: skip
    runtime = results.build_shgeom_df("runtime", 10.0, {k: t.runtime for k, t in tol.items()})
    order = [s for s in SETTINGS if s in success.columns]
    return success[order], runtime[order], results.df


def torqueopt_frame(paths: list[Path]) -> tuple[pd.DataFrame, list[str]]:
    """Per QP backend in torqueopt's results: runs completed and the median over its ok
    runs of the per-step median solve time [µs]; and the machine lines of the inputs."""
    frames, machines = [], []
    for path in expand_results(paths):
        frame, meta = read_summary(path)
        frames.append(frame)
        machines.append((str(path), of_metadata(meta, frame)))
    frame = pd.concat(frames, ignore_index=True)
    frame = frame[frame["method"].str.startswith("qp:")]
    rows = []
    for method, runs in frame.groupby("method", sort=True):
        ok = runs[runs["status"] == "ok"]
        rows.append({"solver": method.removeprefix("qp:"), "runs ok": f"{len(ok)}/{len(runs)}",
                     "closed loop [µs]": float(np.median(ok["solve_time_median_us"]))
                     if len(ok) else float("nan")})  # fmt: skip
    return pd.DataFrame(rows), report_lines(machines)


def load_exported_test_set(export: Path):
    """The qpbenchmark `TestSet` of an export, loaded from its own module file.

    qpbenchmark's ``load_test_set`` imports the module by its name from a folder it appends
    to ``sys.path``: in one process, a second export's set would come back as the first
    one's (its module cached, its folder first on the path). Loading the file under a name
    of its own gives each export its own problems.
    """
    path = (Path(export) / TEST_SET_MODULE).resolve()
    name = f"_torqueopt_test_set_{hashlib.sha256(str(path).encode()).hexdigest()[:16]}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    class_name = path.stem.title().replace("_", "")  # qpbenchmark's rule for the class
    return getattr(module, class_name)()


def tables(export: Path, csv: Path, paths: list[Path]) -> str:
    """The docs block: qpbenchmark's tables, then the side-by-side one."""
    success, runtime, raw = qpbenchmark_frames(export, csv)
    meta = json.loads((Path(export) / "metadata.json").read_text(encoding="utf-8"))
    info = meta.get("export", {})
    problems = raw["problem"].nunique()
    ours, machines = torqueopt_frame(paths)
    default = raw[(raw["settings"] == "default") & raw["found"]]
    median = (default.groupby("solver")["runtime"].median() * 1e6).rename("independent [µs]")
    side = ours.merge(median, left_on="solver", right_index=True, how="outer")
    side["success [%]"] = side["solver"].map(success["default"]) if "default" in success else np.nan
    side = side[["solver", "success [%]", "independent [µs]", "runs ok", "closed loop [µs]"]]
    side["runs ok"] = side["runs ok"].fillna("—")
    cols = {s: s.replace("_accuracy", "") for s in success.columns}
    out = [
        f"*qpbenchmark {_version()} on {problems} step QPs (steps 0, K, 2K, … of each task, "
        f"K = {info.get('every', '?')}; the states along {info.get('method', '?')}'s closed loop): "
        "success rate [%] per settings "
        "(found, and primal residual, dual residual and duality gap within the settings' "
        "tolerance).*",
        "",
        _markdown(success.rename(columns=cols).rename_axis("solver").reset_index()),
        "",
        "*qpbenchmark: time, shifted geometric mean (shift 10 s, a failure counted as the "
        "time limit) relative to the best solver of each settings.*",
        "",
        _markdown(runtime.rename(columns=cols).rename_axis("solver").reset_index(), ".2f"),
        "",
        f"qpbenchmark measured on {qpbenchmark_machine(csv, success.columns)}.",
        "",
        "*Default settings, per backend: qpbenchmark's success rate and median time per "
        "independent problem (through qpsolvers, cold) beside torqueopt's closed loop on "
        "the same tasks (runs completed; median over them of the median per-step solve "
        "time, assembly included, native API, warm-started or updated in place).*",
        "",
        _markdown(side),
        "",
        *[f"torqueopt measured on {m}." for m in machines],
    ]
    return "\n".join(out) + "\n"


def qpbenchmark_machine(csv: Path, profiles) -> str:
    """The machine and solver versions of the qpbenchmark run that wrote `csv`, from the
    report qpbenchmark writes beside it (``*.md`` whose "Results checksum" is the CSV's
    SHA-256: its CPU line and its "## Solvers" table; the CSV records neither); when there
    is no such report, this machine's, said to be so."""
    csv = Path(csv)
    digest = hashlib.sha256(csv.read_bytes()).hexdigest() if csv.is_file() else None
    for report in sorted(csv.parent.glob("*.md")):
        text = report.read_text(encoding="utf-8", errors="replace")
        if digest is None or digest not in text or "## Solvers" not in text:
            continue  # another run's report, or not qpbenchmark's
        section = text.split("## Solvers", 1)[1].split("\n## ", 1)[0]
        row = r"^\|\s*([A-Za-z0-9_]+)\s*\|\s*([^|\s]+)\s*\|\s*$"
        solvers = {k: v for k, v in re.findall(row, section, re.M) if k != "solver"}
        solvers = {k: v for k, v in solvers.items() if not set(v) <= set(":-")}
        cpu = re.search(r"^\|\s*CPU\s*\|\s*\[?([^\]|]+?)\]?(\(#[^)]*\))?\s*\|", text, re.M)
        via = re.search(r"via \[qpsolvers\]\([^)]*\) v(\S+?)\.?$", text, re.M)
        names = ([f"qpsolvers {via.group(1)}"] if via else []) + [
            f"{name} {version}" for name, version in solvers.items()
        ]
        return (f"CPU: {cpu.group(1).strip() if cpu else 'not in the report'}; solvers: "
                f"{', '.join(names) or 'not in the report'} (qpbenchmark's report "
                f"{report.name}); settings: {', '.join(profiles)}")  # fmt: skip
    return f"{current(profiles).line()} (this machine: no report of this run beside {csv})"


def _version() -> str:
    return metadata.version("qpbenchmark")


def replace_block(page: Path, block: str) -> None:
    """Put `block` between the two `MARKER` lines of `page`."""
    text = page.read_text(encoding="utf-8")
    pattern = re.compile(f"{re.escape(MARKER)}\n.*?{re.escape(MARKER)}\n", re.S)
    if not pattern.search(text):
        raise SystemExit(f"{page}: no pair of {MARKER} lines")
    page.write_text(pattern.sub(lambda _: f"{MARKER}\n{block}{MARKER}\n", text), "utf-8")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("export", type=Path, help="a torqueopt export-qps folder")
    parser.add_argument("csv", type=Path, help="qpbenchmark's results CSV for it")
    parser.add_argument("results", type=Path, nargs="+", help="torqueopt results of the tasks")
    parser.add_argument("--into", type=Path, help="replace the block in this file")
    args = parser.parse_args(argv)
    try:
        block = tables(args.export, args.csv, args.results)
    except TorqueoptError as exc:
        raise SystemExit(f"error: {exc}") from None
    if args.into:
        replace_block(args.into, block)
    else:
        print(block, end="")


if __name__ == "__main__":
    main()
