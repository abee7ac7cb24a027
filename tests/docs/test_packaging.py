"""Packaging: the wheel holds one top-level package, no generic import name."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from conftest import _python

ROOT = Path(__file__).resolve().parents[2]


def test_no_generic_top_level_name(tmp_path):
    # From a folder of the user's with a `methods/` of its own, both import unambiguously.
    (tmp_path / "methods").mkdir()
    (tmp_path / "methods" / "__init__.py").write_text("USER = True\n")
    code = (
        "import methods, torqueopt_cli.methods as m; "
        "print(getattr(methods, 'USER', False), 'qp:daqp' in m.METHODS or 'pseudoinverse' in "
        "m.METHODS)"
    )
    done = _python(code, tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True", "True"]
    # Without one, `methods` is not importable: torqueopt installs nothing under that name.
    elsewhere = tmp_path / "empty"
    elsewhere.mkdir()
    done = _python("import importlib.util as u; print(u.find_spec('methods'))", elsewhere)
    assert done.stdout.strip() == "None", done.stdout


def test_wheel_holds_one_top_level_package(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    if done.returncode != 0 and "No matching distribution" in done.stderr:
        pytest.skip("the build backend cannot be fetched here")
    assert done.returncode == 0, done.stderr
    (wheel,) = tmp_path.glob("*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"torqueopt_cli"}
    # Every module of the source tree is in the wheel, under its installed name.
    sources = [p.relative_to(ROOT).as_posix() for p in (ROOT / "torqueopt_cli").rglob("*.py")]
    sources += [f"torqueopt_cli/methods/{p.name}" for p in (ROOT / "methods").glob("*.py")]
    sources += [f"torqueopt_cli/paper_configs/{p.name}" for p in (ROOT / "configs" / "paper")
                .glob("*.toml")]  # fmt: skip
    missing = sorted(set(sources) - set(names))
    assert not missing, f"not installed by pip install .: {missing}"
    assert not [n for n in names if "__pycache__" in n or n.endswith((".nbi", ".nbc"))]
