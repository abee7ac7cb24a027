"""The proxsuite build torqueopt loads (`runtime/proxsuite.py`)."""

from __future__ import annotations

import os

import numpy as np


def _proxqp_answers(objects: int = 40) -> int:
    """Distinct bitwise answers of fresh proxsuite solver objects to one box-constrained QP
    of the paper's size (6 joints, 3 task rows), other allocations in between."""
    from proxsuite import proxqp

    rng = np.random.default_rng(0)
    n, m = 6, 3
    M = rng.standard_normal((n, n))
    H, g = M @ M.T + n * np.eye(n), rng.standard_normal(n)
    A, b = rng.standard_normal((m, n)), rng.standard_normal(m)
    answers, held = set(), []
    for _ in range(objects):
        held.append([np.empty(int(k)) for k in rng.integers(1, 300, size=7)])
        qp = proxqp.dense.QP(n, m, 0, True)
        qp.settings.eps_abs = 1e-9
        qp.init(H, g, A, b, None, None, None, -0.3 * np.ones(n), 0.3 * np.ones(n))
        qp.solve()
        answers.add(qp.results.x.tobytes())
        held.append(qp)
    return len(answers)


def test_proxqp_gives_one_answer_to_one_problem_whatever_its_memory():
    # proxsuite's AVX2 build rounds with the alignment of its work arrays: this QP solved by
    # 40 fresh solver objects gave 2 bitwise-different answers (11th digit), so reruns and
    # -j 1 / -j 2 differed. torqueopt loads its portable build (torqueopt_cli.runtime.proxsuite).
    from torqueopt_cli.runtime.proxsuite import proxsuite_build

    assert proxsuite_build() == "portable"
    assert _proxqp_answers() == 1


def test_proxsuites_own_build_is_kept_when_asked_or_imported_first(tmp_path):
    import subprocess
    import sys

    code = ("import {first}; import torqueopt_cli; "
            "from torqueopt_cli.runtime.proxsuite import proxsuite_build; "
            "print(proxsuite_build())")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "TORQUEOPT_PROXSUITE_SIMD"}

    def build(first, **extra):
        args = [sys.executable, "-c", code.format(first=first)]
        out = subprocess.run(
            args, cwd=tmp_path, env={**env, **extra}, capture_output=True, text=True, check=True
        )
        return out.stdout.strip()

    assert build("os") == "portable"
    own = build("proxsuite")  # imported before torqueopt: its own choice stands
    assert build("os", TORQUEOPT_PROXSUITE_SIMD="1") == own
    assert own in ("portable", "avx2", "avx512")
    # ... and the processes it starts follow it (they import torqueopt first).
    follow = ("import os, proxsuite, torqueopt_cli; "
              "print(os.environ.get('TORQUEOPT_PROXSUITE_SIMD'))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", follow], cwd=tmp_path, env=env,
                         capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    assert out == ("None" if own == "portable" else "1")
