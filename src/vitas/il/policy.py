"""Diffusion Policy (Chi et al. 2023) conditioned on any registered method's features.

  obs window  o_{t-To+1..t}   (To = n_obs_steps = 2 frames of every observation key)
  features    c = method.encode(o)                             [B, G]  (global condition)
  actions     a_{t-To+1..t-To+Tp}  normalised to [-1, 1]       [B, Tp, A]  (Tp = horizon = 16)
  training    k ~ U{0..99}, eps ~ N(0, I), a_k = sqrt(abar_k) a + sqrt(1 - abar_k) eps
              loss_diffusion = || eps - eps_theta(a_k, k, c) ||^2   (epsilon prediction, DDPM)
  inference   a_K ~ N(0, I) -> DDIM (default 16 steps) or DDPM (100 steps) -> a_0;
              execute a_0[To-1 : To-1+Na]  (Na = n_action_steps = 8)

The observation encoder is a method of ``vitas.methods.registry`` (``config.method``, built with
``config.method_options`` for the observation spec of the demonstrations): ViTaS, its variants
and ablations, the RL baselines, and the DP baselines' encoders ``dp-cnn`` / ``dp-transformer``
(``vitas.methods.baselines.dp_encoders``). Training calls ``method(obs, info)`` once per
minibatch and minimises, as Eq. (8) with Diffusion Policy as the policy loss,

  L = loss_diffusion + sum(method losses)      (ViTaS: + lambda * L_CON + mu * L_VAE)

each term logged under its name; sampling calls ``method.encode(obs)``. The policy knows nothing
method-specific: it loads, normalises and feeds the observation keys the method reads
(``observation_keys``).

Normalisation lives inside the policy (``Normalizer``, buffers saved in its state_dict):
actions and proprio min-max to [-1, 1], tactile maps per-channel mean/std; images are scaled
to [0, 1] by the methods.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vitas.checkpoint import load_checkpoint, load_module_state, unprefixed
from vitas.config import NonFiniteLoss
from vitas.device import fused_optimizer
from vitas.il import onnx_step
from vitas.il.actions import ACTION_MODES, to_env_action
from vitas.il.unet import ConditionalUnet1D
from vitas.methods.base import BatchInfo, Method
from vitas.methods.registry import build_method, method_config_pins, method_info
from vitas.spec import ObsSpec

INFERENCE = ("ddim", "ddpm")
SAMPLER_RUNTIMES = ("auto", "onnx", "trace", "eager")
CAMERAS = ("rgb", "rgb_wrist", "rgb_side")  # head, wrist, side: the cameras `vitas collect` records
POLICY_KIND = "diffusion-policy"


# ---------------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------------
@dataclass
class PolicyShapes:
    """Shapes of one time step of the demonstrations (what the policy is built for)."""

    action_dim: int
    """A, size of one action"""
    image_size: int = 64
    """side of every (square) camera frame"""
    tactile: tuple[int, int, int] | None = (6, 32, 32)
    """(P*C, Ht, Wt) tactile map of one step, or None"""
    tactile_channels: int = 3
    """C, channels per tactile pad"""
    proprio_dim: int = 0
    """D, proprioception size (0 = none)"""
    cameras: tuple[str, ...] = ()
    """extra cameras recorded besides the head camera 'rgb' (e.g. rgb_wrist, rgb_side), same size"""

    def __post_init__(self) -> None:
        self.cameras = tuple(self.cameras)
        if not isinstance(self.action_dim, int) or self.action_dim < 1:
            raise ValueError(f"action_dim={self.action_dim!r} is invalid; allowed: an int >= 1")
        if not isinstance(self.image_size, int) or self.image_size < 8:
            raise ValueError(f"image_size={self.image_size!r} is invalid; allowed: an int >= 8")
        if self.tactile is not None:
            self.tactile = tuple(int(x) for x in self.tactile)  # type: ignore[assignment]
            if len(self.tactile) != 3:
                raise ValueError(f"tactile={self.tactile!r} is invalid; allowed: (P*C, H, W) or None")
        if not isinstance(self.proprio_dim, int) or self.proprio_dim < 0:
            raise ValueError(f"proprio_dim={self.proprio_dim!r} is invalid; allowed: an int >= 0")


@dataclass
class DiffusionPolicyConfig:
    """Hyper-parameters of the Diffusion Policy (DP paper defaults unless noted)."""

    method: str = "vitas"
    """observation encoder: any registered method (``vitas methods list``)"""
    method_options: dict[str, Any] = field(default_factory=dict)
    """options of ``build_method(method, spec, **method_options)`` (the preset's, then the user's)"""
    horizon: int = 16
    """Tp, length of the predicted action sequence"""
    n_obs_steps: int = 2
    """To, observation frames the policy conditions on"""
    n_action_steps: int = 8
    """Na, actions executed per predicted chunk (steps To-1 .. To-1+Na of the sequence)"""
    num_train_timesteps: int = 100
    """K, DDPM diffusion steps in training"""
    beta_schedule: str = "squaredcos_cap_v2"
    """noise schedule (diffusers name)"""
    clip_sample: bool = True
    """clip the predicted clean sample to [-1, 1] in every denoising step"""
    inference: str = "ddim"
    """sampler at inference: 'ddim' or 'ddpm'"""
    num_inference_steps: int = 16
    """denoising steps at inference (DDPM always uses num_train_timesteps)"""
    down_dims: tuple[int, ...] = (64, 128, 256)
    """U-Net widths per level (DP image tasks: 512-1024-2048; this default meets 100 ms on CPU)"""
    kernel_size: int = 5
    """U-Net Conv1d kernel"""
    n_groups: int = 8
    """U-Net GroupNorm groups"""
    step_embed_dim: int = 128
    """size of the diffusion-step embedding"""
    use_proprio: bool = True
    """give the method proprioception (normalised) when the data has it"""
    random_shift: int = 0
    """training-only image augmentation: shift every camera image by up to this many pixels
    (replicate padding, DrQ's random shift; one shift per sample and camera, shared by its To
    frames). 0: off. Evaluation and sampling never shift."""
    ddim_eta: float = 1.0
    """DDIM's eta at inference: 0 is the deterministic sampler (DP's), 1 adds DDPM-level noise
    per step. 1 by default: on stack (state policy, 50 episodes) eta 1 gave 22/50 and eta 0 8/50
    from the same weights (docs/results.md, "Imitation learning")"""
    action_mode: str = "delta"
    """what the policy predicts (``vitas.il.actions``): "delta", the environment's actions, or
    "abs_pos", world position setpoints of the end effector (DP's position control) turned
    back into deltas from the current position at every executed step"""

    def __post_init__(self) -> None:
        def bad(name: str, allowed: str) -> ValueError:
            return ValueError(f"{name}={getattr(self, name)!r} is invalid; allowed: {allowed}")

        method_info(self.method)  # ValueError listing the registered methods
        if not isinstance(self.method_options, dict):
            raise bad("method_options", "a dict of the method's options")
        if self.inference not in INFERENCE:
            raise bad("inference", str(INFERENCE))
        for name in ("horizon", "n_obs_steps", "n_action_steps", "num_train_timesteps",
                     "num_inference_steps"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise bad(name, "an int >= 1")
        if self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ValueError(
                f"n_obs_steps - 1 + n_action_steps = {self.n_obs_steps - 1 + self.n_action_steps} "
                f"exceeds horizon={self.horizon}; the executed actions must lie in the horizon"
            )
        if self.num_inference_steps > self.num_train_timesteps:
            raise bad("num_inference_steps", f"1 .. num_train_timesteps={self.num_train_timesteps}")
        self.down_dims = tuple(int(d) for d in self.down_dims)
        if self.horizon % (2 ** (len(self.down_dims) - 1)):
            raise bad("horizon", f"a multiple of {2 ** (len(self.down_dims) - 1)} for down_dims={self.down_dims}")
        if not isinstance(self.random_shift, int) or isinstance(self.random_shift, bool) or self.random_shift < 0:
            raise bad("random_shift", "an int >= 0 (pixels)")
        if not isinstance(self.ddim_eta, (int, float)) or isinstance(self.ddim_eta, bool) or not 0.0 <= self.ddim_eta <= 1.0:
            raise bad("ddim_eta", "a number in [0, 1]")
        self.ddim_eta = float(self.ddim_eta)
        if self.action_mode not in ACTION_MODES:
            raise bad("action_mode", str(ACTION_MODES))
        if self.beta_schedule not in ("linear", "scaled_linear", "squaredcos_cap_v2"):
            raise bad("beta_schedule", "'linear', 'scaled_linear', 'squaredcos_cap_v2'")


# ---------------------------------------------------------------------------------------------
# normalisation
# ---------------------------------------------------------------------------------------------
class Normalizer(nn.Module):
    """Affine per-feature normalisation y = x * scale + offset, fitted on the demonstrations.

    Keys and their statistics:
      "action", "proprio": min-max to [-1, 1] per dimension (a dimension with range < 1e-4 is
                           only shifted, to 0);  buffers [D]
      "tactile":           per-channel mean / std over time and the map; buffers [P*C, 1, 1]
    The buffers are registered at construction (identity) so a saved state_dict loads into a
    fresh policy; ``fit`` fills them.
    """

    def __init__(self, shapes: dict[str, tuple[int, ...]]) -> None:
        super().__init__()
        self.keys = tuple(shapes)
        for k, shp in shapes.items():
            self.register_buffer(f"{k}_scale", torch.ones(shp))
            self.register_buffer(f"{k}_offset", torch.zeros(shp))

    def fit(self, data: dict[str, np.ndarray]) -> None:
        """data[key]: all samples of key, [N, *feature shape] (float)."""
        for k in self.keys:
            if k not in data:
                raise ValueError(f"Normalizer.fit: no data for key {k!r} (have {sorted(data)})")
            x = torch.as_tensor(np.asarray(data[k]), dtype=torch.float64)
            scale, offset = getattr(self, f"{k}_scale"), getattr(self, f"{k}_offset")
            if k == "tactile":  # [N, C, H, W] -> per channel
                mean = x.mean(dim=(0, 2, 3), keepdim=True)[0]
                std = x.std(dim=(0, 2, 3), keepdim=True)[0].clamp_min(1e-3)
                s, o = 1.0 / std, -mean / std
            else:  # [N, D] -> min-max to [-1, 1]
                lo, hi = x.min(0).values, x.max(0).values
                rng = hi - lo
                ok = rng > 1e-4
                s = torch.where(ok, 2.0 / rng.clamp_min(1e-4), torch.ones_like(rng))
                o = torch.where(ok, -1.0 - lo * s, -lo)
            scale.copy_(s.to(scale))
            offset.copy_(o.to(offset))

    def normalize(self, key: str, x: Tensor) -> Tensor:
        """x [..., *feature shape] -> normalised, same shape (float)."""
        return x.float() * getattr(self, f"{key}_scale") + getattr(self, f"{key}_offset")

    def unnormalize(self, key: str, y: Tensor) -> Tensor:
        return (y - getattr(self, f"{key}_offset")) / getattr(self, f"{key}_scale")


# ---------------------------------------------------------------------------------------------
# the policy
# ---------------------------------------------------------------------------------------------
class _KeyRecorder(dict):
    """A dict that records which keys are read (``[]``, ``get``, ``in``; iteration reads all)."""

    def __init__(self, data: dict[str, Tensor]) -> None:
        super().__init__(data)
        self.used: set[str] = set()

    def __getitem__(self, k: str) -> Tensor:
        self.used.add(k)
        return super().__getitem__(k)

    def get(self, k: str, default: Any = None) -> Any:
        self.used.add(k)
        return super().get(k, default)

    def __contains__(self, k: object) -> bool:
        self.used.add(str(k))
        return super().__contains__(k)

    def __iter__(self):
        self.used.update(super().keys())
        return super().__iter__()

    def keys(self):  # type: ignore[override]
        self.used.update(super().keys())
        return super().keys()

    def items(self):  # type: ignore[override]
        self.used.update(super().keys())
        return super().items()

    def values(self):  # type: ignore[override]
        self.used.update(super().keys())
        return super().values()


def random_shift(x: Tensor, pad: int, generator: torch.Generator | None = None) -> Tensor:
    """DrQ's random-shift augmentation for frame stacks (Kostrikov et al. 2020, as DP's crop).

    x: [B, T, H, W, C] (any dtype). Each sample b is shifted by (dy_b, dx_b), drawn uniformly
    from {-pad..pad}^2 and shared by its T frames; pixels shifted in from outside repeat the
    border (replicate padding). out[b, t, i, j] = x[b, t, clamp(i + dy_b), clamp(j + dx_b)].
    Returns a new tensor of x's shape and dtype; pad=0 returns x unchanged.
    """
    if pad == 0:
        return x
    if x.dim() != 5:
        raise ValueError(f"random_shift expects [B, T, H, W, C], got {tuple(x.shape)}")
    b, _, h, w, _ = x.shape
    shift = torch.randint(-pad, pad + 1, (b, 2), generator=generator, device=x.device)
    rows = (torch.arange(h, device=x.device)[None] + shift[:, :1]).clamp_(0, h - 1)  # [B, H]
    cols = (torch.arange(w, device=x.device)[None] + shift[:, 1:]).clamp_(0, w - 1)  # [B, W]
    bi = torch.arange(b, device=x.device)[:, None, None]
    # advanced indices around the T slice: the result is [B, H, W, T, C]
    return x[bi, :, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2, 4)


def spec_keys(spec: ObsSpec) -> tuple[str, ...]:
    """Every observation key of ``spec``: cameras (head first), tactile, proprio."""
    keys = list(spec.camera_keys)
    keys += ["tactile"] if spec.tactile is not None else []
    keys += ["proprio"] if spec.proprio is not None else []
    return tuple(keys)


def observation_keys(method: Method, spec: ObsSpec) -> tuple[str, ...]:
    """The keys of ``spec`` that ``method.encode`` reads, in ``spec_keys`` order.

    Found by one ``encode`` of a zero observation (batch 2) held in a dict that records every
    key looked up; the torch RNG state and the method's train/eval mode are restored after.
    """
    obs: dict[str, Tensor] = {}
    for k in spec.camera_keys:
        obs[k] = torch.zeros((2, *spec.rgb), dtype=torch.uint8)  # type: ignore[misc]
    if spec.tactile is not None:
        obs["tactile"] = torch.zeros((2, *spec.tactile))
    if spec.proprio is not None:
        obs["proprio"] = torch.zeros((2, *spec.proprio))
    try:
        device = next(method.parameters()).device
    except StopIteration:
        device = torch.device("cpu")
    rec = _KeyRecorder({k: v.to(device) for k, v in obs.items()})
    rng, training = torch.random.get_rng_state(), method.training
    try:
        with torch.no_grad():
            method.eval().encode(rec)
    finally:
        torch.random.set_rng_state(rng)
        method.train(training)
    keys = tuple(k for k in spec_keys(spec) if k in rec.used)
    if not keys:
        raise ValueError(f"method {method.name!r} reads none of the observation keys {spec_keys(spec)}")
    return keys


class DDIMUpdate:
    """diffusers' ``DDIMScheduler.step`` (epsilon prediction, eta, clip_sample; no thresholding)
    with every step's coefficients computed once per chunk: the same float32 operations in the
    same order, so the same numbers bit for bit (tests/il/test_policy.py), and the same
    generator draws (one ``randn`` per step when eta > 0). At batch 1 the scheduler's step is
    ~0.2 ms of Python per call; this is a few tensor operations."""

    def __init__(self, sched: Any, eta: float) -> None:
        cfg = sched.config
        self.eta, self.clip = float(eta), (float(cfg.clip_sample_range) if cfg.clip_sample else None)
        self.coef = []
        for t in sched.timesteps:
            prev = t - cfg.num_train_timesteps // sched.num_inference_steps
            a = sched.alphas_cumprod[t]
            a_prev = sched.alphas_cumprod[prev] if prev >= 0 else sched.final_alpha_cumprod
            b = 1 - a
            std = self.eta * sched._get_variance(t, prev) ** 0.5
            self.coef.append((b ** 0.5, a ** 0.5, a_prev ** 0.5, (1 - a_prev - std ** 2) ** 0.5, std))

    @classmethod
    def for_scheduler(cls, sched: Any, eta: float) -> DDIMUpdate | None:
        """The fast update for ``sched``, or None where it would not equal diffusers' step."""
        cfg = sched.config
        if cfg.prediction_type != "epsilon" or cfg.thresholding or not hasattr(sched, "final_alpha_cumprod"):
            return None
        return cls(sched, eta)

    def step(self, i: int, eps: Tensor, x: Tensor, generator: torch.Generator | None) -> Tensor:
        """x_{t_i} [B, T, A] and the predicted noise eps -> x at the schedule's next step."""
        b_sqrt, a_sqrt, a_prev_sqrt, dir_coef, std = self.coef[i]
        x0 = (x - b_sqrt * eps) / a_sqrt  # predicted x_0, DDIM Eq. 12
        if self.clip is not None:
            x0 = x0.clamp(-self.clip, self.clip)
        out = a_prev_sqrt * x0 + dir_coef * eps
        if self.eta > 0:
            dev = generator.device if generator is not None else eps.device
            noise = torch.randn(eps.shape, generator=generator, device=dev, dtype=eps.dtype).to(eps.device)
            out = out + std * noise
        return out


