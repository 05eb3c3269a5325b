"""MTCM-GAN: latent-space data augmentation and classification at once (paper §IV-D).

The MTCM part (Bi-LSTM, MLP-I, MLP-V, its target head and MLP-S) is trained with J_MTCM as in
MTCM; its pairs x_real = (o_I, o_V) feed the GAN. G(z, o_V) generates fake pairs; D takes real
or fake pairs and outputs p_D(S = real) and the target likelihood p_D(y_targ).
J_D = J_S + lambda * J (J on real pairs, whose labels are known; its gradient also reaches the
MTCM part), J_G = -J_S (non-saturating form). Real pairs pass through tanh so that real and
generated features share G's tanh range. At inference the target likelihood comes from D.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from mtcm_model.configuration_mtcm import MTCMConfig
from mtcm_model.modeling_common import Backbone, Output, SourceHead, add_source_loss, make_mlp


class Generator(nn.Module):
    def __init__(self, cfg: MTCMConfig) -> None:
        super().__init__()
        self.cfg = cfg
        in_dim = cfg.z_dim + (cfg.mlp_v[-1] if cfg.conditioning else 0)  # 1124 in the paper
        self.net = nn.Sequential(make_mlp([in_dim, *cfg.g_hidden]), nn.Linear(cfg.g_hidden[-1], cfg.o_dim),
                                 nn.Tanh())

    def forward(self, o_V: torch.Tensor) -> torch.Tensor:
        z = torch.randn(o_V.shape[0], self.cfg.z_dim, device=o_V.device)  # (P, d_z)
        x = torch.cat([z, o_V], dim=-1) if self.cfg.conditioning else z
        return self.net(x)  # (P, dim(o_I) + dim(o_V))


class Discriminator(nn.Module):
    def __init__(self, cfg: MTCMConfig) -> None:
        super().__init__()
        self.body = make_mlp([cfg.o_dim, *cfg.d_hidden])
        self.head_s = nn.Linear(cfg.d_hidden[-1], 2)  # real / fake
        self.head_targ = nn.Linear(cfg.d_hidden[-1], 2)  # unlikely / likely

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.body(x)
        return self.head_s(h), self.head_targ(h)  # (P, 2), (P, 2)


class MTCMGAN(nn.Module):
    """``forward(batch)`` gives D's likelihoods and J_D; ``forward(batch, phase="g")`` gives J_G."""

    def __init__(self, cfg: MTCMConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = Backbone(cfg)
        self.targ_head = make_mlp([cfg.o_dim, cfg.targ_hidden, 2], last_act=False)  # MTCM's own head
        self.src_head = SourceHead(cfg) if cfg.source_head else None
        self.G = Generator(cfg)
        self.D = Discriminator(cfg)

    def d_parameters(self) -> list[nn.Parameter]:
        return [p for n, p in self.named_parameters() if not n.startswith("G.")]

    def forward(self, batch: dict[str, torch.Tensor], phase: str = "d") -> Output:
        if phase == "g":  # J_G = -log D(S = real | G(z, o_V)); D is not stepped on this loss
            o_V = self.backbone.visual(batch).detach()
            s_fake, _ = self.D(self.G(o_V))
            real = torch.ones(s_fake.shape[0], dtype=torch.long, device=s_fake.device)
            j_g = F.cross_entropy(s_fake, real)
            return Output(y_targ=s_fake.softmax(-1)[:, 1], loss=j_g, losses={"J_G": float(j_g.detach())})
        o_I, o_V = self.backbone(batch)
        x_real = torch.tanh(torch.cat([o_I, o_V], dim=-1))  # (P, dim(o_I) + dim(o_V))
        s_real, targ_logits = self.D(x_real)
        src_logits = self.src_head(o_I, o_V) if self.src_head is not None else None
        out = Output(y_targ=targ_logits.softmax(-1)[:, 1],
                     y_src=src_logits.softmax(-1) if src_logits is not None else None)
        if "y_targ" in batch:
            x_fake = self.G(o_V.detach()).detach()
            s_fake, _ = self.D(x_fake)
            s_real_d, _ = self.D(x_real.detach())
            ones = torch.ones(s_real.shape[0], dtype=torch.long, device=s_real.device)
            j_s = 0.5 * F.cross_entropy(s_real_d, ones) + 0.5 * F.cross_entropy(s_fake, 0 * ones)
            j = F.cross_entropy(targ_logits, batch["y_targ"])
            j_mtcm = F.cross_entropy(self.targ_head(torch.cat([o_I, o_V], dim=-1)), batch["y_targ"])
            loss = j_s + self.cfg.gan_lambda * j + self.cfg.lambda1 * j_mtcm
            out.losses.update(J_S=float(j_s.detach()), J_targ=float(j.detach()), J_mtcm=float(j_mtcm.detach()))
            add_source_loss(out, loss, src_logits, batch, self.cfg)
        return out
