"""Every figure the README quotes from a benchmark is the one stored in bench/results/, at the README's rounding:
the README cannot drift from the results (``python -m bench report`` writes bench/RESULTS.md from the same
files)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"


def _readme() -> str:
    return " ".join((ROOT / "README.md").read_text(encoding="utf-8").split())  # lines wrap anywhere


def _entry(name: str, label: str | None = None) -> dict:
    data = json.loads((RESULTS / f"{name}.json").read_text(encoding="utf-8"))
    return data if label is None else data[label]


def _only(name: str) -> dict:
    (entry,) = _entry(name).values()
    return entry


def _cell(name: str, row: str, column: str) -> list[float]:
    """The numbers of a stored table's cell (its row found by its first cell's start)."""
    table = _only(name)["table"]
    (r,) = [r for r in table["rows"] if r[0].startswith(row)]
    return [float(x) for x in re.findall(r"\d+(?:\.\d+)?", r[table["columns"].index(column)])]


def _run(label: str, run: str) -> dict:
    (row,) = [r for r in _entry("categories", label)["rows"] if Path(r["run"]).name == run]
    return row


def _pct(v: float) -> int:
    return round(v * 100) if v <= 1 else round(v)


def quoted() -> list[tuple[str, str]]:
    """(what the README says, which result it comes from)."""
    out = []
    mean, std, recall = _cell("sets", "absent", "mtcm-ctx, h12")
    out.append((f"{round(mean - std)}–{round(mean + std)} % are absent targets, at {round(recall)} % recall", "sets"))
    mean, _, recall = _cell("sets", "absent", "mtcm-ctx, o13")
    out.append((f"about {round(mean)} %, at {round(recall)} % |", "sets"))
    p, r = _cell("sets", "`wrong_source`", "mtcm-ctx, h12")
    out.append((f"right {round(p)} %, at {round(r)} % recall", "sets"))
    _, p, r = _cell("sets", "`wrong_source`", "mtcm-ctx, WRS (wrs32 / wrs33)")
    out.append((f"about {round(p)} %, at {round(r)} %;", "sets"))
    p, _, r, _ = _cell("sets", "`wrong_source`", "mtcm-ctx, o13")
    out.append((f'("northwest", "back left"): about {round(p)} %, at {round(r)} %', "sets"))

    # recall as the issue counts it: an ambiguous instruction that also names a wrong source, found as either
    pr = lambda row: (_pct(row["ambiguous"]["precision"]), _pct(row["ambiguous_recall_either"]))
    demo = pr(_run("demo (mtcm-ctx, demo data seed 0)", "demo"))
    out.append((f"the demo: {demo[0]} % precision, at {demo[1]} % recall", "categories"))
    other = "seed 3 --phrasing other, 80 scenes: mtcm-ctx (split), MTCM"
    ctx, mtcm = pr(_run(other, "ctx80")), pr(_run(other, "m0"))
    out.append((f"80 images: {ctx[0]} %, at {ctx[1]} %", "categories"))
    out.append((f"MTCM (80): {mtcm[0]} %, at {mtcm[1]} %", "categories"))
    scale = "400 training images, synth seed 8 --phrasing other: the mtcm-ctx preset and the default train (MTCM)"
    big, big_mtcm = pr(_run(scale, "ctx400")), pr(_run(scale, "mtcm"))
    out.append((f"mtcm-ctx, 400 images: {big[0]} %, at {big[1]} %", "categories"))
    out.append((f"MTCM (400): {big_mtcm[0]} %, at {big_mtcm[1]} %", "categories"))

    audit = _entry("audit", "MTCM default preset, 3 folds, synth seed 8 other phrasing, 400 scenes, label noise 0.04")
    out.append((f"took {audit['audit_minutes']:.0f} min on 2 cores ({audit['audit_over_train']:.1f} times", "audit"))
    out.append((f"precision {audit['precision_at_k']:.2f} at K, recall {audit['recall_at_2k']:.2f} within", "audit"))
    pfn = _entry(
        "audit",
        "MTCM default preset, 3 folds, PFN-PIC size (synth --size pfn-pic, seed 12, other phrasing), label noise 0.04",
    )
    out.append((f"features: precision {pfn['precision_at_k']:.2f}, recall {pfn['recall_at_2k']:.2f}", "audit"))

    t2 = _entry("table2")["s11 (200 training images), validation split, 10 epochs, seeds 0-2"]["table"]
    rows = {(r[1], r[2]): r for r in t2["rows"]}
    gan, mtcm_row = rows[("100 %", "MTCM-GAN w/ conditioning, D product")], rows[("100 %", "MTCM")]
    col = t2["columns"].index("region γ=1")
    out.append((f"{gan[col]} % against MTCM's {mtcm_row[col]}", "table2"))
    top = t2["columns"].index("top-1")
    top_gan, top_mtcm = (float(r[top].split()[0]) for r in (gan, mtcm_row))
    out.append((f"top-1 {top_gan:.0f} against {top_mtcm:.0f} %", "table2"))
    return out


@pytest.mark.parametrize("said, source", quoted())
def test_the_readme_quotes_the_stored_result(said, source):
    assert said in _readme(), f"README should say {said!r} (bench/results/{source}.json)"


def test_results_md_is_written_from_the_results():
    """bench/RESULTS.md is what ``python -m bench report`` writes from bench/results/ now, and short."""
    from bench.report import write_report

    text = (ROOT / "bench" / "RESULTS.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 500
    fresh = ROOT / "bench" / "RESULTS.md.check"
    try:
        assert write_report(fresh).read_text(encoding="utf-8") == text, "run: python -m bench report"
    finally:
        fresh.unlink(missing_ok=True)
    from bench.report import entries

    for p in RESULTS.glob("*.json"):  # each result says how it was made
        for label, entry in entries(json.loads(p.read_text(encoding="utf-8"))).items():
            assert {"command", "commit", "machine", "date"} <= set(entry), (p.name, label)
