"""Conditional VAE of the paper (Sec. III-B, Eqs. 6-7).

  c        = concat(vision embedding, tactile embedding)       the fused visuo-tactile feature
  f_phi(c) = projector (gradients flow back into BOTH encoders)
  p_theta(o_cur, f_phi(c)) -> (mu, logvar)                     Eq. 6's encoder
  z        = mu + exp(logvar / 2) * eps                         reparameterisation
  q_psi(z, f_phi(c)) -> o_hat, the reconstructed current frame  Eq. 6
  L_VAE    = E||o_cur - o_hat||^2 + KL(N(mu, sigma^2) || N(0, I))   Eq. 7

Reduction (documented choice, as in the released code): the reconstruction term is the MEAN
squared error over all pixels and channels; the KL term is SUMMED over latent dimensions and
averaged over the batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn


@dataclass(frozen=True)
class CVAESize:
    """Widths and layout of the CVAE's conv stacks."""

    channels: tuple[int, ...]  # encoder widths, one stride-2 block each (decoder mirrors them)
    kernel: int  # conv kernel of every block (stride 2, padding 1)
    batchnorm: bool  # Conv -> BatchNorm -> LeakyReLU blocks, as released
    latent_dim: int  # z, when the caller does not set it
    cond_dim: int  # f_phi(c), when the caller does not set it
    cond_act: bool  # ReLU after f_phi's Linear


CVAE_SIZES: dict[str, CVAESize] = {
    # as released (models/cvae.py, built as CVAE(256, 3, 3)): 5 x [Conv k3 s2 + BN + LeakyReLU]
    # 32..512, latent 256, condition Linear -> 256; the decoder mirrors it with ConvTranspose
    # (k3 s2, output_padding 1) + BN + LeakyReLU to 32 channels at S/2, one more such block to S,
    # then Conv k3 to 3 channels + Sigmoid. Frames must be a multiple of 32.
    "paper": CVAESize((32, 64, 128, 256, 512), 3, True, 256, 256, False),
    # the CPU preset: 4 x [Conv k4 s2 + LeakyReLU(0.2)] 8..64, no BatchNorm (a CPU main-job size;
    # its measured results were trained with it). Frames must be a multiple of 16.
    "small": CVAESize((8, 16, 32, 64), 4, False, 64, 128, True),
}


