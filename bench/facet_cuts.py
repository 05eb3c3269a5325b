"""Would candidate sets cut per kind of instruction make `ambiguous` more precise? Group-conditional
("Mondrian") split conformal, one quantile of the relative score s_j = 1 - p_j / max p per group of instructions
(by their facets, read from the words alone), against one pooled quantile, on the same recorded likelihoods.

A diagnostic of the rule, not of a checkpoint: each recording's images are split in two halves by image; one half
calibrates, the other is measured, then the halves swap. Both halves come from the data measured, so this is the
best case for any group rule (calibrated on the very distribution it is measured on); a rule that does not win
here does not win calibrated on the training split either. `ambiguous` = the set holds the target and another
candidate (triage's other rules left out); the tags (the generator's) only measure.

Usage: python -m bench facet_cuts RECORDING [RECORDING ...]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.harness import parser, printed

COVERAGES = (0.9, 0.98)
GROUPS = {
    "pooled": lambda f: "all",
    "ordinal or not": lambda f: "ordinal" in f,
    "ordinal / relation / plain": lambda f: "ordinal" if "ordinal" in f else "relation" in f,
    "names a source or not": lambda f: "source" in f,
}


def rows_of(path: Path) -> list[tuple[str, np.ndarray, int, frozenset, bool]]:
    """(image, likelihoods, target, facets, tagged ambiguous) of the samples with a target."""
    from mtcm_viz.viz.readback import read_run

    out = []
    for s in read_run(path).samples:
        if s["target"] >= 0:
            lik = np.array([float(x) for x in s["likelihoods"].split(",")])
            out.append((s["scene"], lik, s["target"], frozenset(s["facets"]), "ambiguous" in s["tags"]))
    return out


def score(lik: np.ndarray, t: int) -> float:
    """0 when the target is the most likely candidate (the set always keeps it), else 1 - p_t / max p."""
    return 0.0 if int(np.argmax(lik)) == t else 1.0 - lik[t] / lik.max()


def measure(rows: list, group, coverage: float) -> tuple[int, int, int, int, int]:
    """(called, called and tagged, tagged, target in set, n) over both swaps of the halves."""
    from mtcm_viz.reliability.conformal import conformal_quantile, set_members

    images = sorted({r[0] for r in rows})
    half = {im: k % 2 for k, im in enumerate(images)}
    called = hit = tagged = covered = n = 0
    for cal_half in (0, 1):
        cal = [r for r in rows if half[r[0]] == cal_half]
        q = {}
        for g in {group(r[3]) for r in rows}:
            scores = np.sort([score(r[1], r[2]) for r in cal if group(r[3]) == g])
            q[g] = conformal_quantile(scores, coverage)
        for im, lik, t, f, amb in (r for r in rows if half[r[0]] != cal_half):
            members = set_members(lik, 1.0 - q[group(f)], relative=True)  # the sets' rule, without the absent test
            call = t in members and len(members) >= 2
            called, hit, tagged = called + call, hit + (call and amb), tagged + amb
            covered, n = covered + (t in members), n + 1
    return called, hit, tagged, covered, n


@printed
def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("recordings", type=Path, nargs="+")
    args = ap.parse_args()
    pct = lambda a, b: f"{100 * a / b:.1f}" if b else "–"
    print("| recording | coverage | groups | coverage measured | `ambiguous` called | P / R |")
    print("|---|---|---|---|---|---|")
    for path in args.recordings:
        rows = rows_of(path)
        for coverage in COVERAGES:
            for name, group in GROUPS.items():
                called, hit, tagged, covered, n = measure(rows, group, coverage)
                print(
                    f"| {path.name} | {coverage} | {name} | {pct(covered, n)} | {called} | "
                    f"{pct(hit, called)} / {pct(hit, tagged)} |"
                )


if __name__ == "__main__":
    main()
