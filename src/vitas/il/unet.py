"""1-D conditional U-Net over action sequences (the noise-prediction network of Diffusion Policy).

Architecture (Chi et al. 2023, Sec. 3.2, "CNN-based"; our own implementation):

  step k  -> sinusoidal embedding (step_embed_dim) -> Linear -> Mish -> Linear   [B, step_embed_dim]
  cond    =  concat(step embedding, global_cond)                                 [B, cond_dim]
  x [B, T, A] -> channels-first [B, A, T] -> down path (2 residual blocks + stride-2 conv per
  level, no downsampling at the last level) -> 2 mid blocks -> up path (skip concat, 2 residual
  blocks + transposed conv) -> Conv1dBlock -> 1x1 conv -> [B, T, A] (predicted noise epsilon).

Every residual block is Conv1d(k) + GroupNorm + Mish twice, with FiLM conditioning between the
two convolutions: (scale, bias) = Linear(Mish(cond)); h = scale * h + bias (per channel).
The horizon T must be divisible by 2 ** (len(down_dims) - 1).
"""

from __future__ import annotations

import itertools
import math
import warnings
import weakref

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class SinusoidalStepEmbedding(nn.Module):
    """Diffusion step k [B] (int or float) -> [B, dim] (sin half, cos half; as in Transformers)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim < 2 or dim % 2:
            raise ValueError(f"step embedding dim must be an even int >= 2, got {dim}")
        self.dim = dim

    def forward(self, k: Tensor) -> Tensor:
        half = self.dim // 2
        freq = torch.exp(
            -math.log(10000.0) * torch.arange(half, device=k.device, dtype=torch.float32) / (half - 1 if half > 1 else 1)
        )
        arg = k.float()[:, None] * freq[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class GemmConv1d(nn.Conv1d):
    """``nn.Conv1d`` (zero padding, no groups or dilation) computed as unfold + ONE matmul.

    Same parameters and state-dict keys as ``nn.Conv1d``, so checkpoints load either way; the
    output equals ``F.conv1d`` up to float32 summation order (tests/il/test_unet.py: < 1e-5).
    Why: on CPU, PyTorch sends a batch-1 Conv1d with a short sequence (the policy server's and
    the evaluator's case: [1, C, 4..16]) to its slow im2col path ("slow_conv2d", ~60% of a
    batch-1 U-Net step), and the oneDNN path it takes at larger batches is no faster than one
    GEMM on these small shapes (docs/benchmarks.md, "Diffusion Policy": the U-Net figures).
    x [B, Cin, L] -> [B, Cout, Lout], Lout = (L + 2 * padding - kernel) // stride + 1.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if self.groups != 1 or self.dilation != (1,) or self.padding_mode != "zeros" or isinstance(self.padding, str):
            raise ValueError("GemmConv1d supports groups=1, dilation=1 and integer zero padding only")

    def forward(self, x: Tensor) -> Tensor:
        (k,), (s,), (p,) = self.kernel_size, self.stride, self.padding
        if x.dim() != 3 or x.shape[1] != self.in_channels:
            raise ValueError(f"expected input [B, {self.in_channels}, L], got {tuple(x.shape)}")
        if torch.onnx.is_in_onnx_export():  # ONNX Runtime's Conv is the fast one (vitas.il.onnx_step)
            return F.conv1d(x, self.weight, self.bias, self.stride, self.padding)
        if p:
            x = F.pad(x, (p, p))
        cols = x.unfold(2, k, s)  # [B, Cin, Lout, k]
        b, c, n, _ = cols.shape
        cols = cols.permute(0, 2, 1, 3).reshape(b, n, c * k)  # (cin, tap) order = weight's
        y = F.linear(cols, self.weight.reshape(self.out_channels, c * k), self.bias)  # [B, Lout, Cout]
        return y.transpose(1, 2)


class Conv1dBlock(nn.Sequential):
    """Conv1d(k, same padding) -> GroupNorm(groups) -> Mish. [B, Cin, T] -> [B, Cout, T]."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, groups: int) -> None:
        super().__init__(
            GemmConv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(groups, c_out),
            nn.Mish(),
        )


class FiLMResBlock(nn.Module):
    """Residual block with FiLM conditioning. x [B, Cin, T], cond [B, cond_dim] -> [B, Cout, T]."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int, groups: int) -> None:
        super().__init__()
        self.block1 = Conv1dBlock(c_in, c_out, kernel_size, groups)
        self.block2 = Conv1dBlock(c_out, c_out, kernel_size, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))  # -> (scale, bias)
        self.skip = GemmConv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: Tensor, cond: Tensor | None, film: tuple[Tensor, Tensor] | None = None) -> Tensor:
        """``film``: this block's precomputed (scale, bias) [B, Cout, 1] (then ``cond`` is unused)."""
        h = self.block1(x)
        scale, bias = film if film is not None else self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = self.block2(scale * h + bias)
        return h + self.skip(x)


