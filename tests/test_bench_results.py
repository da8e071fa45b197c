"""bench/results.py: the cases the bench scripts record become one summary table, and the
README's performance table is exactly the one made from them (no timing here)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("bench_results", ROOT / "bench" / "results.py")
results = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(results)

CASES = [
    ("bench_runner", "worker overhead per chunk, point IBVS", "0.412 (0.12 against 0.29)",
     "<= 0.15", False),
    ("bench_chunks", "parent's plan + chunks, 100,000 episodes, random poses",
     "1.20 us/episode", "<= 5 us", True),
    ("bench_cli", "`vsexp run (2 episodes)` start-up against numpy, numba", "1.2 s, 3.1x", "",
     None),
]

TABLE = """\
| case | figure | target | met |
| --- | --- | --- | --- |
| worker overhead per chunk, point IBVS | 0.412 (0.12 against 0.29) | <= 0.15 | **no** |
| parent's plan + chunks, 100,000 episodes, random poses | 1.20 us/episode | <= 5 us | yes |
| `vsexp run (2 episodes)` start-up against numpy, numba | 1.2 s, 3.1x |  |  |
"""


def _recorded(path: Path) -> list[dict]:
    for case in CASES:
        results.record(*case, path=path)
    return results.read(path)


def test_recorded_cases_read_back_in_order_and_the_summary_counts_the_targets(tmp_path):
    cases = _recorded(tmp_path / "out" / "cases.jsonl")
    assert [c["case"] for c in cases] == [c[1] for c in CASES]
    assert [c["met"] for c in cases] == [False, True, None]
    page = results.summary_page(cases, "2026-12-25 10:00 UTC")
    assert page.startswith("# make bench, 2026-12-25 10:00 UTC\n\n1 of 2 targets met.\n\n")
    assert "| script | case | figure | target | met |" in page
    assert "| bench_chunks | parent's plan + chunks" in page
    assert results.read(tmp_path / "none.jsonl") == []


def test_the_readme_table_is_the_one_made_from_the_summary_cases(tmp_path, monkeypatch):
    cases_file = tmp_path / "cases.jsonl"
    _recorded(cases_file)
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n## Performance\n\nintro\n\n{results.BEGIN}\n\n| old | table |\n\n"
                      f"{results.END}\n\nafter\n")
    monkeypatch.setattr(results, "CASES", cases_file)
    monkeypatch.setattr(results, "SUMMARY", tmp_path / "summary.md")
    assert results.main(["write", "--readme", str(readme)]) == 0
    text = readme.read_text()
    when = text.split("From `make bench`, ")[1].split(" (")[0]  # the minute it was written
    assert text == (f"# x\n\n## Performance\n\nintro\n\n{results.BEGIN}\n\nFrom `make bench`, "
                    f"{when} (1 of 2 targets met):\n\n{TABLE}\n{results.END}\n\nafter\n")
    assert (tmp_path / "summary.md").read_text().endswith(
        results.summary_table(results.read(cases_file)))
    once = readme.read_text()  # written again from the same cases: the same README
    assert results.readme_with_table(once, results.read(cases_file), when) == once
    monkeypatch.setattr(results, "CASES", tmp_path / "missing.jsonl")
    assert results.main(["write", "--readme", str(readme)]) == 1  # nothing recorded: untouched
    assert readme.read_text() == once


def test_the_real_readme_has_one_bench_table_in_its_performance_section():
    text = (ROOT / "README.md").read_text()
    assert text.count(results.BEGIN) == 1 and text.count(results.END) == 1
    performance = text.index("## Performance")
    assert performance < text.index(results.BEGIN) < text.index(results.END) < text.index(
        "\n## ", performance + 1)
    made = results.readme_with_table(text, [dict(zip(("script", "case", "figure", "target",
                                                      "met"), c, strict=True)) for c in CASES],
                                     "2026-12-25 10:00 UTC")
    before, after = text.split(results.BEGIN)[0], text.split(results.END)[1]
    assert made == (f"{before}{results.BEGIN}\n\nFrom `make bench`, 2026-12-25 10:00 UTC (1 of 2 "
                    f"targets met):\n\n{TABLE}\n{results.END}{after}")
