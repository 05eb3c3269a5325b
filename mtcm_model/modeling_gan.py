"""MTCM-GAN: latent-space data augmentation and classification at once (paper §IV-D).

The MTCM part (an ``MTCM``: Bi-LSTM, MLP-I, MLP-V, its target head and MLP-S) is trained with J_MTCM
as in MTCM; its pairs x_real = (o_I, o_V) feed the GAN. G(z, o_V) generates fake pairs; D takes real
or fake pairs and outputs p_D(S = real) and the target likelihood p_D(y_targ).
J_D = J_S + lambda * J (J on real pairs, whose labels are known; its gradient also reaches the
MTCM part, unless ``d_trains_mtcm`` is off), J_G = -J_S (non-saturating form). With the recipe's ``lambda_list`` > 0 (demo preset, not
the paper's) J_list ranks each instruction's target above its other candidates on D's likelihoods and
on the MTCM part's: with every other candidate as a negative and only the pairwise J, D learns to call
everything unlikely (12 % top-1 on the PFN-PIC-sized benchmark). Real pairs pass through tanh so that real and
generated features share G's tanh range. At inference the target likelihood comes from D.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import nn
from torch.nn import functional as F
from torch.nn.utils.parametrizations import spectral_norm

from mtcm_model.batch import Batch
from mtcm_model.configuration_gan import MTCMGANConfig
from mtcm_model.configuration_train import TrainConfig
from mtcm_model.modeling_common import (
    Forward,
    Output,
    TargetSourceModel,
    add_named_source_loss,
    add_source_loss,
    listwise_loss,
    make_mlp,
    named_source_probs,
    param_groups,
    similarity,
)
from mtcm_model.modeling_mtcm import MTCM

LEGACY_PREFIXES = ("backbone.", "targ_head.", "src_head.")  # checkpoint format 1 kept the MTCM part at the top
# D's accuracy on the adversarial pairs of a step, beside the loss parts (a name with "/" is not a loss part)
REAL_ACCURACY = "discriminator/real_accuracy"
FAKE_ACCURACY = "discriminator/fake_accuracy"


class Generator(nn.Module):
    """G(z, o_V) -> a fake (o_I, o_V) pair in tanh range."""

    def __init__(self, cfg: MTCMGANConfig) -> None:
        super().__init__()
        self.cfg = cfg
        in_dim = cfg.z_dim + (cfg.mtcm.mlp_v[-1] if cfg.conditioning else 0)  # 1124 in the paper
        self.net = nn.Sequential(make_mlp([in_dim, *cfg.g_hidden]), nn.Linear(cfg.g_hidden[-1], cfg.o_dim), nn.Tanh())

    def forward(self, o_V: torch.Tensor) -> torch.Tensor:
        z = torch.randn(o_V.shape[0], self.cfg.z_dim, device=o_V.device)  # (P, d_z)
        x = torch.cat([z, o_V], dim=-1) if self.cfg.conditioning else z
        return self.net(x)  # (P, dim(o_I) + dim(o_V))


class Discriminator(nn.Module):
    """D(pair) -> logits of real / fake and of unlikely / likely."""

    def __init__(self, cfg: MTCMGANConfig) -> None:
        super().__init__()
        self.split = cfg.mtcm.mlp_i[-1] if cfg.d_fusion == "product" else None  # where o_I ends in a pair
        in_dim = cfg.o_dim + (cfg.mtcm.mlp_v[-1] if self.split else 0)
        self.body = make_mlp([in_dim, *cfg.d_hidden], norm=not cfg.spectral_norm)  # SN-GAN's D has no BN
        self.head_s = nn.Linear(cfg.d_hidden[-1], 2)  # real / fake
        self.head_targ = nn.Linear(cfg.d_hidden[-1], 2)  # unlikely / likely
        if cfg.spectral_norm:
            for m in [*self.body, self.head_s, self.head_targ]:
                if isinstance(m, nn.Linear):
                    spectral_norm(m)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.split:  # d_fusion product: (o_I, o_V, o_I * o_V)
            x = torch.cat([x, x[:, : self.split] * x[:, self.split :]], dim=-1)
        h = self.body(x)
        return self.head_s(h), self.head_targ(h)  # (P, 2), (P, 2)


class MTCMGAN(TargetSourceModel):
    """``forward(batch)`` gives D's likelihoods and J_D; ``forward(batch, phase="g")`` gives J_G."""

    ddp_find_unused_parameters: ClassVar[bool] = True  # G sits out the D phase, the MTCM part the G phase

    def __init__(self, cfg: MTCMGANConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.mtcm = MTCM(cfg.mtcm)
        self.G = Generator(cfg)
        self.D = Discriminator(cfg)

    def attach_text_encoder(self, bert: nn.Module) -> None:
        self.mtcm.attach_text_encoder(bert)

    def _adversarial_index(self, n: int, device) -> torch.Tensor:
        """A random subset of ``adversarial_pairs`` of a step's ``n`` pairs (all of them when fewer)."""
        k = self.cfg.adversarial_pairs
        return torch.arange(n, device=device) if n <= k else torch.randperm(n, device=device)[:k]

    def _adversarial(self, x: torch.Tensor) -> torch.Tensor:
        return x[self._adversarial_index(x.shape[0], x.device)]

    def configure_optimizers(self, train: TrainConfig) -> dict[str, torch.optim.Optimizer]:
        """D's phase steps the MTCM part (its own lr; a fine-tuned text encoder at ``text_lr``) and D; G's phase
        steps G (Table I)."""
        return {
            "d": torch.optim.Adam(
                [
                    *({**g, "betas": train.betas} for g in param_groups(self.mtcm, train.lr, train.text_lr)),
                    {"params": list(self.D.parameters()), "lr": train.gan_lr, "betas": train.gan_betas},
                ]
            ),
            "g": torch.optim.Adam(self.G.parameters(), lr=train.g_lr or train.gan_lr, betas=train.gan_betas),
        }

    def training_step(
        self, forward: Forward, batch: Batch, optimizers: dict[str, torch.optim.Optimizer]
    ) -> dict[str, torch.Tensor]:
        """D phase (J_D + lambda1 J_MTCM + lambda2 J_src), then G phase (J_G)."""
        opt_d, opt_g = optimizers["d"], optimizers["g"]
        opt_d.zero_grad(set_to_none=True)
        out = forward(batch)
        out.loss.backward()
        opt_d.step()
        opt_g.zero_grad(set_to_none=True)
        out_g = forward(batch, phase="g")
        out_g.loss.backward()
        opt_g.step()
        return {**out.losses, **out_g.losses}

    def load_state_dict(self, state_dict: dict[str, Any], strict: bool = True, assign: bool = False):
        """Also reads format-1 checkpoints, which stored the MTCM part's weights without the ``mtcm.`` prefix."""
        state = {self.migrate_key(k): v for k, v in state_dict.items()}
        return super().load_state_dict(state, strict=strict, assign=assign)

    @staticmethod
    def migrate_key(key: str) -> str:
        """A state-dict key as this version names it (format 1 had no ``mtcm.`` prefix)."""
        return f"mtcm.{key}" if key.startswith(LEGACY_PREFIXES) else key

    @torch.no_grad()
    def real_and_generated(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """Every pair's real x = tanh([o_I, o_V]) and a pair G generates for its o_V, (P, dim) each (for the
        Frechet distance between the two)."""
        o_I, o_V, _ = self.mtcm.backbone.encode(batch)
        return torch.tanh(torch.cat([o_I, o_V], dim=-1)), self.G(o_V)

    def forward(self, batch: Batch, phase: str = "d") -> Output:
        if phase == "g":  # J_G = -log D(S = real | G(z, o_V)); D is not stepped on this loss
            o_V = self._adversarial(self.mtcm.backbone.visual(batch).detach())
            s_fake, _ = self.D(self.G(o_V))
            real = torch.ones(s_fake.shape[0], dtype=torch.long, device=s_fake.device)
            j_g = F.cross_entropy(s_fake, real)
            return Output(y_targ=s_fake.softmax(-1)[:, 1], loss=j_g, losses={"J_G": j_g.detach()})
        o_I, o_V, named = self.mtcm.backbone.encode(batch)  # (P, d_I), (P, d_V), (U, S) or None
        x_real = torch.tanh(torch.cat([o_I, o_V], dim=-1))  # (P, dim(o_I) + dim(o_V))
        _, targ_logits = self.D(x_real if self.cfg.d_trains_mtcm else x_real.detach())
        src_logits = self.mtcm.source_logits(o_I, o_V)  # (P, S)
        out = Output(
            y_targ=targ_logits.softmax(-1)[:, 1],
            y_src=src_logits.softmax(-1) if src_logits is not None else None,
            y_sim=similarity(o_I, o_V),
            y_named_src=named_source_probs(named, batch),
        )

        if batch.has_labels:
            pick = self._adversarial_index(o_V.shape[0], o_V.device)
            x_fake = self.G(o_V.detach()[pick]).detach()
            s_fake, _ = self.D(x_fake)
            s_real_d, _ = self.D(x_real.detach()[pick])
            ones = torch.ones(s_real_d.shape[0], dtype=torch.long, device=s_real_d.device)
            r = self.cfg.real_label  # < 1: one-sided label smoothing, fake pairs keep their hard label
            real_target = torch.tensor([1 - r, r], device=s_real_d.device).expand(len(ones), 2)
            j_s = 0.5 * F.cross_entropy(s_real_d, real_target) + 0.5 * F.cross_entropy(s_fake, 0 * ones)
            j = F.cross_entropy(targ_logits, batch.y_targ)
            mtcm_logits = self.mtcm.target_logits(o_I, o_V)
            j_mtcm = F.cross_entropy(mtcm_logits, batch.y_targ)
            loss = j_s + self.cfg.gan_lambda * j + self.cfg.mtcm.lambda1 * j_mtcm
            out.losses.update(J_S=j_s.detach(), J_targ=j.detach(), J_mtcm=j_mtcm.detach())
            with torch.no_grad():  # how often D tells real from fake: near 1 / 1, G has collapsed or lost
                out.losses[REAL_ACCURACY] = (s_real_d.argmax(-1) == 1).float().mean()
                out.losses[FAKE_ACCURACY] = (s_fake.argmax(-1) == 0).float().mean()
            if self.cfg.mtcm.lambda_list > 0:  # recipe: J_list on D's likelihoods (they are the output) and MTCM's
                none = self.cfg.mtcm.list_none
                j_list = listwise_loss(targ_logits[:, 1] - targ_logits[:, 0], batch, none=none)
                j_list_mtcm = listwise_loss(mtcm_logits[:, 1] - mtcm_logits[:, 0], batch, none=none)
                loss = loss + self.cfg.mtcm.lambda_list * (j_list + j_list_mtcm)
                out.losses.update(J_list=j_list.detach(), J_list_mtcm=j_list_mtcm.detach())
            loss = add_named_source_loss(out, loss, named, batch, self.cfg.mtcm.lambda2)
            add_source_loss(out, loss, src_logits, batch, self.cfg.mtcm)
        return out
