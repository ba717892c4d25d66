"""ViTaS: encoders + soft fusion contrastive loss (Eqs. 1-5) + CVAE (Eqs. 6-7), and its variants.

The method of the paper lives here: ``ViTaSRepresentation`` and the registry entries of ViTaS,
its named variants and its ablations (Table V). The loss itself is ``vitas.losses``.

``ViTaSRepresentation(spec, ViTaSConfig(...))`` is a ``vitas.methods.base.Method``:
``forward(obs, BatchInfo)`` runs each encoder ONCE and returns the policy features and the named
loss terms of Eq. (8) without L_policy:

  loss_con   = lambda * L_CON      (Eq. 5, the phase u_i picks which encoder L_CON trains)
  loss_recon = mu * MSE(o_cur, o_hat)
  loss_kl    = mu * KL(q(z | o_cur, c) || N(0, I))        (L_VAE = recon + KL, Eq. 7)

and unweighted copies ``raw_loss_*`` in ``metrics``.

Variants of the contrastive term (``variant``):
  "paper"    (default) cross-modal, one encoder per phase. Phase u=1: anchor = vision (detached),
             candidates = tactile, mining = vision (detached): the tactile maps of the K visually
             most similar frames are the positives; only the tactile encoder gets L_CON gradient.
             Phase u=0 swaps the roles.
  "intra"    Eq. (1) read literally (CoCLR-style): anchor and candidates from the TRAINED modality
             (f_t(t_k) . f_t(t_i)), positives mined by the frozen modality.
  "released" the authors' released code: both cross-modal directions averaged in every update
             (no freezing, so the T_switch swap is a no-op). Each direction's anchor is the side
             it trains; its candidates are detached and mine the positives:
             0.5 * (sfc(v, t.detach(), t.detach()) + sfc(t, v.detach(), v.detach())).
             Use with k=5, lambda=0.1, mu=0.01 and the shared head (``vitas-released``).
  "time"     ablation TC: positives are temporal neighbours (same environment and episode,
             |dt| <= tc_window), chosen from BatchInfo; otherwise as "paper".
T_switch defaults to 100 minibatch updates (the released code's swap period; the paper gives none).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vitas.config import check, check_choice, check_float, check_int, split_names
from vitas.losses import multi_positive_nce, phase, soft_fusion_contrastive
from vitas.methods.base import BatchInfo, Method, MethodEntry, MethodOutput
from vitas.nets.cvae import CVAE, CVAE_SIZES
from vitas.nets.encoders import (
    SIZES,
    EarlyFusionEncoder,
    SharedEncoder,
    TactileEncoder,
    VisionEncoder,
)
from vitas.spec import ObsSpec

VARIANTS = ("paper", "intra", "released", "time")
ENCODERS = ("separate", "shared", "fused")


@dataclass
class ViTaSConfig:
    """Hyper-parameters of the ViTaS representation (paper defaults unless noted)."""

    embed_dim: int = 128
    """size of each modality's embedding (the policy feature is their concatenation)"""
    encoder_size: str = "paper"
    """conv widths of the encoders: 'paper' (released code) or 'small' (CPU preset)"""
    cvae_size: str = "paper"
    """conv widths of the CVAE: 'paper' or 'small'"""
    latent_dim: int = 0
    """size of the CVAE latent z; 0: the CVAE size's own (paper 256 as released, small 64)"""
    k: int = 10
    """K, positives per sample in the soft fusion contrastive loss (self included); paper: 10"""
    tau: float = 0.1
    """temperature of the contrastive logits"""
    t_switch: int = 100
    """T_switch of Eq. (5): minibatch updates per phase"""
    lam: float = 1.0
    """lambda, weight of L_CON in Eq. (8); 0 disables the contrastive term (ablation S)"""
    mu: float = 0.1
    """mu, weight of L_VAE in Eq. (8)"""
    variant: str = "paper"
    """contrastive variant: 'paper', 'intra', 'released' or 'time' (see module docstring)"""
    use_tactile: bool = True
    """False = ablation TA: no tactile input, image encoder only (and no contrastive term)"""
    encoder: str = "separate"
    """'separate': a vision and a tactile encoder (the paper's method); 'fused': ablation U as
    the paper defines it, touch resampled to the image grid and stacked with the image channels,
    ONE encoder and ONE embedding (so there is no second modality to contrast: L_CON is off and
    the CVAE conditions on that embedding); 'shared': one set of encoder weights applied to image
    and touch separately (two embeddings, L_CON on)"""
    unified: bool = False
    """legacy spelling of encoder='shared' (configs saved before 2026-12-16); keep it False"""
    use_cvae: bool = True
    """False = ablation C: no CVAE"""
    cvae_batch: int = 0
    """L_VAE on only the first ``cvae_batch`` samples of each minibatch (0: all, the paper).
    Trainers' minibatches are random subsets, so this is an unbiased estimate of the same loss
    at a fraction of the CVAE's cost (the CVAE is half of a small-size update on a CPU)"""
    use_proprio: bool = True
    """append the flattened proprioception to the policy feature when the task has it"""
    tc_window: int = 2
    """time-contrastive ablation: positives within +-tc_window steps of the same episode"""
    tc_segment: int = 16
    """time-contrastive ablation: trainers build its minibatches from contiguous trajectory
    segments of this many steps (``Method.minibatch_segment``), so that the neighbours of every
    sample away from a segment's ends are in its minibatch; must divide the minibatch size"""
    projection: bool = True
    """contrast per-modality projections g(x) = BatchNorm(Linear(x)) of the embeddings instead
    of the raw embeddings (SimCLR-style head; removes the batch's common mode, without which
    freshly initialised image embeddings are all nearly parallel and L_CON cannot start)"""
    projection_shared: bool = False
    """the released code's head instead: ONE Linear for both modalities (orthogonal init, zero
    bias), output L2-normalised (``vitas-released`` sets it). The release projects the
    flattened 8x8x256 token maps (16384 -> 1024); vitas projects the embeddings it contrasts"""
    proj_dim: int = 0
    """output size of the projection head(s); 0: embed_dim"""
    block_con_grad: bool = False
    """the paper's Fig. 6 (c) ablation: L_CON gives no gradient to the encoders (it still trains
    the projection heads); policy and CVAE losses still train the encoders"""
    block_vae_grad: bool = False
    """the paper's Fig. 6 (c) ablation: L_VAE gives no gradient to the encoders (the condition c
    is detached); the CVAE's own networks still train"""
    extra_cameras: tuple[str, ...] = ()
    """a vitas variant, not the paper's method: cameras besides the head camera 'rgb' (keys of
    ``ObsSpec.cameras``, e.g. the demonstrations' ``rgb_wrist``), each encoded by its own vision
    encoder (same architecture) whose embedding is appended to the policy feature. They take
    no part in L_CON or the CVAE (which keep the head camera and touch); only the policy loss
    trains them. () = the paper's method"""

    def __post_init__(self) -> None:
        check_int("embed_dim", self.embed_dim, lo=1)
        check_choice("encoder_size", self.encoder_size, sorted(SIZES))
        check_choice("cvae_size", self.cvae_size, sorted(CVAE_SIZES))
        check_int("latent_dim", self.latent_dim, lo=0)
        check_int("k", self.k, lo=1)  # and <= the minibatch size: check_minibatch_size
        check_float("tau", self.tau, lo=0.0, lo_open=True)
        check_int("t_switch", self.t_switch, lo=1)
        check_float("lam", self.lam, lo=0.0)
        check_float("mu", self.mu, lo=0.0)
        check_choice("variant", self.variant, VARIANTS)
        check_int("cvae_batch", self.cvae_batch, lo=0)  # 0: the whole minibatch
        check_int("tc_window", self.tc_window, lo=0)
        check_choice("encoder", self.encoder, ENCODERS)
        check_int("tc_segment", self.tc_segment, lo=1)
        check_int("proj_dim", self.proj_dim, lo=0)
        for flag in ("use_tactile", "unified", "use_cvae", "use_proprio", "projection",
                     "projection_shared", "block_con_grad", "block_vae_grad"):
            check(isinstance(getattr(self, flag), bool), flag, getattr(self, flag), "true | false")
        if self.unified:  # legacy spelling of the weight-shared two-branch encoder
            if self.encoder not in ("separate", "shared"):
                raise ValueError(
                    f"unified=True (the legacy name of encoder='shared') contradicts "
                    f"encoder={self.encoder!r}; allowed: drop unified, or encoder='shared'"
                )
            self.encoder = "shared"
        self.unified = self.encoder == "shared"
        cams = split_names(self.extra_cameras)  # key=value form: extra_cameras=rgb_wrist,rgb_side
        check(isinstance(cams, (tuple, list)) and all(isinstance(c, str) and c for c in cams)
              and len(set(cams)) == len(cams) and "rgb" not in cams,
              "extra_cameras", cams, "distinct camera keys other than 'rgb' (e.g. rgb_wrist)")
        self.extra_cameras = tuple(cams)
        if self.encoder != "separate" and not self.use_tactile:
            raise ValueError(f"encoder={self.encoder!r} needs use_tactile=True")


