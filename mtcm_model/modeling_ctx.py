"""mtcm-ctx: one transformer encoder per instruction over its tokens and every candidate region of the scene.

MTCM scores each (instruction, candidate) pair on its own, so "the red can next to the cup", "the
leftmost ball" or "the larger box" are out of its reach. Here the candidate regions attend to each
other and to the words: a region-wise target likelihood and a source distribution per candidate,
trained with MTCM's J_targ (+ J_list) + J_src. A batch must hold every candidate of each instruction's
scene (``pair_sampling = "scene"``); regions carry no order embedding, so the output of a candidate does
not depend on where it sits in the batch.
"""

from __future__ import annotations

import math
from typing import ClassVar, Final, NamedTuple

import torch
from torch import nn

from mtcm_model.batch import Batch
from mtcm_model.configuration_ctx import NEAREST, MTCMCtxConfig
from mtcm_model.modeling_common import (
    NamedSourceHead,
    Output,
    TargetSourceModel,
    TokenInputs,
    add_recipe_loss,
    named_source_probs,
    pair_slots,
)

TOKEN, REGION = 0, 1  # type embeddings


class Scene(NamedTuple):
    """What the heads need of an instruction's scene besides the region states."""

    slot: torch.Tensor  # (P,) each pair's place among its instruction's regions
    boxes: torch.Tensor  # (U, K, 4) x_rel's box of each region
    pad: torch.Tensor  # (U, K) padded regions
    text: torch.Tensor  # (U, D) or (U, SUPERLATIVES, D): what the superlative module reads of the words


