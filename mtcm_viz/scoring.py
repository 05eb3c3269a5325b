"""Score every candidate of every sample with a trained model."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mtcm_viz.training.pairs import FeatureSet, make_batch


@dataclass
class Scores:
    """Per sample: likelihood of each candidate, and source probabilities at each candidate."""

    likelihood: list[np.ndarray]  # (N_c,) per sample
    source: list[np.ndarray | None]  # (N_c, S) per sample, None without a source head


def score_all(model: torch.nn.Module, fs: FeatureSet, *, device: str = "cpu",
              max_pairs: int = 4096) -> Scores:
    """Region-wise likelihoods of all (instruction, candidate) pairs, in eval mode, batched."""
    model.eval()
    liks: list[np.ndarray] = []
    srcs: list[np.ndarray | None] = []
    s = 0
    with torch.inference_mode():
        while s < fs.n_samples:
            ps, pc, bounds = [], [], []
            while s < fs.n_samples and (not ps or sum(map(len, pc)) + len(fs.scene_candidates(s)) <= max_pairs):
                c = fs.scene_candidates(s)
                ps.append(np.full(len(c), s))
                pc.append(c)
                bounds.append(len(c))
                s += 1
            out = model(make_batch(fs, np.concatenate(ps), np.concatenate(pc), device=device))
            y = out.y_targ.float().cpu().numpy()
            ysrc = out.y_src.float().cpu().numpy() if out.y_src is not None else None
            start = 0
            for n in bounds:
                liks.append(y[start:start + n])
                srcs.append(ysrc[start:start + n] if ysrc is not None else None)
                start += n
    return Scores(liks, srcs)
