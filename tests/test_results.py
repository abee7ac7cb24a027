"""Results files: exact float round trips, atomic writes, the schema check on reading."""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from torqueopt_cli.exceptions import ResultsError
from torqueopt_cli.store import atomic, schema
from torqueopt_cli.store.atomic import atomic_write_text, write_csv
from torqueopt_cli.store.folder import expand_results
from torqueopt_cli.store.readers import read_summary

floats = st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True, width=64)


@settings(max_examples=200, deadline=None)
@given(values=st.lists(st.tuples(floats, floats), min_size=0, max_size=20))
def test_numeric_csv_round_trips_bit_for_bit(tmp_path_factory, values):
    path = tmp_path_factory.mktemp("csv") / "x.csv"
    frame = pd.DataFrame(values, columns=["a", "b"], dtype=float)
    write_csv(path, frame)
    back = pd.read_csv(path)
    assert list(back.columns) == ["a", "b"] and len(back) == len(frame)
    for col in "ab":
        got, want = back[col].to_numpy(dtype=float), frame[col].to_numpy(dtype=float)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        ok = ~np.isnan(want)
        assert (got[ok].view(np.int64) == want[ok].view(np.int64)).all()  # -0.0 and ±inf too


def test_numeric_fast_path_writes_what_pandas_writes(tmp_path):
    rng = np.random.default_rng(3)
    frame = pd.DataFrame({"t": np.arange(5) * 1e-3, "x": rng.normal(size=5),
                          "k": np.arange(5, dtype=np.int64)})  # fmt: skip
    frame.loc[2, "x"] = np.nan
    write_csv(tmp_path / "fast.csv", frame)
    slow = frame.to_csv(index=False, float_format=atomic._repr_float)
    assert (tmp_path / "fast.csv").read_text() == slow


def test_atomic_write_leaves_the_old_file_and_no_temporary_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "summary.csv"
    atomic_write_text(target, "old\n")

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises((OSError, ResultsError)):
        atomic_write_text(target, "new\n")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.csv"]


def test_expand_results_finds_the_experiments_of_a_tree(tmp_path):
    for name in ("b", "a"):
        (tmp_path / "tree" / name).mkdir(parents=True)
        (tmp_path / "tree" / name / "summary.csv").write_text("x\n")
    (tmp_path / "tree" / "notes").mkdir()
    single = tmp_path / "single"
    single.mkdir()
    (single / "summary.csv").write_text("x\n")
    found = expand_results([tmp_path / "tree", single])
    assert found == [tmp_path / "tree" / "a", tmp_path / "tree" / "b", single]


def test_read_summary_refuses_what_is_not_a_summary(tmp_path):
    with pytest.raises(ResultsError, match="no summary.csv"):
        read_summary(tmp_path)
    (tmp_path / "summary.csv").write_text("scenario,method\nline,pseudoinverse\n")
    with pytest.raises(ResultsError, match="missing column"):
        read_summary(tmp_path)
    (tmp_path / "metadata.json").write_text(json.dumps({"schema_version": 999}))
    with pytest.raises(ResultsError, match="schema version"):
        read_summary(tmp_path)


def test_committed_reference_results_read_back():
    for path in expand_results(["results/paper"]):
        frame, meta = read_summary(path)
        assert len(frame) and meta["schema_version"] in schema.READABLE_SCHEMA_VERSIONS
        assert set(frame["status"]) <= {"ok", "infeasible", "singular", "unreachable",
                                        "no_equilibrium", "diverged", "error"}  # fmt: skip