class _FilmStep(nn.Module):
    """``unet(x, films=...)`` with the films flat, (scale_0, bias_0, scale_1, ...): what
    ``torch.jit.trace`` takes as inputs (tensors, not nested lists)."""

    def __init__(self, unet: ConditionalUnet1D) -> None:
        super().__init__()
        self.unet = unet

    def forward(self, x: Tensor, *flat: Tensor) -> Tensor:
        return self.unet(x, 0, films=list(zip(flat[0::2], flat[1::2])))


class _PackedFilmStep(nn.Module):
    """``unet(x, films=unet.unpack_films(packed))``: one step's FiLMs as ONE input [B, F] (the
    ONNX graph of ``vitas.il.onnx_step``; the split happens inside the graph)."""

    def __init__(self, unet: ConditionalUnet1D) -> None:
        super().__init__()
        self.unet = unet

    def forward(self, x: Tensor, packed: Tensor) -> Tensor:
        return self.unet(x, 0, films=self.unet.unpack_films(packed))


# traces per U-Net, outside the module (not in its state_dict, not deep-copied with it); a trace
# shares the module's parameter tensors but holds no reference to the module itself
_TRACES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class ConditionalUnet1D(nn.Module):
    """Noise predictor eps_theta(x_k, k, cond) over action sequences.

    Args:
        action_dim: A, size of one action.
        global_cond_dim: G, size of the observation feature (n_obs_steps frames, flattened).
        down_dims: channel width per U-Net level (DP image tasks: (512, 1024, 2048); the vitas
            default (64, 128, 256) keeps DDIM-16 inference under 100 ms on a 2-core CPU).
        kernel_size: Conv1d kernel (DP: 5). n_groups: GroupNorm groups (DP: 8).
        step_embed_dim: size of the sinusoidal step embedding (DP: 128).
    """

    def __init__(
        self,
        action_dim: int,
        global_cond_dim: int,
        down_dims: tuple[int, ...] = (64, 128, 256),
        kernel_size: int = 5,
        n_groups: int = 8,
        step_embed_dim: int = 128,
    ) -> None:
        super().__init__()
        if action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        if global_cond_dim < 0:
            raise ValueError(f"global_cond_dim must be >= 0, got {global_cond_dim}")
        if not down_dims or any(d < 1 or d % n_groups for d in down_dims):
            raise ValueError(
                f"down_dims={tuple(down_dims)} must be non-empty and each a multiple of n_groups={n_groups}"
            )
        if kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be an odd int >= 1, got {kernel_size}")
        self.action_dim, self.global_cond_dim = action_dim, global_cond_dim
        self.down_dims = tuple(int(d) for d in down_dims)
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim
        dims = [action_dim, *self.down_dims]
        pairs = list(itertools.pairwise(dims))
        n = len(pairs)

        def res(a: int, b: int) -> FiLMResBlock:
            return FiLMResBlock(a, b, cond_dim, kernel_size, n_groups)

        self.down = nn.ModuleList()
        for i, (a, b) in enumerate(pairs):
            last = i == n - 1
            self.down.append(nn.ModuleList([
                res(a, b), res(b, b),
                GemmConv1d(b, b, 3, stride=2, padding=1) if not last else nn.Identity(),
            ]))
        mid = self.down_dims[-1]
        self.mid = nn.ModuleList([res(mid, mid), res(mid, mid)])
        self.up = nn.ModuleList()
        for a, b in reversed(pairs[1:]):  # n - 1 levels, each undoing one stride-2 conv
            self.up.append(nn.ModuleList([
                res(2 * b, a), res(a, a), nn.ConvTranspose1d(a, a, 4, stride=2, padding=1),
            ]))
        d0 = self.down_dims[0]
        self.final = nn.Sequential(Conv1dBlock(d0, d0, kernel_size, n_groups), GemmConv1d(d0, action_dim, 1))

    @property
    def horizon_multiple(self) -> int:
        """The horizon must be a multiple of this (one halving per level but the last)."""
        return 2 ** (len(self.down_dims) - 1)

    def res_blocks(self) -> list[FiLMResBlock]:
        """The FiLM residual blocks in the order ``forward`` runs them."""
        blocks = [b for r1, r2, _ in self.down for b in (r1, r2)] + list(self.mid)
        return blocks + [b for r1, r2, _ in self.up for b in (r1, r2)]

    def condition(self, timestep: Tensor | int, batch: int, global_cond: Tensor | None, device) -> Tensor:
        """cond [batch, cond_dim] = concat(step embedding of ``timestep``, global_cond)."""
        if not torch.is_tensor(timestep):
            timestep = torch.tensor([timestep], device=device)
        timestep = timestep.to(device).reshape(-1).expand(batch)
        cond = self.step_encoder(timestep)
        if self.global_cond_dim:
            if global_cond is None or tuple(global_cond.shape) != (batch, self.global_cond_dim):
                got = None if global_cond is None else tuple(global_cond.shape)
                raise ValueError(f"global_cond must have shape [{batch}, {self.global_cond_dim}], got {got}")
            cond = torch.cat([cond, global_cond], dim=-1)
        return cond

    def precompute_packed_films(self, timesteps: Tensor, global_cond: Tensor | None, batch: int = 1) -> Tensor:
        """Every block's FiLM (scale, bias) for every step of a sampler's schedule, packed.

        timesteps [S], global_cond [B, G] (or None with G = 0; then B = ``batch``) -> [S, B, F],
        F = sum over blocks of 2 * Cout: row [i] is step i's (scale, bias) of every block, in
        ``res_blocks`` order (``unpack_films`` splits one). One Linear per block over all S x B
        rows instead of S batch-B ones: at batch 1 the U-Net is bound by reading its weights,
        and the FiLM layers are ~a quarter of them. Equals computing them step by step up to
        float32 summation order.
        """
        s = int(timesteps.numel())
        b = global_cond.shape[0] if global_cond is not None else batch
        rows = timesteps.reshape(-1, 1).expand(s, b).reshape(-1)  # [S*B]: step-major
        g = None if global_cond is None else global_cond.repeat(s, 1)  # [S*B, G]
        cond = self.condition(rows, s * b, g, timesteps.device)
        return torch.cat([blk.film(cond) for blk in self.res_blocks()], dim=-1).reshape(s, b, -1)

    def unpack_films(self, packed: Tensor) -> list[tuple[Tensor, Tensor]]:
        """One step's packed FiLMs [B, F] -> ``forward``'s ``films``: (scale, bias) [B, Cout, 1] per block."""
        sizes = [2 * blk.block2[0].out_channels for blk in self.res_blocks()]
        return [tuple(f.unsqueeze(-1).chunk(2, dim=1)) for f in packed.split(sizes, dim=-1)]

    def precompute_films(self, timesteps: Tensor, global_cond: Tensor | None, batch: int = 1) -> list[list[tuple[Tensor, Tensor]]]:
        """``precompute_packed_films`` unpacked: S lists (one per step, ``forward``'s ``films``)
        of (scale, bias) [B, Cout, 1] per block."""
        packed = self.precompute_packed_films(timesteps, global_cond, batch)
        return [self.unpack_films(row) for row in packed]

    def traced_step(self, x: Tensor, film: list[tuple[Tensor, Tensor]]):
        """A TorchScript trace of ``forward(x, films=film)`` for x's shape, or None (eager).

        For sampling without gradients: the trace runs the same operators on the same parameter
        tensors (so in-place weight updates and ``load_state_dict`` are seen) without Python's
        per-module overhead, which is most of a batch-1 call on a CPU (~1.6-2x faster per call,
        docs/benchmarks.md). Cached per (shape, device, dtype, parameter storage): new parameter
        tensors or another batch size trace again. Call it as ``step(x, *flat_film)``.
        """
        key = (tuple(x.shape), x.device, x.dtype, tuple(p.data_ptr() for p in self.parameters()))
        cache = _TRACES.setdefault(self, {})
        if key not in cache:
            if len(cache) >= 8:
                cache.clear()
            flat = [t for pair in film for t in pair]
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # TracerWarnings of the shape checks
                    cache[key] = torch.jit.trace(_FilmStep(self), (x, *flat), check_trace=False)
            except Exception as err:  # noqa: BLE001 - no TorchScript here: eager works the same
                warnings.warn(f"U-Net trace failed ({type(err).__name__}: {err}); sampling eagerly",
                              RuntimeWarning, stacklevel=2)
                cache[key] = None
        return cache[key]

    def forward(
        self, sample: Tensor, timestep: Tensor | int, global_cond: Tensor | None = None,
        films: list[tuple[Tensor, Tensor]] | None = None,
    ) -> Tensor:
        """sample [B, T, A] noisy actions, timestep [B] or scalar, global_cond [B, G] -> eps [B, T, A].

        ``films``: this step's entry of ``precompute_films`` (then ``timestep`` and
        ``global_cond`` are not used again).
        """
        if sample.dim() != 3 or sample.shape[-1] != self.action_dim:
            raise ValueError(
                f"sample must have shape [B, T, {self.action_dim}], got {tuple(sample.shape)}"
            )
        b, t, _ = sample.shape
        if t % self.horizon_multiple:
            raise ValueError(
                f"horizon T={t} must be a multiple of {self.horizon_multiple} for "
                f"down_dims={self.down_dims}"
            )
        n_blocks = 2 * len(self.down) + len(self.mid) + 2 * len(self.up)
        if films is not None:
            if len(films) != n_blocks or films[0][0].shape[0] != b:
                raise ValueError(f"films must hold {n_blocks} (scale, bias) pairs of batch {b}")
            cond = None
        else:
            cond = self.condition(timestep, b, global_cond, sample.device)
        film = iter(films) if films is not None else iter([None] * n_blocks)
        x = sample.transpose(1, 2)  # [B, A, T]
        skips = []  # the finest level's skip is unused: n levels down, n - 1 up (as in DP)
        for r1, r2, down in self.down:
            x = r2(r1(x, cond, next(film)), cond, next(film))
            skips.append(x)
            x = down(x)
        for r in self.mid:
            x = r(x, cond, next(film))
        for r1, r2, up in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(r2(r1(x, cond, next(film)), cond, next(film)))
        return self.final(x).transpose(1, 2)