class DiffusionPolicy(nn.Module):
    """Diffusion Policy: normaliser + a registered method (observation encoder, its own losses)
    + ConditionalUnet1D + DDPM/DDIM.

    Batches (``compute_loss``): {"obs": {key: [B, To, ...] raw}, "action": [B, Tp, A] raw,
    optional "episode" [B] long, "t" [B] long (start step, for BatchInfo)}.
    """

    def __init__(self, config: DiffusionPolicyConfig, shapes: PolicyShapes) -> None:
        super().__init__()
        from diffusers import DDIMScheduler, DDPMScheduler

        self.config, self.shapes = config, shapes
        to, s = config.n_obs_steps, shapes.image_size
        use_proprio = bool(config.use_proprio and shapes.proprio_dim)
        self.spec = ObsSpec(
            rgb=(to, s, s, 3),
            tactile=(to, *shapes.tactile) if shapes.tactile is not None else None,
            tactile_channels=shapes.tactile_channels,
            proprio=(to, shapes.proprio_dim) if use_proprio else None,
            cameras=shapes.cameras,
        )
        self.method = build_method(config.method, self.spec, **config.method_options)
        self._obs_keys = observation_keys(self.method, self.spec)
        norm_shapes: dict[str, tuple[int, ...]] = {"action": (shapes.action_dim,)}
        if "proprio" in self._obs_keys:
            norm_shapes["proprio"] = (shapes.proprio_dim,)
        if "tactile" in self._obs_keys:
            norm_shapes["tactile"] = (shapes.tactile[0], 1, 1)  # type: ignore[index]
        self.normalizer = Normalizer(norm_shapes)
        self.feature_dim = feat = self.method.feature_dim
        self.unet = ConditionalUnet1D(
            shapes.action_dim, feat, config.down_dims, config.kernel_size, config.n_groups,
            config.step_embed_dim,
        )
        self.sampler_runtime = "auto"
        """what runs the U-Net step while sampling (SAMPLER_RUNTIMES; the same numbers up to
        float32 summation order): "onnx" ONNX Runtime (``vitas.il.onnx_step``, CPU only, ~1.7x
        the trace at batch 1), "trace" a TorchScript trace (``ConditionalUnet1D.traced_step``,
        ~1.6-2x eager), "eager"; "auto" = onnx on a CPU where ONNX Runtime imports, else trace"""
        self.last_sampler_runtime: str | None = None
        """the runtime the last sampling call used ("onnx", "trace", "eager"; None before one)"""
        self.noise_scheduler = DDPMScheduler(
            num_train_timesteps=config.num_train_timesteps, beta_schedule=config.beta_schedule,
            clip_sample=config.clip_sample, prediction_type="epsilon",
        )
        # "trailing" spacing: the first DDIM step starts at the noisiest training step (K-1).
        self.ddim_scheduler = DDIMScheduler.from_config(
            self.noise_scheduler.config, timestep_spacing="trailing"
        )

    # -- helpers ----------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    @property
    def obs_keys(self) -> tuple[str, ...]:
        """The observation keys the method reads (what the data set loads and the env renders)."""
        return self._obs_keys

    def fit_normalizer(self, data: dict[str, np.ndarray]) -> None:
        """Fit on the demonstrations' per-step arrays: action [N, A], proprio [N, D], tactile [N, PC, H, W]."""
        self.normalizer.fit({k: data[k] for k in self.normalizer.keys})

    def _prepare_obs(self, obs: dict[str, Tensor]) -> dict[str, Tensor]:
        out: dict[str, Tensor] = {}
        to = self.config.n_obs_steps
        for k in self.obs_keys:
            if k not in obs:
                raise ValueError(f"observation batch has no key {k!r} (needs {list(self.obs_keys)})")
            x = torch.as_tensor(obs[k]).to(self.device)
            if x.dim() < 3 or x.shape[1] != to:
                raise ValueError(
                    f"obs[{k!r}] must be [B, n_obs_steps={to}, ...], got {tuple(x.shape)}"
                )
            if k in ("tactile", "proprio"):
                x = self.normalizer.normalize(k, x)
            out[k] = x
        return out

    # -- training ---------------------------------------------------------------------------
    def compute_loss(self, batch: dict[str, Any], update_index: int = 1) -> tuple[Tensor, dict[str, float]]:
        """Total loss and named terms: loss = loss_diffusion + sum of the method's named losses
        (Eq. 8 with L_policy = loss_diffusion; ViTaS adds loss_con = lambda L_CON and
        loss_recon + loss_kl = mu L_VAE). Logged as losses/<name>, losses/total."""
        obs = self._prepare_obs(batch["obs"])
        if self.training and self.config.random_shift:
            for k in [k for k in obs if k in CAMERAS]:  # [B, To, H, W, 3]
                obs[k] = random_shift(obs[k], self.config.random_shift)
        action = torch.as_tensor(batch["action"]).to(self.device)
        b = action.shape[0]
        if action.shape[1:] != (self.config.horizon, self.shapes.action_dim):
            raise ValueError(
                f"batch['action'] must be [B, horizon={self.config.horizon}, A={self.shapes.action_dim}], "
                f"got {tuple(action.shape)}"
            )
        info = BatchInfo(update_index=update_index)
        if "episode" in batch and "t" in batch:  # the "time" contrastive variant needs them
            info.episode_id = torch.as_tensor(batch["episode"]).to(self.device)
            info.time_step = torch.as_tensor(batch["t"]).to(self.device)
            info.env_index = torch.zeros_like(info.episode_id)
        out = self.method(obs, info)
        cond = out.features
        x0 = self.normalizer.normalize("action", action)
        noise = torch.randn_like(x0)
        k = torch.randint(0, self.config.num_train_timesteps, (b,), device=x0.device)
        xk = self.noise_scheduler.add_noise(x0, noise, k)  # forward process q(a_k | a_0)
        pred = self.unet(xk, k, cond)
        if "loss_diffusion" in out.losses:
            raise ValueError(f"method {self.method.name!r} returns a loss named 'loss_diffusion' (reserved)")
        losses = {"loss_diffusion": F.mse_loss(pred, noise), **out.losses}
        total = torch.stack(list(losses.values())).sum()
        info_out = {f"losses/{n}": float(v.detach()) for n, v in losses.items()}
        info_out.update({f"losses/{n}": float(v) for n, v in out.metrics.items()})
        info_out["losses/total"] = float(total.detach())
        return total, info_out

    # -- inference --------------------------------------------------------------------------
    @torch.no_grad()
    def sample_trajectory(
        self, obs: dict[str, Tensor], generator: torch.Generator | None = None,
        inference: str | None = None, num_inference_steps: int | None = None,
        ddim_eta: float | None = None, runtime: str | None = None,
    ) -> Tensor:
        """Denoise a full action sequence [B, horizon, A] (unnormalised) for observations [B, To, ...].

        ``runtime``: what runs the U-Net step (SAMPLER_RUNTIMES; default ``self.sampler_runtime``)."""
        inference = inference or self.config.inference
        if inference not in INFERENCE:
            raise ValueError(f"inference={inference!r} is invalid; allowed: {INFERENCE}")
        steps = num_inference_steps or self.config.num_inference_steps
        cond = self.method.encode(self._prepare_obs(obs))
        b = cond.shape[0]
        sched = self.ddim_scheduler if inference == "ddim" else self.noise_scheduler
        if inference == "ddpm":
            steps = self.config.num_train_timesteps
        sched.set_timesteps(steps, device=cond.device)
        eta = self.config.ddim_eta if ddim_eta is None else float(ddim_eta)
        step_kw = {"eta": eta} if inference == "ddim" and eta else {}
        x = torch.randn(
            (b, self.config.horizon, self.shapes.action_dim), generator=generator, device=cond.device
        )
        denoise = self._denoiser(x, sched.timesteps, cond, runtime)
        fast = self._ddim_update(sched, eta) if inference == "ddim" else None
        for i, t in enumerate(sched.timesteps):
            if fast is not None:  # diffusers' DDIM step, bit for bit, without its per-call Python
                x = fast.step(i, denoise(x, i), x, generator)
            else:
                x = sched.step(denoise(x, i), t, x, generator=generator, **step_kw).prev_sample
        return self.normalizer.unnormalize("action", x)

    def _ddim_update(self, sched: Any, eta: float) -> DDIMUpdate | None:
        """``DDIMUpdate`` for the schedule ``sched`` is set to, cached per (steps, eta)."""
        key = (tuple(int(t) for t in sched.timesteps), float(eta))
        cache = self.__dict__.setdefault("_ddim_updates", {})
        if key not in cache:
            cache.clear()
            cache[key] = DDIMUpdate.for_scheduler(sched, eta)
        return cache[key]

    def _denoiser(self, x: Tensor, timesteps: Tensor, cond: Tensor, runtime: str | None):
        """``eps = denoise(x, i)``: the U-Net at the schedule's step i, on ``runtime``.

        Every step's FiLM is computed up front (``precompute_packed_films``); the step runs on
        ONNX Runtime, a TorchScript trace or eagerly (SAMPLER_RUNTIMES; "auto" = onnx where
        possible, else trace; a failed onnx export or trace falls back with a warning).
        """
        runtime = runtime or self.sampler_runtime
        if runtime not in SAMPLER_RUNTIMES:
            raise ValueError(f"sampler runtime {runtime!r} is invalid; allowed: {SAMPLER_RUNTIMES}")
        if runtime == "onnx" and (x.device.type != "cpu" or not onnx_step.available()):
            raise ValueError("sampler runtime 'onnx' needs a CPU policy and onnxruntime + onnx "
                             f"installed (device {x.device}, available: {onnx_step.available()})")
        packed = self.unet.precompute_packed_films(timesteps, cond)  # [S, B, F]
        if runtime in ("auto", "onnx") and len(packed):
            step = onnx_step.onnx_step(self.unet, x, packed[0])
            if step is not None:
                self.last_sampler_runtime = "onnx"
                return lambda x, i: step(x, packed[i])
        films = [self.unet.unpack_films(row) for row in packed]
        traced = self.unet.traced_step(x, films[0]) if runtime != "eager" and films else None
        if traced is not None:
            self.last_sampler_runtime = "trace"
            return lambda x, i: traced(x, *(v for pair in films[i] for v in pair))
        self.last_sampler_runtime = "eager"
        return lambda x, i: self.unet(x, timesteps[i], films=films[i])

    @torch.no_grad()
    def predict_action(self, obs: dict[str, Tensor], generator: torch.Generator | None = None, **kw: Any) -> Tensor:
        """Actions to execute [B, n_action_steps, A]: steps To-1 .. To-1+Na of the sampled sequence."""
        traj = self.sample_trajectory(obs, generator=generator, **kw)
        s = self.config.n_obs_steps - 1
        return traj[:, s : s + self.config.n_action_steps]

    def env_action(self, action: np.ndarray, proprio: np.ndarray | None) -> np.ndarray:
        """One predicted action [A] (a row of ``predict_action``) -> the env action [A] in
        [-1, 1], given the raw proprio [D] of the step it is executed at (``action_mode``)."""
        if self.config.action_mode != "delta" and proprio is None:
            raise ValueError(f"action_mode={self.config.action_mode!r} needs the current proprio")
        return to_env_action(action, proprio, self.config.action_mode)

    # -- persistence ------------------------------------------------------------------------
    def config_dict(self) -> dict[str, Any]:
        """JSON-serialisable constructor arguments (stored in checkpoints and bundles), and the
        method's every option as built (``method_config``: ``from_config_dict`` pins a field
        whose default has changed since, ``vitas.methods.registry.pinned_method_options``)."""
        return {"config": asdict(self.config), "shapes": asdict(self.shapes),
                "method_config": self.method.config_dict()}

    @classmethod
    def from_config_dict(cls, d: dict[str, Any]) -> DiffusionPolicy:
        """Rebuild from ``config_dict()`` (method name and options included; no trainer needed)."""
        cfg = dict(d["config"])
        if "encoder" in cfg:
            raise ValueError(
                f"this checkpoint was written before Diffusion Policy took registered methods "
                f"(encoder={cfg['encoder']!r}); retrain it with `vitas train-il --method NAME`"
            )
        cfg["down_dims"] = tuple(cfg["down_dims"])
        shp = dict(d["shapes"])
        shp["cameras"] = tuple(shp.get("cameras", ()))
        if shp.get("tactile") is not None:
            shp["tactile"] = tuple(shp["tactile"])
        config, shapes = DiffusionPolicyConfig(**cfg), PolicyShapes(**shp)
        policy = cls(config, shapes)
        # absent in checkpoints from before 2026-12-21
        pins = method_config_pins(policy.method, d.get("method_config"))
        if pins:  # a method default changed since: rebuild the method as it was trained
            config.method_options = {**config.method_options, **pins}
            policy = cls(config, shapes)
        return policy


