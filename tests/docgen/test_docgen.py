"""The documentation generators (`docgen/`: schema, criteria, qpbench)."""

from __future__ import annotations

import pandas as pd
from conftest import config

import torqueopt_cli as to
from torqueopt_cli.docgen import criteria as criteria_table


def test_the_criteria_table_groups_agreeing_methods_and_shows_the_summarys_figures(tmp_path):
    raw = config(0.10, {"paper": {}, "rep": {"name": "repetitive", "lambda1": 2.0}},
                 [{"name": "qp:daqp"}, {"name": "qp:quadprog"}, {"name": "pseudoinverse"},
                  {"name": "null_space", "label": "ns", "null_space_damping": 1.0}],
                 dt=2e-2)  # fmt: skip
    to.run(raw, tmp_path / "res")
    text = criteria_table.table([tmp_path / "res"])
    lines = text.splitlines()
    rows = [[c.strip() for c in line.split("|")[1:-1]] for line in lines[2:]]
    by = {(r[1], r[2]): r for r in rows}
    # the active-set backends agree to 4 digits: one row per criterion
    assert ("repetitive (λ₁ = 2, λ₂ = 1 1/s)", "qp:daqp, qp:quadprog") in by
    assert ("paper", "qp:daqp, qp:quadprog") in by
    # the closed forms ignore the criterion: one row each for the task
    assert ("own law (ignored)", "pseudoinverse") in by
    assert ("own law (ignored)", "ns (k_d = 1 1/s)") in by
    summary = pd.read_csv(tmp_path / "res" / "summary.csv").set_index(["scenario", "method"])
    # the table shows each run's verdict: the QPs' ok, a closed form's own (it may run past
    # a limit it ignores: 'violated')
    assert len(rows) == 4 and all(r[3] == "ok" for r in rows if r[2].startswith("qp:"))
    assert by["own law (ignored)", "pseudoinverse"][3] == summary.loc[("paper", "pseudoinverse"),
                                                                       "status"]  # fmt: skip
    row = by["repetitive (λ₁ = 2, λ₂ = 1 1/s)", "qp:daqp, qp:quadprog"]
    heads = [c.strip() for c in lines[0].split("|")[1:-1]]
    drift = float(row[heads.index("joint drift [rad]")])
    assert drift == float(f"{summary.loc[('rep', 'qp:daqp'), 'joint_drift_rad']:.4g}")
    assert row[-1] == "hybrid"


def test_the_qpbenchmark_line_names_the_runs_own_versions(tmp_path):
    """docs/export.md's 'qpbenchmark measured on' line comes from qpbenchmark's report of that
    results file (its checksum), beside it (the CSV records no versions), not from the
    machine that writes the table; another run's report is not taken for it."""
    import hashlib

    from torqueopt_cli.docgen.qpbench import qpbenchmark_machine

    csv = tmp_path / "results.csv"
    csv.write_text("problem,solver\n")
    assert "this machine: no report of this run beside" in qpbenchmark_machine(csv, ["default"])

    def report(checksum, daqp):
        return (
            "| CPU                | [Some CPU 9000](#cpu-info) |\n"
            f"| Results checksum   | ``{checksum}`` |\n\n## Solvers\n\n"
            "| solver   | version   |\n|:---------|:----------|\n"
            f"| daqp     | {daqp}    |\n| highs    | 1.16.0rc1 |\n\nAll solvers were called via "
            "[qpsolvers](https://github.com/qpsolvers/qpsolvers) v4.13.0.\n\n## Results\n"
        )

    (tmp_path / "a_older_run.md").write_text(report("0" * 64, "0.0.1"))
    assert "this machine" in qpbenchmark_machine(csv, ["default"])
    (tmp_path / "set.md").write_text(report(hashlib.sha256(csv.read_bytes()).hexdigest(), "0.1.2"))
    line = qpbenchmark_machine(csv, ["default"])
    assert line.startswith(
        "CPU: Some CPU 9000; solvers: qpsolvers 4.13.0, daqp 0.1.2, highs 1.16.0rc1"
    ), line
