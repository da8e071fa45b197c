"""The project speaks of itself alone: it cites the book (section, equation, figure) and the
literature, and its own errata page, never files it does not contain."""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHECKED = ("README.md", "docs", "experiments", "vsexp", "tests")
# A path outside the repository, or the source material the project was made from; the word
# "seed" for a random seed is fine. Whitespace may break a reference over two lines.
# (Written so that the pattern does not match its own source.)
FOREIGN = re.compile(r"\.\.[/]shared|/work[/]shared|seed[/]\s*README|\bthe\s+seed\b|\bseed[']s",
                     re.IGNORECASE)


def _tracked_text_files() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                          "--exclude-standard", "--", *CHECKED], cwd=ROOT, check=True,
                         capture_output=True).stdout.decode()
    files = [ROOT / f for f in out.split("\0") if f]
    return [f for f in files if f.is_file() and b"\0" not in f.read_bytes()[:4096]]


def test_no_references_to_files_outside_the_project():
    files = _tracked_text_files()
    assert any(f.name == "errata.md" for f in files)
    hits = [f"{f.relative_to(ROOT)}:{text.count(chr(10), 0, m.start()) + 1}: {m.group(0)!r}"
            for f in files
            for text in [f.read_text(errors="replace")] for m in FOREIGN.finditer(text)]
    assert not hits, "references to files the project does not contain:\n" + "\n".join(hits)


def test_the_pattern_catches_what_it_must_and_spares_a_random_seed():
    seed, up = "seed", ".."
    for bad in (f"see {seed}/README", f"({seed}/\nREADME)", f"the {seed}'s corrected column",
                f"{up}/shared/{seed}/x.txt", f"the {seed} chapter"):
        assert FOREIGN.search(bad), bad
    for fine in ("seed = 1511", "its random seed, status", "the master seed", "seeds"):
        assert not FOREIGN.search(fine), fine


def test_the_errata_page_is_linked_and_lists_what_vsexp_relies_on():
    readme = (ROOT / "README.md").read_text()
    assert "docs/errata.md" in readme
    errata = (ROOT / "docs" / "errata.md").read_text()
    for topic in ("Eq. 15.2", "Eq. 15.6", "Eq. 15.12", "Eq. 15.13", "column five", "flowfield",
                  "Z = 0", "gain λ = 0.08", "initially zero"):
        assert topic in errata, topic