# ---------------------------------------------------------------------------------------------
# EMA and checkpoints
# ---------------------------------------------------------------------------------------------
def make_ema(policy: nn.Module, power: float = 0.75, max_decay: float = 0.9999):
    """diffusers EMAModel with DP's warm-up schedule: decay = 1 - (1 + step) ** -power, <= max_decay."""
    from diffusers.training_utils import EMAModel

    return EMAModel(
        policy.parameters(), decay=max_decay, min_decay=0.0, update_after_step=0,
        use_ema_warmup=True, inv_gamma=1.0, power=power,
        foreach=True,  # one multi-tensor lerp instead of a loop over ~200 parameters
    )


def make_optimizer(policy: nn.Module, lr: float, weight_decay: float) -> torch.optim.AdamW:
    """DP's AdamW (betas 0.95, 0.999); fused (one kernel over all parameters) on CPU and CUDA,
    ~3x cheaper than torch's per-tensor loop on a CPU (docs/benchmarks.md)."""
    return torch.optim.AdamW(policy.parameters(), lr=lr, betas=(0.95, 0.999), weight_decay=weight_decay,
                             fused=fused_optimizer(next(policy.parameters()).device))


def update_step(policy: DiffusionPolicy, opt: torch.optim.Optimizer, batch: dict, update_index: int,
                grad_clip: float, ema: Any = None, sched: Any = None) -> tuple[Tensor, dict[str, float]]:
    """One training update: loss (Eq. 8 with L_policy = loss_diffusion), backward, gradient-norm
    clip, optimizer step, then the LR schedule and the EMA if given. Returns (loss, logged terms
    + ``charts/grad_norm``). A non-finite loss raises NonFiniteLoss before anything is changed."""
    loss, info = policy.compute_loss(batch, update_index=update_index)
    if not torch.isfinite(loss):
        raise NonFiniteLoss(f"non-finite loss at update {update_index - 1}: {info}")
    opt.zero_grad(set_to_none=True)
    loss.backward()
    gn = torch.nn.utils.clip_grad_norm_(policy.parameters(), grad_clip, foreach=True)
    opt.step()
    if sched is not None:
        sched.step()
    if ema is not None:
        ema.step(policy.parameters())
    info["charts/grad_norm"] = float(gn)
    return loss, info


