"""Speed and size of `predict` and the CLI. Prints ratios measured side by side.

- .rrd bytes / (bytes of the unique scene images + 2 KiB per sample)      target <= 1.2
- predict wall / evaluate wall, same split and checkpoint, warm caches      target <= 1.2
- `mtcm-viz --help` / `python -c "import typer"`, 15 interleaved runs each    target <= 1.3
- the embedded demo `predict --save` with a cold feature cache, seconds     target < 60

Usage: python -m bench bench_predict
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.harness import parser, write_json

BIN = Path(sys.executable).parent


def wall(cmd: list[str], env=None, repeat: int = 1) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    args = parser(__doc__).parse_args()
    from mtcm_viz.data import load_split
    from mtcm_viz.data.synth import generate
    from mtcm_viz.predict import demo_checkpoint_path

    exe = str(BIN / "mtcm-viz")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cache = tmp / "cache"
        env = {**os.environ, "MTCM_VIZ_CACHE": str(cache)}
        # 1. the demo on a cold cache (what a fresh clone runs)
        t_demo = wall([exe, "predict", "--save", str(tmp / "demo.rrd")], env=env)
        # 2. predict vs evaluate on the same split and checkpoint, warm caches
        data = tmp / "data"
        generate(data, scenes=40, val_scenes=10, seed=0)
        ck = str(demo_checkpoint_path())
        wall([exe, "evaluate", ck, str(data)], env=env)  # warm the feature cache
        evals, preds = [], []
        for _ in range(5):  # interleaved, so that machine noise hits both alike
            evals.append(wall([exe, "evaluate", ck, str(data)], env=env))
            preds.append(
                wall([exe, "predict", "--checkpoint", ck, "--data", str(data), "--save", str(tmp / "p.rrd")], env=env)
            )
        t_eval, t_pred = statistics.median(evals), statistics.median(preds)
        # 3. size
        ds = load_split(data, "validation")
        img_bytes = sum(sc.image_path.stat().st_size for sc in ds.scenes)
        budget = img_bytes + 2048 * len(ds.samples)
        rrd = (tmp / "p.rrd").stat().st_size
        # 4. --help vs import typer
        helps, typers = [], []
        for _ in range(15):  # interleaved, so that the machine's load hits both alike
            helps.append(wall([exe, "--help"]))
            typers.append(wall([sys.executable, "-c", "import typer"]))
    print(f"rrd size: {rrd:,} B for {len(ds.samples)} samples, {len(ds.scenes)} images ({img_bytes:,} B)")
    print(f"  ratio rrd / (images + 2 KiB per sample) = {rrd / budget:.2f}   (target <= 1.2)")
    print(f"predict {t_pred:.2f} s vs evaluate {t_eval:.2f} s (warm cache, median of 5, interleaved)")
    print(f"  ratio predict / evaluate = {t_pred / t_eval:.2f}   (target <= 1.2)")
    h, t = statistics.median(helps), statistics.median(typers)
    print(f"mtcm-viz --help {h * 1000:.0f} ms vs import typer {t * 1000:.0f} ms (medians of 15, interleaved)")
    print(f"  ratio = {h / t:.2f} (minima {min(helps) / min(typers):.2f})   (target <= 1.3)")
    print(f"demo predict, cold feature cache: {t_demo:.1f} s   (target < 60 s)")
    if args.json:
        rows = [
            [".rrd bytes / (unique scene images + 2 KiB per sample)", rrd / budget, "≤ 1.2"],
            ["predict wall / evaluate wall, same split and checkpoint (median of 5)", t_pred / t_eval, "≤ 1.2"],
            ["`mtcm-viz --help` / `python -c 'import typer'` (medians of 15)", h / t, "≤ 1.3"],
            ["demo `predict --save`, cold feature cache", f"{t_demo:.1f} s", "< 60 s"],
        ]
        write_json(args.json, args.label, {"table": {"columns": ["what", "measured", "target"], "rows": rows}})


if __name__ == "__main__":
    main()
