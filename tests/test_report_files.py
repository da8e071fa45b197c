"""`vsexp report` keeps to its results folder: a planted listing, a link or a planted temporary
file never makes it delete, show or overwrite a file elsewhere; two reports of one experiment at
once both succeed; names the page and the figures use are not experiment names.

Every test runs the real command on a real stored sweep (three episodes), and the concurrent one
runs two real `vsexp report` processes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from vsexp.cli import main
from vsexp.common.errors import VsexpError
from vsexp.report import files, page

ROOT = Path(__file__).resolve().parent.parent
OWN = """
name = "my_gains"
description = "A user's own sweep of the gain."
[controller]
niter = 60
[sweep.grid]
"controller.gain" = [0.05, 0.1, 0.2]
"""
SECRET = b"-----BEGIN OPENSSH PRIVATE KEY----- not an image\n"
PNG_END = b"IEND\xaeB`\x82"


def _cli(*args: object):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> Path:
    """A results folder holding the three-episode gain sweep, its figures drawn once."""
    root = tmp_path_factory.mktemp("files")
    toml = root / "my_gains.toml"
    toml.write_text(OWN)
    res = root / "results"
    r = _cli("run", toml, "--results", res, "--workers", "1", "--quiet")
    assert r.exit_code == 0, r.output
    r = _cli("report", "my_gains", "--results", res)
    assert r.exit_code == 0, r.output
    return res


@pytest.fixture
def res(stored, tmp_path) -> Path:
    """A private copy of the stored results (each test plants its own files)."""
    import shutil

    copy = tmp_path / "results"
    shutil.copytree(stored, copy, symlinks=True)
    return copy


def _folder(res: Path) -> Path:
    return res / "figures" / "my_gains"


@pytest.mark.parametrize("stem", ["../../../victim/secret", "ABSOLUTE"])
def test_a_planted_listing_deletes_nothing_outside_the_folder(res, tmp_path, stem):
    victim = tmp_path / "victim"
    victim.mkdir()
    for fmt in files.FORMATS:
        (victim / f"secret.{fmt}").write_bytes(SECRET)
    stem = str(victim / "secret") if stem == "ABSOLUTE" else stem
    assert (_folder(res) / f"{stem}.png").resolve() == (victim / "secret.png").resolve()
    (_folder(res) / files.LISTING).write_text(json.dumps([[stem, "planted"]]))
    r = _cli("report", "my_gains", "--results", res)
    assert r.exit_code == 2
    assert "is not a plain file name inside" in r.output and len(r.output.splitlines()) == 1
    assert "Traceback" not in r.output
    assert all((victim / f"secret.{fmt}").read_bytes() == SECRET for fmt in files.FORMATS)
    html = page.build(res, res / "figures")  # the page says so in its section, and goes on
    assert "is not a plain file name inside" in html


def test_the_page_shows_no_link_and_no_file_that_is_not_an_image(res, tmp_path):
    secret = tmp_path / "id_rsa"
    secret.write_bytes(SECRET)
    folder = _folder(res)
    (folder / "leak.png").symlink_to(secret)
    (folder / "text.png").write_bytes(SECRET)  # a regular file that is no PNG
    listing = json.loads((folder / files.LISTING).read_text())
    (folder / files.LISTING).write_text(json.dumps([*listing, ["leak", "a link"],
                                                    ["text", "not an image"]]))
    html = page.build(res, res / "figures")
    assert 'src="figures/my_gains/leak.png"' not in html
    assert 'src="figures/my_gains/text.png"' not in html
    assert "leak.png is not a regular image file" in html
    assert "text.png is not a regular image file" in html
    import base64

    assert base64.b64encode(SECRET)[:20].decode() not in html and "OPENSSH" not in html
    for stem, _ in listing:  # the real figures are referenced, relative to the page
        assert f'src="figures/my_gains/{stem}.png"' in html


def test_a_planted_temporary_file_or_link_overwrites_nothing(res, tmp_path):
    victim = tmp_path / "bashrc"
    victim.write_bytes(b"export PATH=/usr/bin\n")
    folder = _folder(res)
    stems = [s for s, _ in files.read_listing(folder)]
    for stem in stems:  # the temporary names an older vsexp used, and the figures themselves
        (folder / f".{stem}.png.tmp").symlink_to(victim)
    (folder / f"{stems[0]}.png").unlink()
    (folder / f"{stems[0]}.png").symlink_to(victim)
    r = _cli("report", "my_gains", "--results", res)
    assert r.exit_code == 0, r.output
    assert victim.read_bytes() == b"export PATH=/usr/bin\n"
    for stem in stems:
        figure = folder / f"{stem}.png"
        assert not figure.is_symlink() and figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_temporary_name_is_created_exclusively_without_following_links(tmp_path, monkeypatch):
    victim = tmp_path / "victim"
    victim.write_bytes(b"keep")
    folder = tmp_path / "figs"
    folder.mkdir()
    monkeypatch.setattr(files.secrets, "token_hex", lambda n: "fixed")
    (folder / f".a.png.{os.getpid()}.fixed.tmp").symlink_to(victim)
    with pytest.raises(VsexpError, match="cannot create the temporary file"):
        files.write_bytes(folder / "a.png", b"data")
    assert victim.read_bytes() == b"keep" and not (folder / "a.png").exists()


def test_temporary_names_differ_between_writes(tmp_path, monkeypatch):
    seen = []
    real = os.replace

    def spy(src, dst):
        seen.append(Path(src).name)
        real(src, dst)

    monkeypatch.setattr(files.os, "replace", spy)
    for _ in range(3):
        files.write_bytes(tmp_path / "a.png", b"x")
    assert len(set(seen)) == 3 and all(str(os.getpid()) in s for s in seen)


def test_a_linked_figures_folder_is_refused(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "figs").symlink_to(elsewhere)
    with pytest.raises(VsexpError, match="is a symbolic link"):
        files.write_bytes(tmp_path / "figs" / "a.png", b"x")
    assert list(elsewhere.iterdir()) == []


def test_two_reports_of_one_experiment_at_once_both_succeed(res):
    """Two real processes draw the same figures into the same folder at the same moment, three
    times over; meanwhile every figure seen under its own name is complete."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "vsexp.cli", "report", "my_gains", "--results", str(res)]
    folder = _folder(res)
    partial = []
    for _ in range(3):
        procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
                 for _ in range(2)]
        while any(p.poll() is None for p in procs):
            for f in folder.glob("*.png"):  # the figures' own names, not the hidden temporaries
                try:
                    data = f.read_bytes()
                except FileNotFoundError:
                    continue
                if not data.endswith(PNG_END):
                    partial.append(f.name)
            time.sleep(0.01)
        outputs = [p.stdout.read().decode() for p in procs]
        assert [p.returncode for p in procs] == [0, 0], outputs
    assert partial == []
    assert not [f for f in folder.iterdir() if f.name.endswith(".tmp")]