class SharedProjection(nn.Module):
    """The released contrastive head (``InfoNCELoss.projector``): one Linear applied to both
    modalities, orthogonal weights and zero bias, then L2 normalisation. [B, D] -> [B, P]."""

    def __init__(self, d: int, p: int):
        super().__init__()
        self.linear = nn.Linear(d, p)
        nn.init.orthogonal_(self.linear.weight)
        nn.init.zeros_(self.linear.bias)

    def forward(self, x: Tensor) -> Tensor:
        return F.normalize(self.linear(x), dim=1)


class ViTaSRepresentation(Method):
    """Vision + tactile encoders, soft fusion contrastive loss and CVAE, for one ObsSpec."""

    name = "vitas"
    supports_autocast = True  # encoders and CVAE nets under self.autocast(); losses in float32

    def __init__(self, spec: ObsSpec, config: ViTaSConfig | None = None):
        super().__init__(spec)
        cfg = self.config = config or ViTaSConfig()
        if spec.rgb is None:
            raise ValueError("ViTaS needs an 'rgb' observation")
        if cfg.use_tactile and spec.tactile is None:
            raise ValueError("ViTaS needs a 'tactile' observation (or use_tactile=False)")
        f, h, w, _ = spec.rgb
        d = cfg.embed_dim
        self.shared_encoder: SharedEncoder | None = None
        self.fusion_encoder: EarlyFusionEncoder | None = None
        self.vision: VisionEncoder | None = None
        self.tactile: TactileEncoder | None = None
        if cfg.encoder != "separate":
            assert spec.tactile is not None
            if h != w:
                raise ValueError(f"rgb frames must be square, got {h}x{w}")
            args = (f, h, spec.tactile_pads, spec.tactile_channels, d, cfg.encoder_size)
            if cfg.encoder == "shared":
                self.shared_encoder = SharedEncoder(*args)
            else:
                self.fusion_encoder = EarlyFusionEncoder(*args)
        else:
            self.vision = VisionEncoder.from_spec(spec, d, cfg.encoder_size)
            if cfg.use_tactile:
                self.tactile = TactileEncoder.from_spec(spec, d, cfg.encoder_size)
        n_mod = 2 if (cfg.use_tactile and cfg.encoder != "fused") else 1  # embeddings
        missing = [c for c in cfg.extra_cameras if c not in spec.cameras]
        if missing:
            raise ValueError(
                f"extra_cameras {missing} are not in the observation spec; its extra cameras: "
                f"{spec.cameras} (PPO tasks have only 'rgb'; demonstrations from `vitas collect` "
                f"have rgb_wrist and rgb_side)"
            )
        # the extra-camera variant: one vision encoder per extra camera, policy feature only
        self.extra_vision = nn.ModuleDict(
            {c: VisionEncoder.from_spec(spec, d, cfg.encoder_size) for c in cfg.extra_cameras}
        )
        self.proprio_dim = (
            spec.proprio[0] * spec.proprio[1] if (cfg.use_proprio and spec.proprio) else 0
        )
        self.feature_dim = (n_mod + len(cfg.extra_cameras)) * d + self.proprio_dim
        self.cvae = (
            CVAE(n_mod * d, h, cfg.latent_dim, size=cfg.cvae_size) if cfg.use_cvae else None
        )
        self.contrastive = cfg.lam > 0 and n_mod == 2  # two embeddings to contrast
        # contrastive projection heads (one per modality; each belongs to its modality's side,
        # so a frozen phase freezes its head too). Not used for the policy features.
        self.proj_v: nn.Module = nn.Identity()
        self.proj_t: nn.Module = nn.Identity()
        self.proj_shared: SharedProjection | None = None  # the released head, both modalities
        p = cfg.proj_dim or d
        if self.contrastive and cfg.projection and cfg.projection_shared:
            self.proj_shared = SharedProjection(d, p)
        elif self.contrastive and cfg.projection:
            self.proj_v = nn.Sequential(nn.Linear(d, p), nn.BatchNorm1d(p))
            self.proj_t = nn.Sequential(nn.Linear(d, p), nn.BatchNorm1d(p))

    def project(self, v: Tensor, t: Tensor) -> tuple[Tensor, Tensor]:
        """The projection heads: vision and tactile embeddings [B, D] -> [B, P] each."""
        if self.proj_shared is not None:
            return self.proj_shared(v), self.proj_shared(t)
        return self.proj_v(v), self.proj_t(t)

    # -- encoders -------------------------------------------------------------------------------
    def embed(self, obs: dict[str, Tensor]) -> tuple[Tensor, Tensor | None]:
        """Modality embeddings: vision [B, D] and tactile [B, D] (None without touch, and for
        encoder='fused', whose one embedding of both modalities is returned first)."""
        with self.autocast():  # bfloat16 convs/linears when a compute dtype is set; else a no-op
            if self.fusion_encoder is not None:
                v, t = self.fusion_encoder(obs["rgb"], obs["tactile"]), None
            elif self.shared_encoder is not None:
                v, t = self.shared_encoder(obs["rgb"], obs["tactile"])
            else:
                assert self.vision is not None
                v = self.vision(obs["rgb"])
                t = self.tactile(obs["tactile"]) if self.tactile is not None else None
        return v.float(), (t.float() if t is not None else None)  # losses and heads: float32

    def contrastive_embeddings(self, obs: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """The spaces L_CON compares: projected vision and tactile embeddings, [B, D] each."""
        v, t = self.embed(obs)
        if t is None:
            raise ValueError("no tactile embedding (use_tactile=False)")
        return self.project(v, t)

    def _features(self, obs: dict[str, Tensor], v: Tensor, t: Tensor | None) -> Tensor:
        parts = [v] if t is None else [v, t]
        if len(self.extra_vision):  # variant extra_cameras: [B, D] per camera, in config order
            with self.autocast():
                parts += [net(obs[c]).float() for c, net in self.extra_vision.items()]
        if self.proprio_dim:
            parts.append(obs["proprio"].float().flatten(1))
        return torch.cat(parts, dim=1)

    def encode(self, obs: dict[str, Tensor]) -> Tensor:
        """Policy features [B, feature_dim] = concat(vision, tactile[, extra cameras][, proprio])."""
        v, t = self.embed(obs)
        return self._features(obs, v, t)

    # -- losses ---------------------------------------------------------------------------------
    def _temporal_positives(self, info: BatchInfo, b: int, device: torch.device) -> Tensor:
        if info.env_index is None or info.time_step is None or info.episode_id is None:
            raise ValueError(
                "variant='time' needs BatchInfo.env_index, time_step and episode_id for every sample"
            )
        env, ts, ep = (x.to(device).reshape(b) for x in (info.env_index, info.time_step, info.episode_id))
        same = (env[:, None] == env[None, :]) & (ep[:, None] == ep[None, :])
        near = (ts[:, None] - ts[None, :]).abs() <= self.config.tc_window
        return same & near  # the diagonal is always True, so every row has a positive

    def contrastive_loss(self, v: Tensor, t: Tensor, info: BatchInfo) -> tuple[Tensor, int]:
        """L_CON for this update (Eq. 5) and the phase u used. v, t: [B, D] embeddings."""
        return self._contrastive_terms(*self.project(v, t), info)

    def _contrastive_terms(self, v: Tensor, t: Tensor, info: BatchInfo) -> tuple[Tensor, int]:
        """L_CON and u on already projected embeddings v, t [B, D]."""
        cfg = self.config
        u = phase(info.update_index, cfg.t_switch)
        if cfg.variant == "released":  # both directions, every update, nothing frozen
            # as released (InfoNCELoss.contrastive_loss(q, k), symmetrised): the anchor q is the
            # side being trained, the candidates k are detached and choose the positives (k.k^T)
            td, vd = t.detach(), v.detach()
            loss = 0.5 * (
                soft_fusion_contrastive(v, td, td, cfg.k, cfg.tau)
                + soft_fusion_contrastive(t, vd, vd, cfg.k, cfg.tau)
            )
            return loss, u
        # frozen = the mining modality (no L_CON gradient); trained = the other one
        frozen, trained = (v, t) if u == 1 else (t, v)
        if cfg.variant == "time":
            pos = self._temporal_positives(info, v.shape[0], v.device)
            return multi_positive_nce(frozen.detach(), trained, pos, cfg.tau), u
        if cfg.variant == "intra":  # Eq. (1) literally: f_t(t_k) . f_t(t_i), positives by vision
            return soft_fusion_contrastive(trained, trained, frozen.detach(), cfg.k, cfg.tau), u
        # "paper": Eqs. (1)-(2) cross-modal: anchor = frozen modality, candidates = trained one
        return soft_fusion_contrastive(frozen.detach(), trained, frozen.detach(), cfg.k, cfg.tau), u

    @staticmethod
    def current_frame(obs: dict[str, Tensor]) -> Tensor:
        """o_cur: the newest frame of the stack, uint8 [B,F,H,W,3] -> float [B,3,H,W] in [0,1]."""
        return obs["rgb"][:, -1].permute(0, 3, 1, 2).float().div(255.0)

    def forward(self, obs: dict[str, Tensor], info: BatchInfo) -> MethodOutput:
        cfg = self.config
        v, t = self.embed(obs)  # the ONE encoder forward pass of this minibatch
        out = MethodOutput(features=self._features(obs, v, t))
        rv, rt = v, t  # the space retrieval is measured in: L_CON's (projected) one
        if self.contrastive:
            assert t is not None
            if cfg.block_con_grad:  # Fig. 6 (c): L_CON stops at the projection heads
                rv, rt = self.project(v.detach(), t.detach())
            else:
                rv, rt = self.project(v, t)
            con, u = self._contrastive_terms(rv, rt, info)
            out.losses["loss_con"] = cfg.lam * con
            out.metrics["raw_loss_con"] = con.detach()
            out.metrics["phase"] = torch.tensor(float(u))
        if rt is not None:
            with torch.no_grad():  # vision -> touch top-1 retrieval within the minibatch
                sim = F.normalize(rv, dim=1) @ F.normalize(rt, dim=1).T
                hits = sim.argmax(1) == torch.arange(rv.shape[0], device=rv.device)
                out.metrics["retrieval_v2t_top1"] = hits.float().mean()
        if self.cvae is not None:
            c = v if t is None else torch.cat([v, t], dim=1)  # fused feature c: grads to both
            if cfg.block_vae_grad:  # Fig. 6 (c): L_VAE trains the CVAE only
                c = c.detach()
            n = min(cfg.cvae_batch, c.shape[0]) if cfg.cvae_batch else c.shape[0]
            c = c[:n]  # cvae_batch: an unbiased subsample of the (shuffled) minibatch
            frame = self.current_frame({"rgb": obs["rgb"][:n]})
            with self.autocast():  # the CVAE's nets in bfloat16 if set; its loss terms in float32
                recon, kl, _ = self.cvae.losses(frame, c)
            out.losses["loss_recon"] = cfg.mu * recon
            out.losses["loss_kl"] = cfg.mu * kl
            out.metrics["raw_loss_recon"] = recon.detach()
            out.metrics["raw_loss_kl"] = kl.detach()
        return out

    @torch.no_grad()
    def reconstruct(
        self, obs: dict[str, Tensor], from_prior: bool = False,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """CVAE reconstruction of the current frame [B, 3, H, W]; ``from_prior`` decodes z ~ N(0, I)
        (drawn from ``generator`` when given: a seeded one makes the draw reproducible; it must
        be on the method's device). Without ``from_prior``, z ~ q(z | o_cur, c) as in training."""
        if self.cvae is None:
            raise ValueError("this representation has no CVAE (use_cvae=False)")
        v, t = self.embed(obs)
        c = v if t is None else torch.cat([v, t], dim=1)
        if from_prior:
            return self.cvae.sample(c, generator)
        return self.cvae(self.current_frame(obs), c)[0]

    def config_dict(self) -> dict[str, Any]:
        return asdict(self.config)

    def minibatch_segment(self) -> int:
        """``tc_segment`` for the time-contrastive variant (its positives are temporal
        neighbours), 0 for every other variant (shuffled samples)."""
        uses_time = self.contrastive and self.config.variant == "time"
        return self.config.tc_segment if uses_time else 0

    def check_minibatch_size(self, minibatch_size: int) -> None:
        super().check_minibatch_size(minibatch_size)
        if self.config.k > minibatch_size:
            raise ValueError(
                f"method option k={self.config.k} (positives per sample) is larger than "
                f"minibatch_size={minibatch_size}; allowed: k <= minibatch_size"
            )
        seg = self.minibatch_segment()
        if seg and minibatch_size % seg:
            raise ValueError(
                f"method option tc_segment={seg} does not divide minibatch_size="
                f"{minibatch_size}; allowed: a divisor of the minibatch size"
            )


# ---------------------------------------------------------------------------------------------
# registry entries: ViTaS, its named variants and ablations (Table V), the plain-CNN reference.
# Every name builds a ViTaSRepresentation; they only change defaults, so ``--method
# vitas-no-cvae`` and ``--method vitas --method-options use_cvae=False`` are the same.
# ---------------------------------------------------------------------------------------------
# cpu preset: the small encoder / CVAE widths (vitas.nets: ~8x fewer FLOPs) and the released
# code's loss weights (lambda 0.1, mu 0.01 instead of the paper's 1 and 0.1): with the paper's
# weights the 13.5-minute main job plateaued at 10-30% evaluation success (three attempts); with
# these it reaches 100% (docs/training.md). Ablations keep what defines them (S: lambda stays 0).
# paper preset: the defaults above (paper sizes and weights).
_SMALL = {"encoder_size": "small", "cvae_size": "small"}
_CPU = {**_SMALL, "lam": 0.1, "mu": 0.01}

# name -> (defaults over ViTaSConfig, family, description, paper reference, cpu preset options)
_VARIANTS: dict[str, tuple[dict[str, Any], str, str, str, dict[str, Any]]] = {
    "vitas": ({}, "vitas", "ViTaS: soft fusion contrastive + CVAE, one encoder per phase",
              "ViTaS, Sec. III", _CPU),
    "vitas-released": (
        {"variant": "released", "k": 5, "lam": 0.1, "mu": 0.01, "projection_shared": True,
         "proj_dim": 1024}, "vitas",
        ("ViTaS as in the authors' released code (both directions every update, K=5, lambda=0.1, "
         "mu=0.01, one shared Linear->1024 + L2 projection head)"),
        "released code (notes)", _CPU,
    ),
    "vitas-intra": ({"variant": "intra"}, "vitas",
                    "ViTaS with Eq. (1) read literally (intra-modal logits, CoCLR-style)", "Eq. (1)", _CPU),
    "vitas-no-tactile": ({"use_tactile": False}, "ablation",
                         "ablation TA: no tactile input, image encoder only", "Table V, TA", _CPU),
    "vitas-unified": ({"encoder": "fused"}, "ablation",
                      ("ablation U: image and touch concatenated into one encoder, one "
                       "embedding (no L_CON)"), "Table V, U", _CPU),
    "vitas-shared-encoder": ({"encoder": "shared"}, "ablation",
                             ("one set of encoder weights for image and touch, two "
                              "embeddings (the former ablation U)"), "variant of Table V, U", _CPU),
    "vitas-no-contrastive": ({"lam": 0.0}, "ablation",
                             "ablation S: without the soft fusion contrastive loss", "Table V, S",
                             {k: v for k, v in _CPU.items() if k != "lam"}),
    "vitas-no-cvae": ({"use_cvae": False}, "ablation", "ablation C: without the CVAE",
                      "Table V, C", _CPU),
    "vitas-time-contrastive": (
        {"variant": "time"}, "ablation",
        "ablation TC: temporal neighbours as positives instead of top-K", "Table V, TC", _CPU,
    ),
    "vitas-block-con-grad": (
        {"block_con_grad": True}, "ablation",
        "L_CON blocked from the encoders (it trains only its heads); CVAE and policy train them",
        "Fig. 6 (c), Sec. IV-E", _CPU,
    ),
    "vitas-block-cvae-grad": (
        {"block_vae_grad": True}, "ablation",
        "L_VAE blocked from the encoders (the CVAE itself still trains); L_CON and policy train them",
        "Fig. 6 (c), Sec. IV-E", _CPU,
    ),
    "cnn": (
        {"lam": 0.0, "use_cvae": False}, "reference",
        "plain CNN encoders (vision + touch concatenated), no auxiliary loss", "reference point",
        {"encoder_size": "small"},
    ),
}


def _factory(name: str, defaults: dict[str, Any]):
    def build(spec: ObsSpec, **options: Any) -> ViTaSRepresentation:
        valid = set(ViTaSConfig.__dataclass_fields__)
        unknown = sorted(set(options) - valid)
        if unknown:
            raise ValueError(f"unknown option(s) {unknown} for method {name!r}; valid: {sorted(valid)}")
        rep = ViTaSRepresentation(spec, ViTaSConfig(**{**defaults, **options}))
        rep.name = name
        return rep

    build.__name__ = build.__qualname__ = f"build_{name.replace('-', '_')}"
    return build


CITATION = (
    "Y. Tian, S. Cheng, T. Wei, T. Zhou, Y. Zhang, Z. Liu, Q. Han, Z. Yuan, H. Xu. \"ViTaS: Visual "
    "Tactile Soft Fusion Contrastive Learning for Visuomotor Learning.\" arXiv:2602.11643, 2026."
)

METHODS: tuple[MethodEntry, ...] = tuple(
    MethodEntry(name, _factory(name, defaults), family, desc, ref, presets={"cpu": cpu, "paper": {}},
                citation=CITATION if name != "cnn" else "")
    for name, (defaults, family, desc, ref, cpu) in _VARIANTS.items()
)