def kl_standard_normal(mu: Tensor, logvar: Tensor) -> Tensor:
    """KL(N(mu, exp(logvar)) || N(0, I)), summed over dims [B, L] -> mean over batch (scalar)."""
    return (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(dim=1).mean()


def _block(c_in: int, c_out: int, size: CVAESize, transpose: bool) -> list[nn.Module]:
    k = size.kernel
    if transpose:  # doubles the side: k4 p1, or k3 p1 output_padding 1
        conv: nn.Module = nn.ConvTranspose2d(c_in, c_out, k, 2, 1, output_padding=1 if k == 3 else 0)
    else:
        conv = nn.Conv2d(c_in, c_out, k, 2, 1)
    if size.batchnorm:
        return [conv, nn.BatchNorm2d(c_out), nn.LeakyReLU()]
    return [conv, nn.LeakyReLU(0.2, inplace=True)]


class CVAE(nn.Module):
    """CVAE reconstructing the current square RGB frame conditioned on c.

    Args:
        cond_in: size of c (vision embed + tactile embed).
        image_size: side S of the reconstructed frame; a multiple of 2**len(channels).
        latent_dim, cond_dim: sizes of z and f_phi(c); 0 takes the size's default.
        size: "paper" (as released) or "small" (CPU preset), see ``CVAE_SIZES``.
    """

    def __init__(
        self, cond_in: int, image_size: int = 64, latent_dim: int = 0, cond_dim: int = 0,
        size: str = "paper",
    ):
        super().__init__()
        if size not in CVAE_SIZES:
            raise ValueError(f"cvae size must be one of {sorted(CVAE_SIZES)}, got {size!r}")
        cs = CVAE_SIZES[size]
        ch, n = cs.channels, len(cs.channels)
        if image_size % (2**n):
            raise ValueError(
                f"image_size must be a multiple of {2**n} for the {size!r} CVAE, got {image_size}"
            )
        latent_dim, cond_dim = latent_dim or cs.latent_dim, cond_dim or cs.cond_dim
        self.image_size, self.latent_dim = image_size, latent_dim
        self.side = image_size // 2**n
        proj: list[nn.Module] = [nn.Linear(cond_in, cond_dim)]
        self.projector = nn.Sequential(*proj, *([nn.ReLU(inplace=True)] if cs.cond_act else []))  # f_phi
        enc: list[nn.Module] = []
        c_prev = 3
        for c in ch:
            enc += _block(c_prev, c, cs, transpose=False)
            c_prev = c
        self.encoder_conv = nn.Sequential(*enc)  # p_theta's image trunk: [B,3,S,S] -> [B,C,s,s]
        flat = ch[-1] * self.side * self.side
        if cs.batchnorm:  # as released: fc(cat(h, cond)) + ReLU, then the (mu, logvar) heads
            self.to_stats: nn.Module = nn.Sequential(
                nn.Linear(flat + cond_dim, flat), nn.ReLU(inplace=True), nn.Linear(flat, 2 * latent_dim)
            )
        else:
            self.to_stats = nn.Linear(flat + cond_dim, 2 * latent_dim)  # -> (mu, logvar)
        self.from_latent = nn.Linear(latent_dim + cond_dim, flat)
        dec: list[nn.Module] = []
        rev = list(ch[::-1])
        if cs.batchnorm:  # n-1 blocks to ch[0] at S/2, one more block at S, Conv k3 -> 3
            for i in range(n - 1):
                dec += _block(rev[i], rev[i + 1], cs, transpose=True)
            dec += _block(ch[0], ch[0], cs, transpose=True)
            dec.append(nn.Conv2d(ch[0], 3, 3, 1, 1))
        else:  # n transposed convs, the last one straight to 3 channels
            rev.append(3)
            for i in range(n):
                dec.append(nn.ConvTranspose2d(rev[i], rev[i + 1], cs.kernel, 2, 1))
                if i < n - 1:
                    dec.append(nn.LeakyReLU(0.2, inplace=True))
        self.decoder_conv = nn.Sequential(*dec, nn.Sigmoid())  # q_psi's image head
        self._ch_last = ch[-1]

    def encode(self, frame: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        """p_theta: frame [B, 3, S, S] float in [0,1], cond = f_phi(c) [B, cond_dim] -> mu, logvar [B, L]."""
        h = self.encoder_conv(frame).flatten(1)
        mu, logvar = self.to_stats(torch.cat([h, cond], dim=1)).chunk(2, dim=1)
        return mu, logvar.clamp(-10.0, 10.0)

    def decode(self, z: Tensor, cond: Tensor) -> Tensor:
        """q_psi: z [B, L], cond [B, cond_dim] -> frame [B, 3, S, S] in [0, 1]."""
        h = self.from_latent(torch.cat([z, cond], dim=1))
        h = h.reshape(-1, self._ch_last, self.side, self.side)
        # channels-last: oneDNN's CPU transposed convolutions run ~1.2x faster on it (the values
        # are the same; docs/benchmarks.md, "channels-last")
        return self.decoder_conv(h.contiguous(memory_format=torch.channels_last))

    def forward(self, frame: Tensor, c: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Eq. 6: frame [B, 3, S, S], c [B, cond_in] -> (o_hat [B,3,S,S], mu [B,L], logvar [B,L])."""
        cond = self.projector(c)
        mu, logvar = self.encode(frame, cond)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        return self.decode(z, cond), mu, logvar

    def losses(self, frame: Tensor, c: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Eq. 7 terms: (recon MSE mean, KL summed over z and averaged over batch, o_hat).

        The terms are computed in float32 even when the networks ran under bfloat16 autocast."""
        recon, mu, logvar = self(frame, c)
        recon = recon.float()
        return F.mse_loss(recon, frame), kl_standard_normal(mu.float(), logvar.float()), recon

    @torch.no_grad()
    def sample(self, c: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Decode from the prior z ~ N(0, I) given only c [B, cond_in] -> [B, 3, S, S]."""
        cond = self.projector(c)
        z = torch.randn(c.shape[0], self.latent_dim, generator=generator, device=c.device)
        return self.decode(z, cond)
