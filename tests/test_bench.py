"""The bench harness: ``python -m bench`` lists every benchmark, a result keeps how it was made, and what a
print-only benchmark printed is stored as tables."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_python_m_bench_lists_every_benchmark_module():
    res = subprocess.run([sys.executable, "-m", "bench"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    names = {p.stem for p in (ROOT / "bench").glob("*.py")} - {"__init__", "__main__", "harness", "report"}
    listed = {ln.strip() for ln in res.stdout.splitlines() if ln.startswith("  ") and not ln.startswith("   ")}
    assert names <= listed
    bad = subprocess.run([sys.executable, "-m", "bench", "nope"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "no benchmark 'nope'" in bad.stderr


def test_write_json_keeps_other_labels_and_says_how_it_was_made(tmp_path):
    from bench.harness import stored_rows, write_json

    out = tmp_path / "r.json"
    write_json(out, "a", {"rows": [{"x": 1}]})
    write_json(out, "b", {"rows": [{"x": 2}]})
    data = json.loads(out.read_text())
    assert set(data) == {"a", "b"} and {"command", "commit", "machine", "date"} <= set(data["a"])
    assert stored_rows(out) == [{"x": 1}, {"x": 2}]
    old = tmp_path / "old.json"  # a list, as the scripts wrote before the harness
    old.write_text(json.dumps([{"x": 3}]))
    assert stored_rows(old) == [{"x": 3}]


def test_printed_tables_are_the_printed_cells():
    from bench.harness import printed_tables
    from bench.report import _generic

    text = "run seed 0\n| kind | n | P |\n|---|---|---|\n| ordinal | 51 | 58.8 |\n| relation | 35 | 48.6 |\n\ndone\n"
    res = printed_tables(text)
    assert res["lines"] == ["run seed 0", "done"]
    assert res["tables"] == [
        {"columns": ["kind", "n", "P"], "rows": [["ordinal", "51", "58.8"], ["relation", "35", "48.6"]]}
    ]
    md = _generic(res)
    assert "| ordinal | 51 | 58.8 |" in md and "- run seed 0" in md
