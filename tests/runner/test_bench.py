"""`torqueopt bench`'s figures beyond the medians (`runner.bench`): the full step's tail and
deadline misses, and a network's solve time split into its settling work; and the order in
which worker processes take a plan's cases (`runner.execute.submission_order`)."""

from __future__ import annotations

import numpy as np
from conftest import runner

from torqueopt_cli.cli import app
from torqueopt_cli.core.loading import load_config
from torqueopt_cli.runner.bench import settling_split, step_tail
from torqueopt_cli.runner.execute import submission_order
from torqueopt_cli.runner.plan import make_plan


def test_step_tail_by_hand():
    steps = np.array([10.0] * 997 + [900.0, 1001.0, 2500.0])  # µs
    tail = step_tail(steps * 1e3, 1e-3)
    assert tail["step_max_us"] == 2500.0
    assert tail["deadline_misses"] == 2  # 1001 and 2500 µs exceed 1 ms; 900 µs does not
    assert tail["deadline_s"] == 1e-3
    assert tail["step_p99_us"] == np.percentile(steps, 99)
    assert 900.0 < tail["step_p999_us"] <= 2500.0
    assert step_tail(steps * 1e3, 5e-4)["deadline_misses"] == 3


def test_settling_split_by_hand():
    solve = np.array([10.0, 10.0, 12.0, 200.0, 300.0])
    pieces = np.array([1, 0, 1, 3, 7])
    split = settling_split(solve, pieces)
    assert split["settling_steps"] == 2 and split["max_pieces"] == 7
    assert split["settling_share"] == 500.0 / 532.0
    assert split["settled_median_us"] == 10.0 and split["settling_median_us"] == 250.0
    calm = settling_split(solve[:3], pieces[:3])
    assert calm["settling_steps"] == 0 and calm["settling_share"] == 0.0
    assert np.isnan(calm["settling_median_us"])


def test_bench_prints_the_tail_and_the_networks_settling(tmp_path):
    out = tmp_path / "b.json"
    result = runner.invoke(app, ["bench", "--smoke", "--steps", "80", "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert "the full step's tail in µs; deadline misses: full steps over 1 ms" in result.stdout
    assert "dual_network: " in result.stdout and "linear piece" in result.stdout
    import json

    rows = {r["method"]: r for r in json.loads(out.read_text())}
    for row in rows.values():
        assert row["step_median_us"] <= row["step_p99_us"] <= row["step_p999_us"]
        assert row["step_p999_us"] <= row["step_max_us"]
    assert "settling_steps" in rows["dual_network"] and "settling_steps" not in rows["qp:daqp"]


def test_workers_take_the_costliest_compiles_first():
    plan = make_plan(load_config("configs/paper/line_limits.toml"))
    order = [plan.cases[i][1].label for i in submission_order(plan)]
    assert order[:3] == ["lvi_pdnn", "dual_network", "simplified_dual_network"]
    assert sorted(submission_order(plan)) == list(range(len(plan.cases)))
    # Ties (the QP backends compile nothing of their own) keep the plan's order.
    qp = [label for label in order if label.startswith("qp:")]
    assert qp == [spec.label for spec in plan.methods if spec.label.startswith("qp:")]
