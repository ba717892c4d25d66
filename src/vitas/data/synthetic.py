"""A synthetic paired visuo-tactile data set with a known answer.

Each sample is a coloured square on a grey 64x64 image; its touch is a deterministic function of
the image: pad 0 feels a Gaussian blob at the square's (x, y) position scaled to 32x32, with a
normal force that grows with the square's red channel; pad 1 feels the blob mirrored in x, with
shear channels given by the square's position offset from the centre. So vision -> touch
retrieval is solvable, and its chance level is 1/B.
"""

from __future__ import annotations

import torch
from torch import Tensor


def make_paired_dataset(
    n: int, frames: int = 1, image_size: int = 64, pads: int = 2, seed: int = 0
) -> dict[str, Tensor]:
    """Returns {"rgb": uint8 [n, F, S, S, 3], "tactile": float32 [n, F, pads*3, 32, 32]}.

    Frames of one sample move the square by one pixel per frame to the right (a short motion).
    """
    if n < 1 or frames < 1 or pads < 1 or image_size < 16:
        raise ValueError(f"bad sizes: n={n}, frames={frames}, pads={pads}, image_size={image_size}")
    g = torch.Generator().manual_seed(seed)
    side = image_size // 8
    pos = torch.rand(n, 2, generator=g) * (image_size - side - frames)  # top-left x, y
    colour = torch.rand(n, 3, generator=g) * 0.8 + 0.2
    rgb = torch.full((n, frames, image_size, image_size, 3), 0.5)
    tac = torch.zeros(n, frames, pads * 3, 32, 32)
    grid = torch.arange(32).float()
    for f in range(frames):
        x = pos[:, 0] + f
        y = pos[:, 1]
        xs, ys = x.long(), y.long()
        for i in range(n):
            rgb[i, f, ys[i] : ys[i] + side, xs[i] : xs[i] + side] = colour[i]
        # tactile blob centre in pad coordinates
        cx = (x + side / 2) / image_size * 32
        cy = (y + side / 2) / image_size * 32
        for p in range(pads):
            px = cx if p % 2 == 0 else 32 - cx
            blob = torch.exp(
                -((grid[None, None, :] - px[:, None, None]) ** 2 + (grid[None, :, None] - cy[:, None, None]) ** 2)
                / (2 * 2.0**2)
            )  # [n, 32, 32]
            tac[:, f, 3 * p] = blob * colour[:, 0, None, None] * 3  # normal
            tac[:, f, 3 * p + 1] = blob * ((cx - 16) / 16)[:, None, None]  # shear x
            tac[:, f, 3 * p + 2] = blob * ((cy - 16) / 16)[:, None, None]  # shear y
    return {"rgb": (rgb * 255).round().to(torch.uint8), "tactile": tac}


@torch.no_grad()
def retrieval_accuracy(vision: Tensor, tactile: Tensor) -> float:
    """Vision -> touch top-1 retrieval: share of i with argmax_j cos(v_i, t_j) == i. [B, D] each."""
    v = torch.nn.functional.normalize(vision, dim=1)
    t = torch.nn.functional.normalize(tactile, dim=1)
    return (v @ t.T).argmax(1).eq(torch.arange(v.shape[0])).float().mean().item()
