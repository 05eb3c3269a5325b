"""Building blocks shared by MTCM, MTCM-GAN and Classic: MLPs, the Bi-LSTM text encoder, MLP-V, MLP-S,
and the base class that gives every model its optimisers and its training step."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

import torch
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence

from mtcm_model.batch import Batch
from mtcm_model.configuration_mtcm import MTCMConfig
from mtcm_model.configuration_train import TrainConfig


def make_mlp(
    dims: list[int] | tuple[int, ...], *, norm: bool = True, last_act: bool = True, dropout: float = 0.0
) -> nn.Sequential:
    """Linear layers dims[0] -> dims[1] -> ...; BN + ReLU after each (after the last if last_act)."""
    layers: list[nn.Module] = []
    for k in range(len(dims) - 1):
        layers.append(nn.Linear(dims[k], dims[k + 1]))
        is_last = k == len(dims) - 2
        if not is_last or last_act:
            if norm:
                layers.append(nn.BatchNorm1d(dims[k + 1]))
            layers.append(nn.ReLU(inplace=True))
            if dropout > 0:
                layers.append(nn.Dropout(dropout))
    return nn.Sequential(*layers)


def token_features(
    encoder: nn.Module, input_ids: torch.Tensor, attention_mask: torch.Tensor, layer: str
) -> torch.Tensor:
    """Sub-word features of a Hugging Face encoder, (U, T, D): contextual outputs or the input-embedding table."""
    if layer == "embeddings":
        return encoder.get_input_embeddings()(input_ids)
    return encoder(input_ids=input_ids, attention_mask=attention_mask).last_hidden_state


@dataclass
class Output:
    """What every model returns: likelihoods per pair and, with labels, the loss and its parts."""

    y_targ: torch.Tensor  # (P,) likelihood that the pair's candidate is the target
    y_src: torch.Tensor | None = None  # (P, S) source probabilities
    y_sim: torch.Tensor | None = None  # (P,) cosine(o_I, o_V): similarity matching (paper Fig. 3, top-1)
    y_named_src: torch.Tensor | None = None  # (P, S) the source the instruction's words name (its pairs alike)
    attended: torch.Tensor | None = None  # (P,) mtcm-ctx: position (among its instruction's pairs) of the
    # other candidate this pair's region attended to most in the last layer, -1 when alone
    attention: torch.Tensor | None = None  # (P,) that attention weight (heads averaged)
    landmark: torch.Tensor | None = None  # (P,) mtcm-ctx's relationship module: position of the neighbour
    # that matched the words about a landmark best, -1 when alone
    landmark_vote: torch.Tensor | None = None  # (P,) what that match added to the target logit
    loss: torch.Tensor | None = None  # scalar, the loss to minimise (J_D for MTCM-GAN)
    losses: dict[str, torch.Tensor] = field(default_factory=dict)  # named parts, detached scalars, for logging


class TokenInputs(nn.Module):
    """The token sequence a text mode gives, (U, T, D): a learned word embedding of ``tokens``; with
    ``text_finetune`` the sub-word ids run through ``self.bert`` (a Hugging Face encoder handed in with
    ``attach_bert``, trained with the rest); else the cached sub-word features ``text``."""

    def __init__(self, cfg) -> None:
        super().__init__()
        self.cfg = cfg
        self.word_mode = cfg.text_mode == "word"
        self.bert: nn.Module | None = None
        self.in_dim = cfg.word_dim if self.word_mode else cfg.text_dim
        if self.word_mode:
            self.embed = nn.Embedding(cfg.vocab_size, cfg.word_dim, padding_idx=0)

    def attach_bert(self, bert: nn.Module) -> None:
        """Register the sub-word encoder to fine-tune (its weights become part of the model)."""
        self.bert = bert

    def inputs(self, batch: Batch) -> torch.Tensor:
        if self.word_mode:
            return self.embed(_required(batch.tokens, "tokens"))  # (U, T, word_dim)
        if self.cfg.text_finetune:
            if self.bert is None:
                raise RuntimeError("text_finetune: attach_bert() before forward")
            return token_features(
                self.bert,
                _required(batch.input_ids, "input_ids"),
                _required(batch.attention_mask, "attention_mask"),
                self.cfg.text_layer,
            )  # (U, T, D)
        return _required(batch.text, "text")  # (U, T, D) cached features


class TextEncoder(TokenInputs):
    """x_ins -> multi-layer Bi-LSTM -> final forward and backward states, (U, 2 * lstm_hidden)."""

    def __init__(self, cfg: MTCMConfig) -> None:
        super().__init__(cfg)
        self.lstm = nn.LSTM(
            self.in_dim, cfg.lstm_hidden, num_layers=cfg.lstm_layers, batch_first=True, bidirectional=True
        )
        self.out_dim = 2 * cfg.lstm_hidden

    def forward(self, batch: Batch, x: torch.Tensor | None = None) -> torch.Tensor:
        x = self.inputs(batch) if x is None else x
        lengths = batch.text_len.clamp(min=1).cpu()
        packed = pack_padded_sequence(x, lengths, batch_first=True, enforce_sorted=False)
        _, (h_n, _) = self.lstm(packed)  # h_n: (layers * 2, U, H)
        return torch.cat([h_n[-2], h_n[-1]], dim=-1)  # (U, 2H)


def _required(t: torch.Tensor | None, name: str) -> torch.Tensor:
    if t is None:
        raise ValueError(f"this model's text mode reads batch.{name}, which is not set")
    return t


class NamedSourceHead(nn.Module):
    """The source the words name, read from the words alone: attention pooling over the token
    features, then an MLP -> source logits per instruction (U, S).

    Trained on the target's source, it is sure only when the instruction names one ("from the
    upper left box"); triage compares it with where the top candidate lies (``wrong_source``).
    """

    def __init__(self, in_dim: int, n_sources: int, hidden: int = 128) -> None:
        super().__init__()
        self.score = nn.Linear(in_dim, 1)
        self.mlp = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, n_sources))

    def forward(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        real = torch.arange(x.shape[1], device=x.device)[None] < lengths.to(x.device).clamp(min=1)[:, None]
        w = self.score(x).squeeze(-1).masked_fill(~real, -torch.inf).softmax(-1)  # (U, T)
        return self.mlp((w[..., None] * x).sum(1))  # (U, S)


def named_source_loss(logits: torch.Tensor, batch: Batch) -> torch.Tensor | None:
    """Cross-entropy of the named-source head (U, S) on each instruction's target source (when known)."""
    if batch.y_src is None:
        return None
    y = torch.full((logits.shape[0],), -1, dtype=batch.y_src.dtype, device=batch.y_src.device)
    y = y.scatter_reduce(0, batch.pair_text, batch.y_src, reduce="amax")  # Classic's (k, i) pairs carry -1
    keep = y >= 0
    if not bool(keep.any()):
        return logits.sum() * 0.0
    return nn.functional.cross_entropy(logits[keep], y[keep])