def ema_tensors(policy: nn.Module, ema: Any) -> dict[str, Tensor]:
    """EMA shadow weights keyed like ``policy.named_parameters()``."""
    names = [n for n, _ in policy.named_parameters()]
    return {n: p.detach() for n, p in zip(names, ema.shadow_params)}


def load_ema_tensors(policy: nn.Module, ema: Any, tensors: dict[str, Tensor], step: int) -> None:
    names = [n for n, _ in policy.named_parameters()]
    missing = [n for n in names if n not in tensors]
    if missing:
        raise ValueError(f"checkpoint EMA weights lack {missing[:4]}")
    for s, n in zip(ema.shadow_params, names):
        s.data.copy_(tensors[n].to(s))
    ema.optimization_step = int(step)


def ema_policy(policy: DiffusionPolicy, ema: Any) -> DiffusionPolicy:
    """A copy of ``policy`` carrying the EMA weights (buffers, e.g. the normaliser, copied)."""
    p = copy.deepcopy(policy)
    ema.copy_to(p.parameters())
    return p.eval()


def load_policy(path: str, use_ema: bool = True, device: str | torch.device = "cpu") -> DiffusionPolicy:
    """Policy from a training checkpoint (``vitas.checkpoint`` format, kind 'diffusion-policy').

    ``use_ema``: the EMA weights (what DP evaluates) when the checkpoint has them.
    """
    tensors, meta = load_checkpoint(path, kind=POLICY_KIND)
    policy = DiffusionPolicy.from_config_dict(meta["policy"])
    load_module_state(policy, unprefixed("model", tensors), "diffusion policy")
    ema = unprefixed("ema", tensors)
    if use_ema and ema:
        params = dict(policy.named_parameters())
        with torch.no_grad():
            for n, v in ema.items():
                params[n].copy_(v)
    return policy.to(device).eval()
