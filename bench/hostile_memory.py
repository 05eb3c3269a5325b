"""Peak memory of hostile inputs, each in its own process, beside a normal small run.

Builds a tiny synthetic data set and a 1-epoch checkpoint (tiny CNN), then runs the CLI on: the
normal data (baseline), a config claiming lstm_hidden 10^9 / 15,000, a sparse 4 GiB
model.safetensors, one image with 2,000 objects (`predict --limit 5`), a 50 MB instruction
(`dataset stats`); with a 1-epoch mtcm-ctx checkpoint, a config claiming n_layers 10^6 and one image with
10,000 objects; `dataset synth --scenes 10^7`. Prints the exit code, the first line of stderr and the peak RSS of each child
(ru_maxrss of the waited-for process). Usage: python -m bench hostile_memory [--work DIR]
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.harness import parser, write_json
from mtcm_viz.io import CONFIG_FILE

ROOT = Path(__file__).resolve().parents[1]


def cli(*args: str) -> list[str]:
    return [sys.executable, "-c", "from cli.main import main; main()", *args]


def run(cmd: list[str]) -> tuple[int, str, float]:
    """(exit code, last stderr line, peak RSS in MiB), measured with wait4 on the child."""
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
    err = p.stderr.read().decode("utf-8", "replace")
    _, status, usage = os.wait4(p.pid, 0)
    code = os.waitstatus_to_exitcode(status)
    return code, (err.strip().splitlines() or [""])[-1][:110], usage.ru_maxrss / 1024


def _trained(work: Path, data: Path, out: Path, *extra: str) -> Path:
    """A 1-epoch checkpoint with the tiny CNN, trained once into ``out``."""
    if not out.exists():
        args = ("train", str(data), "--out", str(out), *extra, "--image-encoder", "tiny", "--epochs", "1")
        subprocess.run(cli(*args, "--cache-dir", str(work / "cache")), check=True, cwd=ROOT, capture_output=True)
    return out


def _variant(work: Path, name: str, change, base: Path) -> Path:
    """A copy of the checkpoint ``base`` with ``change`` applied to its folder."""
    d = work / name
    shutil.rmtree(d, ignore_errors=True)
    shutil.copytree(base, d)
    change(d)
    return d


def _config(field: str, value):
    """A change that writes ``value`` into the checkpoint's model config."""

    def change(d: Path) -> None:
        meta = json.loads((d / CONFIG_FILE).read_text())
        meta["model_config"][field] = value
        (d / CONFIG_FILE).write_text(json.dumps(meta))

    return change


def _sparse(d: Path) -> None:
    with open(d / "model.safetensors", "wb") as f:
        f.truncate(4 << 30)


def _hostile_data(work: Path) -> tuple[Path, Path, Path]:
    """Three data sets: 2,000 objects in one image, 10,000 in one image, one 50 MB instruction."""
    from tests.conftest import obj, write_image, write_split

    crowd = work / "crowd"
    write_image(crowd / "image_file" / "1.png", size=(400, 300))
    objects = [obj(1 + (k % 50) * 7.5, 1 + (k // 50) * 7, 6, 6, f"the object {k}") for k in range(2000)]
    write_split(crowd, [{"image_file": "1.png", "objects": objects}])
    throng = work / "throng"
    write_image(throng / "image_file" / "1.png", size=(1000, 1000))
    boxes = [obj(1 + (k % 100) * 9.9, 1 + (k // 100) * 9.9, 8, 8, f"the object {k}") for k in range(10_000)]
    write_split(throng, [{"image_file": "1.png", "objects": boxes}])
    big = work / "big"
    write_image(big / "image_file" / "1.png")
    write_split(big, [{"image_file": "1.png", "objects": [obj(2, 2, 10, 10, "bring the red can " * 3_000_000)]}])
    return crowd, throng, big


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--work", type=Path, default=None)
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="mtcm-hostile-"))
    from mtcm_viz.data.synth import generate

    data, run_dir = work / "data", work / "run"
    if not data.exists():
        generate(data, scenes=4, val_scenes=2, seed=1)
    _trained(work, data, run_dir)
    ctx_dir = _trained(work, data, work / "ctx", "--model", "mtcm-ctx")
    crowd, throng, big = _hostile_data(work)
    cache, rrd = str(work / "cache"), str(work / "x.rrd")
    predict = lambda ck, d, *extra: cli(
        "predict", "--checkpoint", str(ck), "--data", str(d), "--save", rrd, "--cache-dir", cache, *extra
    )
    variant = lambda name, change, base=run_dir: _variant(work, name, change, base)
    cases = [
        ("normal small predict (baseline)", predict(run_dir, data)),
        ("config lstm_hidden = 10^9", predict(variant("h9", _config("lstm_hidden", 10**9)), data)),
        ("config lstm_hidden = 15000", predict(variant("h15k", _config("lstm_hidden", 15000)), data)),
        ("config n_sources = 10^9", predict(variant("s9", _config("n_sources", 10**9)), data)),
        ("sparse 4 GiB model.safetensors", predict(variant("sparse", _sparse), data)),
        ("2,000 objects in one image, --limit 5", predict(run_dir, crowd, "--limit", "5")),
        ("50 MB instruction, dataset stats", cli("dataset", "stats", str(big))),
        ("mtcm-ctx config n_layers = 10^6", predict(variant("l6", _config("n_layers", 10**6), ctx_dir), data)),
        ("10,000 objects in one image, mtcm-ctx --limit 1", predict(ctx_dir, throng, "--limit", "1")),
        ("dataset synth --scenes 10^7", cli("dataset", "synth", str(work / "huge"), "--scenes", "10000000")),
    ]
    print("| case | exit | peak RSS (MiB) | last stderr line |")
    print("|---|---|---|---|")
    rows = []
    for name, cmd in cases:
        code, line, rss = run(cmd)
        print(f"| {name} | {code} | {rss:.0f} | {line.replace('|', '/')} |")
        rows.append({"case": name, "exit": code, "peak_rss_mib": round(rss), "last_stderr_line": line})
    if args.json:
        write_json(args.json, args.label, {"rows": rows})


if __name__ == "__main__":
    main()