def named_source_probs(logits: torch.Tensor | None, batch: Batch) -> torch.Tensor | None:
    """The named-source distribution per pair, (P, S): the same for all pairs of an instruction."""
    return logits.softmax(-1)[batch.pair_text] if logits is not None else None


def add_named_source_loss(
    out: Output, loss: torch.Tensor, logits: torch.Tensor | None, batch: Batch, w: float
) -> torch.Tensor:
    """``loss`` + ``w`` * the named-source loss (recorded as J_named), with a named-source head."""
    j = named_source_loss(logits, batch) if logits is not None else None
    if j is None:
        return loss
    out.losses["J_named"] = j.detach()
    return loss + w * j


class Backbone(nn.Module):
    """Text encoder + MLP-I -> o_I per instruction; MLP-V on (CNN features, x_rel) -> o_V per pair;
    with ``named_source`` also the named-source head on the token features."""

    def __init__(self, cfg: MTCMConfig) -> None:
        super().__init__()
        self.text = TextEncoder(cfg)
        self.mlp_i = make_mlp([self.text.out_dim, *cfg.mlp_i], dropout=cfg.dropout)
        self.mlp_v = make_mlp([cfg.img_dim + cfg.rel_dim, *cfg.mlp_v], dropout=cfg.dropout)
        self.named_src = NamedSourceHead(self.text.in_dim, cfg.n_sources) if cfg.named_source else None

    def visual(self, batch: Batch) -> torch.Tensor:
        return self.mlp_v(torch.cat([batch.img, batch.rel], dim=-1))  # (P, d_V)

    def encode(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """(o_I per pair, o_V per pair, named-source logits per instruction or None)."""
        x = self.text.inputs(batch)  # (U, T, D)
        o_text = self.mlp_i(self.text(batch, x))  # (U, d_I)
        # each pair's o_I as a one-hot product, not an index: its backward is a matmul, deterministic
        # on CPU, where the backward of indexing accumulates repeated rows in a thread-dependent order
        pick = nn.functional.one_hot(batch.pair_text, o_text.shape[0]).to(o_text.dtype)  # (P, U)
        named = self.named_src(x, batch.text_len) if self.named_src is not None else None
        return pick @ o_text, self.visual(batch), named  # (P, d_I), (P, d_V), (U, S)

    def forward(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        o_I, o_V, _ = self.encode(batch)
        return o_I, o_V


class SourceHead(nn.Module):
    """MLP-S: (o_V, o_I) -> source logits; softmax gives y_src."""

    def __init__(self, cfg: MTCMConfig) -> None:
        super().__init__()
        self.mlp_s = nn.Sequential(
            make_mlp([cfg.o_dim, *cfg.mlp_s], norm=False), nn.Linear(cfg.mlp_s[-1], cfg.n_sources)
        )

    def forward(self, o_I: torch.Tensor, o_V: torch.Tensor) -> torch.Tensor:
        return self.mlp_s(torch.cat([o_V, o_I], dim=-1))  # (P, S)


def source_loss(logits: torch.Tensor, batch: Batch) -> torch.Tensor | None:
    """J_src: cross-entropy on pairs whose instruction has a known source (y_src >= 0)."""
    y = batch.y_src
    if y is None:
        return None
    keep = y >= 0
    if not bool(keep.any()):
        return logits.sum() * 0.0
    return nn.functional.cross_entropy(logits[keep], y[keep])


def pair_slots(pair_text: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(pairs per instruction (U,), each pair's position among its instruction's pairs (P,)), in batch order."""
    counts = torch.bincount(pair_text)  # (U,)
    starts = torch.cumsum(counts, 0) - counts
    order = torch.argsort(pair_text, stable=True)
    slot = torch.empty_like(pair_text)
    slot[order] = torch.arange(len(pair_text), device=pair_text.device) - starts[pair_text[order]]
    return counts, slot


def listwise_loss(score: torch.Tensor, batch: Batch, *, none: bool = False) -> torch.Tensor | None:
    """J_list: cross-entropy of the target among its instruction's pairs, softmax over ``score`` (P,).

    Each instruction with a target in the batch is one k-way choice among its candidates (all of
    them with ``negatives="all"``); it pushes the target above its look-alikes. With ``none`` the
    choice also holds "none of these" at logit 0 (a region-wise likelihood of 0.5): a target must beat
    it, and an instruction without a target in the batch (absent, or a copy with its target removed)
    chooses it, so the likelihoods learn "nothing fits" as well as "this one fits best". None without labels.
    """
    if batch.y_targ is None:
        return None
    u = batch.pair_text  # (P,) instruction of each pair
    counts, slot = pair_slots(u)
    table = torch.full((len(counts), int(counts.max()) + none), -torch.inf, device=score.device, dtype=score.dtype)
    table = table.index_put((u, slot), score)  # (U, K), -inf padded: no float atomics, so deterministic
    if none:
        table[:, -1] = 0.0  # "none of these"
    lse = torch.logsumexp(table, dim=1)  # (U,)

    pos = batch.y_targ == 1
    if none:  # every instruction is one choice: its target's score, or 0 for "none"
        chosen = torch.zeros(len(counts), device=score.device, dtype=score.dtype).index_put((u[pos],), score[pos])
        return (lse - chosen).mean()
    if not bool(pos.any()):
        return score.sum() * 0.0
    return (lse[u[pos]] - score[pos]).mean()


def similarity(o_I: torch.Tensor, o_V: torch.Tensor) -> torch.Tensor | None:
    """cos(o_I, o_V) per pair, (P,), when both have the same width (None otherwise)."""
    if o_I.shape[-1] != o_V.shape[-1]:
        return None
    return nn.functional.cosine_similarity(o_I, o_V, dim=-1)


def add_source_loss(
    out: Output, loss: torch.Tensor, src_logits: torch.Tensor | None, batch: Batch, cfg: MTCMConfig
) -> Output:
    """Add lambda2 * J_src (with a source head and labels), set the total loss and record its parts."""
    j_src = source_loss(src_logits, batch) if src_logits is not None else None
    if j_src is not None:
        loss = loss + cfg.lambda2 * j_src
        out.losses["J_src"] = j_src.detach()
    out.loss = loss
    out.losses["loss"] = loss.detach()
    return out


def add_recipe_loss(
    out: Output,
    logits: torch.Tensor,
    src_logits: torch.Tensor | None,
    named: torch.Tensor | None,
    batch: Batch,
    cfg,
) -> Output:
    """lambda1 J_targ (+ lambda_list J_list, the target against its look-alikes) + lambda2 (J_named + J_src),
    from a model's 2-way target logits (P, 2), source logits and named-source logits; the parts recorded."""
    j_targ = nn.functional.cross_entropy(logits, batch.y_targ)
    out.losses["J_targ"] = j_targ.detach()
    loss = cfg.lambda1 * j_targ
    if cfg.lambda_list > 0:
        j_list = listwise_loss(logits[:, 1] - logits[:, 0], batch, none=cfg.list_none)
        out.losses["J_list"] = j_list.detach()
        loss = loss + cfg.lambda_list * j_list
    loss = add_named_source_loss(out, loss, named, batch, cfg.lambda2)
    return add_source_loss(out, loss, src_logits, batch, cfg)


Forward = Callable[..., Output]  # the model itself, or its DistributedDataParallel wrapper


class TargetSourceModel(nn.Module):
    """Base of every model: ``forward(batch) -> Output``, its optimisers and its training step."""

    pair_sampling: ClassVar[str] = "pairs"  # "pairs": (i, i) + gamma (i, j); "triplets": also (k, i) (Classic)
    ddp_find_unused_parameters: ClassVar[bool] = False  # some parameters sit out a phase (MTCM-GAN)

    def attach_text_encoder(self, bert: nn.Module) -> None:
        """Hand in the Hugging Face encoder to fine-tune (``text_finetune``)."""
        self.backbone.text.attach_bert(bert)

    def configure_optimizers(self, train: TrainConfig) -> dict[str, torch.optim.Optimizer]:
        """One Adam over all parameters (Table I); a fine-tuned text encoder at its own ``text_lr``."""
        return {"model": torch.optim.Adam(param_groups(self, train.lr, train.text_lr), betas=train.betas)}

    def training_step(
        self, forward: Forward, batch: Batch, optimizers: dict[str, torch.optim.Optimizer]
    ) -> dict[str, torch.Tensor]:
        """One optimisation step on a labelled batch; returns the detached loss parts."""
        opt = optimizers["model"]
        opt.zero_grad(set_to_none=True)
        out = forward(batch)
        out.loss.backward()
        opt.step()
        return out.losses


def param_groups(module: nn.Module, lr: float, text_lr: float) -> list[dict]:
    """``module``'s parameters as Adam groups: those of an attached text encoder (``bert``, fine-tuned) at
    ``text_lr``, the rest at ``lr`` (a group only where it has parameters)."""
    named = list(module.named_parameters())
    text = [p for n, p in named if ".bert." in f".{n}"]
    rest = [p for n, p in named if ".bert." not in f".{n}"]
    return [g for g in ({"params": rest, "lr": lr}, {"params": text, "lr": text_lr}) if g["params"]]