class ContextLayer(nn.Module):
    """Pre-norm self-attention + feed-forward; returns the head-averaged attention when asked."""

    def __init__(self, d: int, heads: int, ff: int, dropout: float) -> None:
        super().__init__()
        self.ln1 = nn.LayerNorm(d)
        self.attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.ln2 = nn.LayerNorm(d)
        self.ff = nn.Sequential(nn.Linear(d, ff), nn.GELU(), nn.Dropout(dropout), nn.Linear(ff, d))
        self.drop = nn.Dropout(dropout)

    def forward(
        self, x: torch.Tensor, pad: torch.Tensor, bias: torch.Tensor, need_weights: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        h = self.ln1(x)
        mask = bias.masked_fill(pad[:, None, None, :], -torch.inf).flatten(0, 1)  # (U * heads, L, L)
        a, w = self.attn(h, h, h, attn_mask=mask, need_weights=need_weights)  # w: (U, L, L)
        x = x + self.drop(a)
        return x + self.drop(self.ff(self.ln2(x))), w


GEOMETRY_DIM: Final = 5 + NEAREST  # + whether j is i's 1st / 2nd / 3rd nearest other region (one-hot)


def pair_geometry(rel: torch.Tensor, pad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Geometry of region j seen from region i, from x_rel's box (x, y, w, h) / image size (``pad``:
    (U, K) padded regions, never near).

    Returns (U, K, K, GEOMETRY_DIM) features: centre offsets, their distance, log width and height
    ratios, and whether j is i's first, second or third nearest other region; and (U, K, NEAREST) the
    index of i's r-th nearest other region with (U, K, NEAREST) whether there is one."""
    x, y, w, h = rel[..., 0], rel[..., 1], rel[..., 2].clamp(min=1e-4), rel[..., 3].clamp(min=1e-4)
    cx, cy = x + w / 2, y + h / 2
    dx = cx[:, None, :] - cx[:, :, None]
    dy = cy[:, None, :] - cy[:, :, None]
    dist = torch.sqrt(dx * dx + dy * dy + 1e-8)
    lw = torch.log(w[:, None, :] / w[:, :, None])
    lh = torch.log(h[:, None, :] / h[:, :, None])
    K = rel.shape[1]
    away = dist.masked_fill(torch.eye(K, dtype=torch.bool, device=rel.device)[None] | pad[:, None, :], torch.inf)
    order = away.argsort(dim=-1, stable=True)  # (U, K, K): i's other regions, nearest first
    rank = order.argsort(dim=-1, stable=True)  # (U, K, K): j's rank from i
    near = [((rank == r) & torch.isfinite(away)).to(rel.dtype) for r in range(NEAREST)]
    nearest = nn.functional.pad(order, (0, max(0, NEAREST - K)))[..., :NEAREST]  # (U, K, NEAREST)
    found = torch.isfinite(away.gather(-1, nearest.clamp(max=K - 1))) & (torch.arange(NEAREST, device=rel.device) < K)
    return torch.stack([dx, dy, dist, lw, lh, *near], dim=-1), nearest, found


def sinusoid(n: int, d: int, device: torch.device) -> torch.Tensor:
    """(n, d) fixed position codes for the tokens (no length limit)."""
    pos = torch.arange(n, device=device, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, d, 2, device=device, dtype=torch.float32) * (-math.log(10000.0) / d))
    pe = torch.zeros(n, d, device=device)
    pe[:, 0::2] = torch.sin(pos * freq)
    pe[:, 1::2] = torch.cos(pos * freq)[:, : d // 2]
    return pe


class RelationModule(nn.Module):
    """MAttNet's relationship module (Yu et al., CVPR 2018), on the nearest other regions.

    The words attend to what they say about a landmark ("next to the blue cup"): a learned word
    attention pools the token features into a phrase embedding q. Each of a candidate's ``n``
    nearest other regions (its final state from the context encoder, which has read the words,
    and the pair geometry from the candidate) is matched with q; the candidate's relation score is the best match, times a gate read from the
    words (how much this instruction is about a landmark at all). A candidate alone scores 0.
    """

    def __init__(self, text_dim: int, region_dim: int, d: int) -> None:
        super().__init__()
        self.word_attn = nn.Linear(text_dim, 1)
        self.query = nn.Sequential(nn.Linear(text_dim, d), nn.GELU(), nn.Linear(d, d))
        self.value = nn.Sequential(nn.Linear(region_dim + GEOMETRY_DIM, d), nn.GELU(), nn.Linear(d, d))
        self.gate = nn.Linear(text_dim, 1)
        self.scale = d**-0.5

    def forward(
        self,
        x: torch.Tensor,
        tok_pad: torch.Tensor,
        mean: torch.Tensor,
        nb: torch.Tensor,
        geo: torch.Tensor,
        found: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """x (U, T, D) tokens, tok_pad (U, T), mean (U, D) their mean; nb (U, K, n, F) neighbours, geo
        (U, K, n, G), found (U, K, n) -> (U, K) relation scores and (U, K) which of the n neighbours
        matched best (-1: none)."""
        a = self.word_attn(x).squeeze(-1).masked_fill(tok_pad, -torch.inf).softmax(-1)  # (U, T)
        phrase = (a[..., None] * x).sum(1)  # (U, D)
        q = self.query(phrase)  # (U, d)
        v = self.value(torch.cat([nb, geo], dim=-1))  # (U, K, n, d)
        match = (v * q[:, None, None, :]).sum(-1) * self.scale  # (U, K, n)
        best, which = match.masked_fill(~found, -torch.inf).max(-1)  # (U, K)
        alone = ~found.any(-1)
        best = torch.where(alone, torch.zeros_like(best), best)
        return torch.sigmoid(self.gate(mean)) * best, which.masked_fill(alone, -1)  # (U, 1) * (U, K)


SUPERLATIVES: Final = 6  # fitting others to the left, right, above, below; larger, smaller
# with ``words``, the six weights are scaled by this, so that under Adam they move this much faster: at 1 they stayed
# under 1 after the preset's 6 epochs on WRS (ordinals 70 % top-1, 79 % split between two look-alikes; at 5: 79 %
# and 49 %; one seed, held-out images, bench/RESULTS.md as of 91453fd); at 20 the calibration split's sets grew and relations lost
# 17 points of top-1 (one seed, bench/RESULTS.md as of 91453fd)
WORDS_GAIN: Final = 5.0


class SuperlativeModule(nn.Module):
    """ "The leftmost ball", "the larger box": how many other regions that fit the words lie to a
    candidate's left / right / above / below or are larger / smaller, weighed by the words.

    "Fit the words" is the target head's own first reading (sigmoid of its logit margin, detached, so
    this module cannot bend it); the comparisons are soft (sigmoid of the centre offset / 0.02 image
    widths, of the log area ratio / 0.1). Per instruction six weights (zero at the start) turn the six
    counts into a score: "leftmost" learns a large negative weight on "fitting others to my left". They
    are read from the mean token feature, or with ``words`` each from a phrase of its own that a learned
    word attention pools from the tokens (as the relationship module reads its landmark; uniform at the
    start, so it begins as the mean): in the mean, "leftmost" and "rightmost" are one token of ten apart,
    and one shared phrase settles on the size words ("the big mug"), which are more common (these weights
    are scaled by WORDS_GAIN). The location module of MAttNet compares a candidate with the same-category
    objects around it; here the learned reading of the words stands in for "same category".
    """

    def __init__(self, text_dim: int, words: bool = False) -> None:
        super().__init__()
        self.word_attn = nn.Linear(text_dim, SUPERLATIVES) if words else None  # one word attention per count
        if self.word_attn is not None:
            nn.init.zeros_(self.word_attn.weight)
            nn.init.zeros_(self.word_attn.bias)
        self.weights = nn.Linear(text_dim, SUPERLATIVES)
        nn.init.zeros_(self.weights.weight)
        nn.init.zeros_(self.weights.bias)

    def phrase(self, x: torch.Tensor, tok_pad: torch.Tensor, mean: torch.Tensor) -> torch.Tensor:
        """x (U, T, D) tokens, tok_pad (U, T), mean (U, D) their mean -> what the weights read: (U, D), or
        with ``words`` (U, SUPERLATIVES, D), a phrase per count."""
        if self.word_attn is None:
            return mean
        a = self.word_attn(x).masked_fill(tok_pad[..., None], -torch.inf).softmax(1)  # (U, T, SUPERLATIVES)
        return torch.einsum("utk,utd->ukd", a, x)

    def forward(self, text: torch.Tensor, fit: torch.Tensor, boxes: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        """text from ``phrase`` ((U, D), or with ``words`` (U, SUPERLATIVES, D)), fit (U, K) in [0, 1], boxes
        (U, K, 4), pad (U, K) -> (U, K)."""
        x, y, w, h = boxes.unbind(-1)
        cx, cy = x + w / 2, y + h / 2
        area = torch.log(w.clamp(min=1e-4) * h.clamp(min=1e-4))
        left = torch.sigmoid((cx[:, :, None] - cx[:, None, :]) / 0.02)  # (U, K, K): j is left of i
        above = torch.sigmoid((cy[:, :, None] - cy[:, None, :]) / 0.02)
        larger = torch.sigmoid((area[:, None, :] - area[:, :, None]) / 0.1)
        K = fit.shape[1]
        others = fit.masked_fill(pad, 0)[:, None, :] * (1 - torch.eye(K, device=fit.device))  # (U, K, K)
        counts = torch.stack(
            [(others * c).sum(-1) for c in (left, 1 - left, above, 1 - above, larger, 1 - larger)], dim=-1
        )  # (U, K, 6)
        if self.word_attn is not None:  # a phrase per count: each weight reads its own
            weights = WORDS_GAIN * ((text * self.weights.weight).sum(-1) + self.weights.bias)  # (U, SUPERLATIVES)
        else:
            weights = self.weights(text)
        return (counts * weights[:, None, :]).sum(-1)  # (U, K)


class MTCMCtx(TargetSourceModel):
    """[tokens; regions] -> ``n_layers`` of self-attention -> per region: target logits (2) and source logits (S)."""

    pair_sampling: ClassVar[str] = "scene"  # every candidate of the scene is a pair of each instruction

    def __init__(self, cfg: MTCMCtxConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.text = TokenInputs(cfg)
        self.text_proj = nn.Sequential(nn.Linear(self.text.in_dim, d), nn.LayerNorm(d))
        self.img_proj = nn.Sequential(nn.Linear(cfg.img_dim, d), nn.LayerNorm(d))
        self.rel_proj = nn.Sequential(nn.Linear(cfg.rel_dim, d), nn.GELU(), nn.Linear(d, d))  # where it lies
        self.type_embed = nn.Embedding(2, d)
        # "next to the cup": MAttNet's relationship module (Yu et al. 2018) over the nearest other regions
        self.relation = RelationModule(self.text.in_dim, d, d) if cfg.neighbours else None
        self.superlative = SuperlativeModule(self.text.in_dim, cfg.superlative_words) if cfg.superlatives else None
        # region-to-region attention bias per head from their relative geometry ("next to", "leftmost", "larger")
        self.geometry_bias = nn.Sequential(nn.Linear(GEOMETRY_DIM, 32), nn.GELU(), nn.Linear(32, cfg.n_heads))
        self.layers = nn.ModuleList(ContextLayer(d, cfg.n_heads, cfg.ff_dim, cfg.dropout) for _ in range(cfg.n_layers))
        self.norm = nn.LayerNorm(d)
        self.targ_head = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, 2))
        self.src_head = nn.Linear(d, cfg.n_sources) if cfg.source_head else None
        self.register_buffer("steps_done", torch.zeros((), dtype=torch.long))  # optimisation steps taken
        self.named_src = NamedSourceHead(self.text.in_dim, cfg.n_sources) if cfg.named_source else None

    def attach_text_encoder(self, bert: nn.Module) -> None:
        self.text.attach_bert(bert)

    def training_step(self, forward, batch: Batch, optimizers: dict[str, torch.optim.Optimizer]):
        """Adam with a linear learning-rate warm-up over ``warmup_steps`` and gradients clipped at
        norm ``clip_norm``, the usual guards of a transformer trained from scratch (the step count is
        a buffer, so ``--resume`` continues the warm-up where it stopped)."""
        opt = optimizers["model"]
        scale = min(1.0, float(self.steps_done + 1) / self.cfg.warmup_steps) if self.cfg.warmup_steps else 1.0
        for g in opt.param_groups:
            g.setdefault("base_lr", g["lr"])
            g["lr"] = g["base_lr"] * scale
        opt.zero_grad(set_to_none=True)
        out = forward(batch)
        out.loss.backward()
        if self.cfg.clip_norm > 0:
            nn.utils.clip_grad_norm_(self.parameters(), self.cfg.clip_norm)
        opt.step()
        self.steps_done += 1
        return out.losses

    def encode(self, batch: Batch):
        """(region states per pair (P, d), region-to-region attention per pair (P, K), named-source
        logits per instruction (U, S) or None, relation score per pair (P,) or None, the Scene)."""
        x = self.text.inputs(batch)  # (U, T, D_text)
        named = self.named_src(x, batch.text_len) if self.named_src is not None else None
        U, T = x.shape[:2]
        dev = x.device
        tok = self.text_proj(x) + sinusoid(T, self.cfg.d_model, dev) + self.type_embed.weight[TOKEN]  # (U, T, d)
        tok_pad = torch.arange(T, device=dev)[None] >= batch.text_len.to(dev)[:, None]  # (U, T)

        counts, slot = pair_slots(batch.pair_text)  # (U,), (P,)
        K = int(counts.max())
        reg = self.img_proj(batch.img) + self.rel_proj(batch.rel) + self.type_embed.weight[REGION]  # (P, d)
        table = reg.new_zeros(U, K, reg.shape[-1]).index_put((batch.pair_text, slot), reg)  # (U, K, d)
        reg_pad = torch.arange(K, device=dev)[None] >= counts[:, None]  # (U, K)

        boxes = batch.rel.new_zeros(U, K, 4).index_put((batch.pair_text, slot), batch.rel[:, :4])  # (U, K, 4)
        geometry, nearest, found = pair_geometry(boxes, reg_pad)
        geo = self.geometry_bias(geometry).permute(0, 3, 1, 2)  # (U, heads, K, K)
        bias = nn.functional.pad(geo, (T, 0, T, 0))  # no bias to or from the tokens: (U, heads, L, L)
        h = torch.cat([tok, table], dim=1)  # (U, T + K, d)
        pad = torch.cat([tok_pad, reg_pad], dim=1)
        w = None
        for i, layer in enumerate(self.layers):
            h, w = layer(h, pad, bias, need_weights=i == len(self.layers) - 1)
        h = self.norm(h)
        mean = x.masked_fill(tok_pad[..., None], 0).sum(1) / (~tok_pad).sum(1, keepdim=True).clamp(min=1)  # (U, D)
        relation = landmark = None
        if self.relation is not None:  # the second hop: what each neighbour's state says about the landmark words
            idx = nearest[..., : self.cfg.neighbours]  # (U, K, n)
            nb = h[:, T:][torch.arange(U, device=dev)[:, None, None], idx]  # (U, K, n, d)
            geo_nb = geometry.gather(2, idx[..., None].expand(-1, -1, -1, geometry.shape[-1]))  # (U, K, n, G)
            relation, which = self.relation(x, tok_pad, mean, nb, geo_nb, found[..., : self.cfg.neighbours])  # (U, K)
            landmark = torch.where(which >= 0, idx.gather(-1, which.clamp(min=0)[..., None])[..., 0], which)
        u = batch.pair_text
        region_attn = w[:, T:, T:][u, slot]  # (P, K): from each pair's region to the scene's regions
        rel = (relation[u, slot], landmark[u, slot]) if relation is not None else None  # (P,), (P,)
        words = self.superlative.phrase(x, tok_pad, mean) if self.superlative is not None else mean
        scene = Scene(slot, boxes, reg_pad, words)
        return h[:, T:][u, slot], region_attn, named, rel, scene

    def forward(self, batch: Batch) -> Output:
        h, attn, named, rel, scene = self.encode(batch)
        slot, u = scene.slot, batch.pair_text
        logits = self.targ_head(h)  # (P, 2)
        vote = torch.zeros_like(logits[:, 1])  # the modules vote for "likely"
        if self.superlative is not None:
            fit = torch.sigmoid(logits[:, 1] - logits[:, 0]).detach()
            fit = fit.new_zeros(scene.pad.shape).index_put((u, slot), fit)  # (U, K)
            vote = vote + self.superlative(scene.text, fit, scene.boxes, scene.pad)[u, slot]
        if rel is not None:
            vote = vote + rel[0]
        logits = logits + torch.stack([torch.zeros_like(vote), vote], dim=-1)
        src_logits = self.src_head(h) if self.src_head is not None else None  # (P, S)
        others = attn.scatter(1, slot[:, None], -1.0)  # not itself; padded regions have weight 0
        weight, attended = others.max(dim=1)
        alone = weight <= 0  # no other candidate: only padded slots (weight 0) and itself (-1) are left
        out = Output(
            y_targ=logits.softmax(-1)[:, 1],
            y_src=src_logits.softmax(-1) if src_logits is not None else None,
            y_named_src=named_source_probs(named, batch),
            attended=torch.where(alone, torch.full_like(attended, -1), attended),
            attention=weight.clamp(min=0).detach(),
            landmark=rel[1] if rel is not None else None,
            landmark_vote=rel[0].detach() if rel is not None else None,
        )
        if batch.has_labels:
            add_recipe_loss(out, logits, src_logits, named, batch, self.cfg)
        return out
