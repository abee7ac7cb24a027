"""The numba kernel cache (`runtime/kernel_cache.py`): no files written into the installed
package, a private fallback folder, one compile for every install of the same sources."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import _python

import torqueopt_cli
from torqueopt_cli import methods

ROOT = Path(__file__).resolve().parents[2]


def test_numba_cache_is_outside_the_package(tmp_path):
    cache = tmp_path / "numba-cache"
    code = (
        "import numpy as np, os; from torqueopt_cli.methods import compiled; "
        "print(os.environ['NUMBA_CACHE_DIR'])"
    )
    done = _python(code, tmp_path, NUMBA_CACHE_DIR=str(cache))
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(cache)  # the user's override wins
    # By default: the per-user cache folder, never inside the package folders.
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, env=env,
        timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    default = Path(done.stdout.strip()).resolve()
    for package in (Path(torqueopt_cli.__file__).parent, Path(methods.__file__).parent):
        assert not default.is_relative_to(package.resolve())
        assert not list(package.rglob("*.nbi")) and not list(package.rglob("*.nbc"))


def _cache_env(tmp_path: Path, **env) -> dict:
    """No usable per-user cache folder (HOME and XDG_CACHE_HOME a file), TMPDIR in tmp_path."""
    (tmp_path / "file").write_text("")
    (tmp_path / "tmp").mkdir(exist_ok=True)
    base = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    home = str(tmp_path / "file")
    return {**base, "HOME": home, "XDG_CACHE_HOME": home, "TMPDIR": str(tmp_path / "tmp"), **env}


def _cache_dir(tmp_path: Path, env: dict) -> Path:
    code = (
        "import os; from torqueopt_cli.runtime import kernel_cache; kernel_cache.prepare(); "
        "print(os.environ['NUMBA_CACHE_DIR'])"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                          text=True, env=env, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return Path(done.stdout.strip())


def test_nothing_is_set_up_on_import(tmp_path):
    # numba's cache folder is chosen (and made) by the kernels' modules, not by the package.
    env = _cache_env(tmp_path)
    code = (
        "import os, sys, torqueopt_cli, torqueopt_cli.api; "
        "print('NUMBA_CACHE_DIR' in os.environ, 'numba' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                          text=True, env=env, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False", "False"]
    assert list((tmp_path / "tmp").iterdir()) == []


@pytest.mark.skipif(not hasattr(os, "getuid"), reason="no file owners")
@pytest.mark.parametrize("kind", ["world-writable", "group-writable", "symlink", "other owner"])
def test_numba_cache_fallback_refuses_a_folder_others_can_write(tmp_path, kind):
    # Numba's cache files are pickles: a folder others can write runs their code here.
    env = _cache_env(tmp_path)
    fallback = tmp_path / "tmp" / f"torqueopt-numba-{os.getuid()}"
    if kind == "symlink":
        (tmp_path / "elsewhere").mkdir(mode=0o700)
        fallback.symlink_to(tmp_path / "elsewhere")
    else:
        fallback.mkdir()
        fallback.chmod({"world-writable": 0o777, "group-writable": 0o770}.get(kind, 0o700))
        if kind == "other owner":
            if os.getuid() != 0:
                pytest.skip("chown needs root")
            os.chown(fallback, 65534, 65534)
    chosen = _cache_dir(tmp_path, env)
    assert chosen != fallback and chosen.parent == tmp_path / "tmp"
    assert chosen.name.startswith("torqueopt-numba-")
    st = chosen.lstat()
    assert chosen.is_dir() and not chosen.is_symlink()
    assert st.st_uid == os.getuid() and st.st_mode & 0o777 == 0o700


@pytest.mark.skipif(not hasattr(os, "getuid"), reason="no file owners")
def test_numba_cache_fallback_reuses_a_private_folder(tmp_path):
    env = _cache_env(tmp_path)
    fallback = tmp_path / "tmp" / f"torqueopt-numba-{os.getuid()}"
    assert _cache_dir(tmp_path, env) == fallback  # made, private
    assert fallback.stat().st_mode & 0o777 == 0o700
    assert _cache_dir(tmp_path, env) == fallback  # then reused


def test_unusable_numba_cache_dir_is_replaced(tmp_path):
    (tmp_path / "file").write_text("")
    bad = tmp_path / "file" / "cache"  # under a regular file: cannot be made
    code = (  # a first call compiles the kernel and caches it (numba compiles lazily)
        "import numpy as np, os; from torqueopt_cli.methods import compiled; "
        "x = np.zeros(2); assert compiled.kkt_solve(np.eye(2), np.zeros(2), np.ones((1, 2)), "
        "np.ones(1), x); print(os.environ['NUMBA_CACHE_DIR'])"
    )
    done = _python(code, tmp_path, NUMBA_CACHE_DIR=str(bad))
    assert done.returncode == 0, done.stderr
    chosen = Path(done.stdout.strip())
    assert chosen != bad and chosen.is_dir()
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: NUMBA_CACHE_DIR="), done.stderr
    assert str(bad) in lines[0] and str(chosen) in lines[0]
    assert list(chosen.rglob("compiled.kkt_solve-*.nbi"))  # the cache went there
    for package in (Path(torqueopt_cli.__file__).parent, Path(methods.__file__).parent):
        assert not chosen.resolve().is_relative_to(package.resolve())
        assert not list(package.rglob("*.nbi")) and not list(package.rglob("*.nbc"))


def _installed_copy(into: Path) -> Path:
    """The package as ``pip install .`` lays it out (methods/ as torqueopt_cli/methods)."""
    import shutil

    ignore = shutil.ignore_patterns("__pycache__")
    shutil.copytree(ROOT / "torqueopt_cli", into / "torqueopt_cli", ignore=ignore)
    shutil.copytree(ROOT / "methods", into / "torqueopt_cli" / "methods", ignore=ignore)
    return into


def test_kernels_compiled_once_for_every_install_of_the_same_sources(tmp_path):
    # numba files a cache under its sources' absolute path: the quick start's wheel and the
    # editable install of the tests would each compile the kernels (~2.5 CPU-min).
    code = (
        "import numpy as np; from torqueopt_cli.methods import compiled as c; "
        "x = np.zeros(3); assert c.kkt_solve(np.eye(2), np.zeros(2), np.ones((1, 2)), "
        "np.ones(1), x); s = c.kkt_solve.stats; "
        "print(c.__file__, sum(s.cache_hits.values()), sum(s.cache_misses.values()))"
    )
    cache = tmp_path / "cache"
    seen = []
    for name in ("a", "b"):
        where = _installed_copy(tmp_path / name)
        done = _python(code, tmp_path, PYTHONPATH=str(where), NUMBA_CACHE_DIR=str(cache))
        assert done.returncode == 0, done.stderr
        seen.append(done.stdout.split())
    (file_a, hits_a, misses_a), (file_b, hits_b, misses_b) = seen
    assert file_a.startswith(str(tmp_path / "a")) and file_b.startswith(str(tmp_path / "b"))
    assert (hits_a, misses_a) == ("0", "1")  # compiled and cached
    assert (hits_b, misses_b) == ("1", "0")  # the other copy loaded it
    # An edit of any kernel source compiles afresh (the fused loop calls other modules).
    formulas = tmp_path / "b" / "torqueopt_cli" / "simulation" / "formulas.py"
    formulas.write_text(formulas.read_text() + "\n# edited\n")
    done = _python(code, tmp_path, PYTHONPATH=str(tmp_path / "b"), NUMBA_CACHE_DIR=str(cache))
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[1:] == ["0", "1"]


def test_other_numba_functions_keep_numbas_locators(tmp_path):
    from torqueopt_cli.runtime.kernel_cache import SourcesLocator

    def f():
        return 1

    assert SourcesLocator.from_function(f, str(tmp_path / "elsewhere.py")) is None
