"""A run writes nothing outside its results folder: not into vsexp's git checkout (the index
lock `git status` takes), not into the installed package (numba's cache)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

from runner_helpers import ROOT

from vsexp.geometry import jit
from vsexp.run.runner import record


def _git(repo, *args: str) -> str:
    return subprocess.run(["git", "-c", "user.email=t@t", "-c", "user.name=t", *args], cwd=repo,
                          check=True, capture_output=True, text=True).stdout.strip()


def test_the_git_state_is_read_without_writing_the_checkouts_index(tmp_path):
    repo = tmp_path / "checkout"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "a.py").write_text("x = 1\n")
    _git(repo, "add", "a.py")
    _git(repo, "commit", "-qm", "one")
    # same content, newer time stamp: a plain `git status` refreshes the index, taking
    # .git/index.lock and replacing .git/index
    later = time.time() + 5
    os.utime(repo / "a.py", (later, later))
    index = repo / ".git" / "index"
    before = index.stat()
    assert record._git_state(repo) == {"commit": _git(repo, "rev-parse", "HEAD"), "dirty": False}
    after = index.stat()
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)

    # a lock held by the user's own git command is left alone, and the state is still read
    (repo / "a.py").write_text("x = 2\n")
    lock = repo / ".git" / "index.lock"
    lock.write_text("held")
    assert record._git_state(repo)["dirty"] is True
    assert lock.read_text() == "held"


def test_numba_caches_the_kernels_in_the_user_cache_folder_not_in_the_package(tmp_path):
    # the kernels' module in a fresh folder, as an install would be: nothing cached there yet
    # (loaded from its file, as the editable install here would import the checkout's own)
    source = tmp_path / "site" / "vsexp" / "geometry" / "kernels.py"
    source.parent.mkdir(parents=True)
    shutil.copy(ROOT / "vsexp" / "geometry" / "kernels.py", source)
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    load = ("import importlib.util as u, sys; s = u.spec_from_file_location('k', sys.argv[1]); "
            "m = u.module_from_spec(s); s.loader.exec_module(m); "
            "from vsexp.geometry import jit; [k.declare() for k in jit.KERNELS]; "
            "print(m.cross_sums.py_func)")
    out = subprocess.run([sys.executable, "-c", load, str(source)], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and "cross_sums" in out.stdout, out.stderr
    assert not list((tmp_path / "site").rglob("*.nb[ic]")), "numba wrote into the package"
    cached = {p.name.split("-")[0] for p in (tmp_path / "xdg" / "vsexp" / "numba").rglob("*.nbi")}
    assert cached == {"kernels.cross_sums", "kernels.solve_normal", "kernels.view_points",
                      "kernels.point_jacobian", "kernels.compose_exp", "kernels.rpy_matrices"}


def test_the_cache_folder_follows_numba_cache_dir_and_is_none_where_nothing_is_writable(
        tmp_path, monkeypatch):
    import numba

    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path / "mine"))
    assert jit.cache_dir() == str(tmp_path / "mine") and (tmp_path / "mine").is_dir()

    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    user = str(tmp_path / "xdg" / "vsexp" / "numba")
    assert jit.cache_dir() == user and vars(numba.config)["CACHE_DIR"] == user

    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    (tmp_path / "a_file").write_text("")  # a cache "folder" under a file cannot be made
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "a_file"))
    assert jit.cache_dir() is None
