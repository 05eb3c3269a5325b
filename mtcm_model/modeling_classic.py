"""Classic: the similarity-based baseline of the appendix (Yu et al. / Hatori et al. style).

g1 (text) and g2 (visual) networks, cosine similarity f, hinge loss
J_sim = sum_i max(0, l_M + f(g1(i), g2(j)) - f(g1(i), g2(i))) + max(0, l_M + f(g1(k), g2(i)) - f(g1(i), g2(i))),
j, k random other candidates of the same image. Top-1 is the candidate of highest similarity;
the likelihood reported per pair is (1 + f) / 2. With ``source_head`` it is "Classic + Source".
"""

from __future__ import annotations

from typing import ClassVar

from torch.nn import functional as F

from mtcm_model.batch import Batch
from mtcm_model.configuration_classic import ClassicConfig
from mtcm_model.modeling_common import (
    Backbone,
    Output,
    SourceHead,
    TargetSourceModel,
    add_named_source_loss,
    add_source_loss,
    named_source_probs,
)


class Classic(TargetSourceModel):
    """Cosine similarity of g1(text) and g2(visual), trained with the hinge loss J_sim."""

    pair_sampling: ClassVar[str] = "triplets"

    def __init__(self, cfg: ClassicConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = Backbone(cfg)  # mlp_i is g1, mlp_v is g2
        self.src_head = SourceHead(cfg) if cfg.source_head else None

    def forward(self, batch: Batch) -> Output:
        g1, g2, named = self.backbone.encode(batch)  # (P, d), (P, d), (U, S) or None
        f = F.cosine_similarity(g1, g2, dim=-1)  # (P,)
        src_logits = self.src_head(g1, g2) if self.src_head is not None else None  # (P, S)
        out = Output(
            y_targ=(1 + f) / 2,
            y_src=src_logits.softmax(-1) if src_logits is not None else None,
            y_sim=f,
            y_named_src=named_source_probs(named, batch),
        )

        if batch.triplets is not None:
            t = batch.triplets  # (H, 3): pair index of (i, i), (i, j), (k, i); -1 when no k
            pos, neg_v, neg_t = f[t[:, 0]], f[t[:, 1]], f[t[:, 2].clamp(min=0)]
            has_k = (t[:, 2] >= 0).float()
            m = self.cfg.margin
            j_sim = (F.relu(m + neg_v - pos) + has_k * F.relu(m + neg_t - pos)).mean()
            out.losses["J_sim"] = j_sim.detach()
            loss = add_named_source_loss(out, j_sim, named, batch, self.cfg.lambda2)
            add_source_loss(out, loss, src_logits, batch, self.cfg)
        return out
