"""MTCM: multimodal target-source classifier (paper §IV-C), region-wise classification."""

from __future__ import annotations

import torch

from mtcm_model.batch import Batch
from mtcm_model.configuration_mtcm import MTCMConfig
from mtcm_model.modeling_common import (
    Backbone,
    Output,
    SourceHead,
    TargetSourceModel,
    add_recipe_loss,
    make_mlp,
    named_source_probs,
    similarity,
)


class MTCM(TargetSourceModel):
    """Each (instruction, candidate) pair is classified likely / unlikely on its own.

    y_targ = softmax(head(o_I, o_V)); y_src = softmax(MLP-S(o_V, o_I));
    J_MTCM = lambda1 * J_targ + lambda2 * J_src.
    """

    def __init__(self, cfg: MTCMConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = Backbone(cfg)
        head_in = cfg.o_dim + (cfg.mlp_v[-1] if cfg.fusion == "product" else 0)
        self.targ_head = make_mlp([head_in, cfg.targ_hidden, 2], last_act=False)
        self.src_head = SourceHead(cfg) if cfg.source_head else None

    def source_logits(self, o_I: torch.Tensor, o_V: torch.Tensor) -> torch.Tensor | None:
        return self.src_head(o_I, o_V) if self.src_head is not None else None  # (P, S)

    def target_logits(self, o_I: torch.Tensor, o_V: torch.Tensor) -> torch.Tensor:
        parts = [o_I, o_V, o_I * o_V] if self.cfg.fusion == "product" else [o_I, o_V]  # product: "does it match"
        return self.targ_head(torch.cat(parts, dim=-1))  # (P, 2)

    def forward(self, batch: Batch) -> Output:
        o_I, o_V, named = self.backbone.encode(batch)  # (P, d_I), (P, d_V), (U, S) or None
        logits = self.target_logits(o_I, o_V)  # (P, 2)
        src_logits = self.source_logits(o_I, o_V)  # (P, S)
        out = Output(
            y_targ=logits.softmax(-1)[:, 1],
            y_src=src_logits.softmax(-1) if src_logits is not None else None,
            y_sim=similarity(o_I, o_V),  # for top-1 by similarity matching, as the paper reports it
            y_named_src=named_source_probs(named, batch),
        )
        if batch.has_labels:
            add_recipe_loss(out, logits, src_logits, named, batch, self.cfg)
        return out
