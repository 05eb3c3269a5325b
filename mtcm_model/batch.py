"""The model input: a batch of (instruction, candidate) pairs, each distinct instruction encoded once."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch


@dataclass
class Batch:
    """P pairs over U distinct instructions. Which text field is set follows the config's text mode."""

    text_len: torch.Tensor  # (U,) tokens per instruction
    pair_text: torch.Tensor  # (P,) index of each pair's instruction among the U
    img: torch.Tensor  # (P, D_img) CNN features of each pair's candidate (+ its source crop's)
    rel: torch.Tensor  # (P, R) x_rel (+ position relative to the source)
    text: torch.Tensor | None = None  # (U, T, D) cached sub-word features (frozen encoder)
    tokens: torch.Tensor | None = None  # (U, T) word ids (text_mode "word")
    input_ids: torch.Tensor | None = None  # (U, T) sub-word ids (text_finetune)
    attention_mask: torch.Tensor | None = None  # (U, T) 1 for real tokens (text_finetune)
    y_targ: torch.Tensor | None = None  # (P,) 1 when the candidate is the target (training)
    y_src: torch.Tensor | None = None  # (P,) source of the instruction's target, -1 unknown (training)
    triplets: torch.Tensor | None = None  # (H, 3) pair indices (i,i), (i,j), (k,i); k = -1 when none (Classic)

    @property
    def has_labels(self) -> bool:
        return self.y_targ is not None

    def to(self, device: str | torch.device) -> Batch:
        """The same batch with every tensor on ``device``."""
        moved = {}
        for f in dataclasses.fields(self):
            t = getattr(self, f.name)
            moved[f.name] = t.to(device) if t is not None else None
        return Batch(**moved)

    def without_labels(self) -> Batch:
        """The batch as inference sees it."""
        return dataclasses.replace(self, y_targ=None, y_src=None, triplets=None)
