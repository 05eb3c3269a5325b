#!/usr/bin/env bash
# Rebuild the embedded demo checkpoint (mtcm_viz/demo/): MODEL (default mtcm-ctx), demo preset,
# EPOCHS epochs (default 20: the demo's 80 training images need more passes than the PFN-PIC-sized
# set), PATIENCE (default 0: every epoch, as the shipped demo was trained), trained on the synthetic
# benchmark with seed 0; weights stored as float16 to keep the package small.
# `MODEL=mtcm EPOCHS=25 PATIENCE=3 bash scripts/build_demo.sh` builds the MTCM demo.
# `mtcm-viz predict` with no --checkpoint / --data uses it on that benchmark's validation split,
# regenerated on the fly from the parameters recorded in config.json.
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-/tmp/mtcm-viz-demo-build}
rm -rf "$work"
mtcm-viz dataset synth "$work/data" --seed 0
model=${MODEL:-mtcm-ctx}
recipe=()  # the shipped mtcm-ctx demo was trained before its preset had "none", target-removed copies and colour
[ "$model" = mtcm-ctx ] && recipe=(--no-list-none --absent-copies 0 --colour-bins 0)
mtcm-viz train "$work/data" --model "$model" --preset demo --seed 0 --epochs "${EPOCHS:-20}" --patience "${PATIENCE:-0}" \
    "${recipe[@]}" --out "$work/run"
python - "$work/run" <<'PY'
import json, sys
from pathlib import Path
from safetensors.torch import load_file, save_file
from mtcm_viz.checkpoint import file_sha256
run, dest = Path(sys.argv[1]), Path("mtcm_viz/demo")
dest.mkdir(exist_ok=True)
state = {k: (v.half() if v.is_floating_point() else v).contiguous() for k, v in load_file(run / "model.safetensors").items()}
save_file(state, str(dest / "model.safetensors"), metadata={"format": "mtcm-viz-checkpoint/2"})
meta = json.loads((run / "config.json").read_text())
meta["info"]["data"] = "(regenerated on the fly: mtcm-viz dataset synth DIR --seed 0)"
meta["files"] = {"model.safetensors": file_sha256(dest / "model.safetensors")}  # the float16 file; no optimizer
(dest / "config.json").write_text(json.dumps(meta, indent=1))
print("wrote", dest)
PY
