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

import torch
import torch.nn.functional as F
from torch import Tensor, nn

CVAE_SIZES: dict[str, tuple[int, int, int, int]] = {
    "paper": (32, 64, 128, 256),
    "small": (8, 16, 32, 64),
}


def kl_standard_normal(mu: Tensor, logvar: Tensor) -> Tensor:
    """KL(N(mu, exp(logvar)) || N(0, I)), summed over dims [B, L] -> mean over batch (scalar)."""
    return (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(dim=1).mean()


class CVAE(nn.Module):
    """CVAE reconstructing the current 64x64 (image_size) RGB frame conditioned on c.

    Args:
        cond_in: size of c (vision embed + tactile embed).
        image_size: side of the reconstructed frame; must be a multiple of 16.
        latent_dim: size of z. cond_dim: size of f_phi(c).
    """

    def __init__(
        self, cond_in: int, image_size: int = 64, latent_dim: int = 64, cond_dim: int = 128,
        size: str = "paper",
    ):
        super().__init__()
        if size not in CVAE_SIZES:
            raise ValueError(f"cvae size must be one of {sorted(CVAE_SIZES)}, got {size!r}")
        if image_size % 16:
            raise ValueError(f"image_size must be a multiple of 16 for the CVAE, got {image_size}")
        ch = CVAE_SIZES[size]
        self.image_size, self.latent_dim = image_size, latent_dim
        self.side = image_size // 16
        self.projector = nn.Sequential(nn.Linear(cond_in, cond_dim), nn.ReLU(inplace=True))  # f_phi
        enc, c_prev = [], 3
        for c in ch:
            enc += [nn.Conv2d(c_prev, c, 4, 2, 1), nn.LeakyReLU(0.2, inplace=True)]
            c_prev = c
        self.encoder_conv = nn.Sequential(*enc)  # p_theta's image trunk: [B,3,S,S] -> [B,ch4,S/16,S/16]
        flat = ch[-1] * self.side * self.side
        self.to_stats = nn.Linear(flat + cond_dim, 2 * latent_dim)  # -> (mu, logvar)
        self.from_latent = nn.Linear(latent_dim + cond_dim, flat)
        dec: list[nn.Module] = []
        rev = list(ch[::-1]) + [3]
        for i in range(4):
            dec.append(nn.ConvTranspose2d(rev[i], rev[i + 1], 4, 2, 1))
            if i < 3:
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
