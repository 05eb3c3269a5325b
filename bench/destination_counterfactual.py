"""Does the destination phrase make the scene-context model miss ambiguous instructions? The same validation
split scored twice: as it is, and with the destination clause cut from every instruction tagged ambiguous that
names no source ("Get the red tin and put it in the bottom right box" -> "Get the red tin."). Prints the
coverage at 0.9 and the share of empty sets of those instructions, before and after the cut.

A diagnosis only: the cut follows this repository's generator grammar (" and put it", " to the ", " into the ")
and its tags; nothing at train or predict time does this.

Usage: python -m bench destination_counterfactual DATA RUN [RUN ...] [--cache-dir DIR]
(several RUNs: one deep ensemble)
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

from bench.harness import parser, printed

CUT = re.compile(r" and put it| to the | into the ")


def cut_copy(data: Path, out: Path) -> int:
    """``data`` with the destination clause cut from ambiguous instructions without a source phrase (in
    ``out``; images linked); the number of instructions cut."""
    for name in ("image_file", "synth.json", "en.train.jsonl"):  # the train split as it is: an ensemble's calibration
        if (data / name).exists():
            os.symlink((data / name).resolve(), out / name)
    n = 0
    lines = []
    for line in (data / "en.validation.jsonl").read_text().splitlines():
        rec = json.loads(line)
        for o in rec["objects"]:
            for k, (text, tags) in enumerate(zip(o["instructions"], o["instruction_tags"])):
                parts = CUT.split(text, maxsplit=1)
                if "ambiguous" in tags and "destination" in tags and "source_phrase" not in tags and len(parts) > 1:
                    o["instructions"][k] = parts[0].rstrip(" ,.") + "."
                    n += 1
        lines.append(json.dumps(rec))
    (out / "en.validation.jsonl").write_text("\n".join(lines) + "\n")
    return n


@printed
def main() -> None:
    from bench.sets import measure

    ap = parser(__doc__)
    ap.add_argument("data", type=Path)
    ap.add_argument("runs", type=Path, nargs="+")
    args = ap.parse_args()
    run = args.runs if len(args.runs) > 1 else args.runs[0]
    with tempfile.TemporaryDirectory() as tmp:
        n = cut_copy(args.data, Path(tmp))
        rows = {
            "as it is": measure(run, args.data, args.cache_dir),
            "destination cut": measure(run, Path(tmp), args.cache_dir),
        }
    print(f"{n} ambiguous instructions with a destination and no source phrase cut")
    print("| instructions | tagged ambiguous with a destination: n, coverage at 0.9, empty sets | top-1 (all) |")
    print("|---|---|---|")
    for name, m in rows.items():
        d = m["ambiguous_by_destination"]["with"]
        print(f"| {name} | {d['n']}, {100 * d['coverage']:.1f} %, {100 * d['empty']:.1f} % | {100 * m['top1']:.1f} |")


if __name__ == "__main__":
    main()