@pytest.mark.parametrize("name", ["figures", "index.html", "plots"])
def test_names_the_store_uses_are_not_experiment_names(tmp_path, name):
    toml = tmp_path / "x.toml"
    toml.write_text(f'name = "{name}"\n[controller]\nniter = 5\n')
    r = _cli("run", toml, "--results", tmp_path / "res", "--workers", "1", "--quiet")
    assert r.exit_code == 2 and "reserved" in r.output and len(r.output.splitlines()) == 1
    assert not (tmp_path / "res" / name).exists()


def test_a_linked_experiment_figures_folder_is_refused(res, tmp_path):
    """`figures/NAME` planted as a link to a folder elsewhere whose listing names its files:
    nothing there is deleted or written."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "precious.png").write_bytes(SECRET)
    (elsewhere / files.LISTING).write_text(json.dumps([["precious", "kept"]]))
    import shutil

    shutil.rmtree(_folder(res))
    _folder(res).symlink_to(elsewhere)
    r = _cli("report", "my_gains", "--results", res)
    assert r.exit_code == 2 and "is a symbolic link" in r.output, r.output
    assert (elsewhere / "precious.png").read_bytes() == SECRET
    assert sorted(p.name for p in elsewhere.iterdir()) == [files.LISTING, "precious.png"]
