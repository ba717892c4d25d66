"""Diffusion Policy: schedulers, normaliser, EMA, encoders, persistence, and an overfit check."""

import math

import numpy as np
import pytest
import torch

from vitas.checkpoint import save_checkpoint
from vitas.il.policy import (
    CAMERAS,
    POLICY_KIND,
    DiffusionPolicy,
    DiffusionPolicyConfig,
    Normalizer,
    PolicyShapes,
    ema_tensors,
    load_policy,
    make_ema,
)

TINY_VITAS = dict(encoder_size="small", cvae_size="small", embed_dim=16, latent_dim=8, k=2)
SHAPES = PolicyShapes(action_dim=3, image_size=16, tactile=(6, 8, 8), proprio_dim=4)


def tiny(encoder: str, **kw) -> DiffusionPolicy:
    torch.manual_seed(0)
    cfg = DiffusionPolicyConfig(
        encoder=encoder, horizon=8, n_obs_steps=2, n_action_steps=4, down_dims=(16, 32),
        camera_feature_dim=8, vitas_options=TINY_VITAS if encoder == "vitas" else {}, **kw,
    )
    return DiffusionPolicy(cfg, SHAPES)


def random_batch(b: int = 4, horizon: int = 8, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    obs = {k: torch.randint(0, 256, (b, 2, 16, 16, 3), dtype=torch.uint8, generator=g) for k in CAMERAS}
    obs["tactile"] = torch.randn(b, 2, 6, 8, 8, generator=g)
    obs["proprio"] = torch.randn(b, 2, 4, generator=g)
    return {"obs": obs, "action": torch.rand(b, horizon, 3, generator=g) * 2 - 1}


# ---------------------------------------------------------------------------------------------
# schedulers
# ---------------------------------------------------------------------------------------------
def test_training_schedule_is_squared_cosine_with_100_steps():
    p = tiny("cnn")
    s = p.noise_scheduler
    assert s.config.num_train_timesteps == 100 and s.config.prediction_type == "epsilon"
    assert s.config.clip_sample is True
    # hand computation of squaredcos_cap_v2 (Nichol & Dhariwal 2021, Eq. 17)
    f = lambda t: math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    betas = [min(1 - f((i + 1) / 100) / f(i / 100), 0.999) for i in range(100)]
    abar = np.cumprod(1 - np.array(betas))
    np.testing.assert_allclose(s.alphas_cumprod.numpy(), abar, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("sampler,steps", [("ddim", 16), ("ddim", 8), ("ddpm", 100)])
def test_add_noise_then_denoise_with_the_true_noise_recovers_the_sample(sampler, steps):
    """x_k = add_noise(x0, eps, k); an oracle eps(x_k) = (x_k - sqrt(abar_k) x0) / sqrt(1 - abar_k)
    must make every sampler return x0 (DDIM is deterministic; DDPM's last step has no noise)."""
    p = tiny("cnn")
    sched = p.ddim_scheduler if sampler == "ddim" else p.noise_scheduler
    g = torch.Generator().manual_seed(1)
    x0 = torch.rand(5, 8, 3, generator=g) * 1.8 - 0.9
    abar = sched.alphas_cumprod
    # add_noise is the closed form of q(x_k | x0)
    eps = torch.randn(5, 8, 3, generator=g)
    k = torch.tensor([0, 10, 50, 90, 99])
    xk = p.noise_scheduler.add_noise(x0, eps, k)
    want = abar[k].sqrt()[:, None, None] * x0 + (1 - abar[k]).sqrt()[:, None, None] * eps
    torch.testing.assert_close(xk, want)
    # one step's x0-prediction from the true noise is x0 itself
    for i, t in enumerate(k.tolist()):
        sched.set_timesteps(steps)
        out = sched.step(eps[i : i + 1], t, xk[i : i + 1])
        torch.testing.assert_close(out.pred_original_sample, x0[i : i + 1], atol=5e-4, rtol=0)
    # the full chain from pure noise
    sched.set_timesteps(steps)
    assert len(sched.timesteps) == steps and int(sched.timesteps[0]) == 99  # starts at the noisiest
    x = torch.randn(5, 8, 3, generator=g)
    for t in sched.timesteps:
        a = abar[t]
        x = sched.step((x - a.sqrt() * x0) / (1 - a).sqrt(), t, x, generator=g).prev_sample
    torch.testing.assert_close(x, x0, atol=1e-4, rtol=0)


# ---------------------------------------------------------------------------------------------
# normaliser, EMA, config
# ---------------------------------------------------------------------------------------------
def test_normalizer_known_answer():
    n = Normalizer({"action": (2,), "tactile": (2, 1, 1)})
    act = np.array([[0.0, 5.0], [2.0, 5.0], [1.0, 5.0]], np.float32)  # dim 1 constant
    tac = np.stack([np.full((3, 3), 1.0), np.full((3, 3), 4.0)])[None].repeat(2, 0).astype(np.float32)
    tac[1, 1] = 6.0  # channel 1: values 4 (9x) and 6 (9x): mean 5, std ~1.03
    n.fit({"action": act, "tactile": tac})
    y = n.normalize("action", torch.tensor(act))
    torch.testing.assert_close(y, torch.tensor([[-1.0, 0.0], [1.0, 0.0], [0.0, 0.0]]))
    torch.testing.assert_close(n.unnormalize("action", y), torch.tensor(act))
    t = n.normalize("tactile", torch.tensor(tac))
    assert abs(float(t[:, 1].mean())) < 1e-5 and abs(float(t[:, 1].std()) - 1.0) < 1e-4
    assert torch.allclose(t[:, 0], torch.zeros(1))  # constant channel -> 0 (std clamped)
    with pytest.raises(ValueError, match="tactile"):
        n.fit({"action": act})


def test_ema_uses_dp_warmup_schedule():
    p = tiny("cnn")
    ema = make_ema(p)
    for step in (1, 2, 10, 1000):
        want = min(1 - (1 + (step - 1)) ** -0.75, 0.9999)
        assert ema.get_decay(step) == pytest.approx(want)
    assert ema.get_decay(10**9) == pytest.approx(0.9999)
    names = [n for n, _ in p.named_parameters()]
    assert list(ema_tensors(p, ema)) == names


def test_config_validation():
    with pytest.raises(ValueError, match=r"encoder='resnet'.*allowed"):
        DiffusionPolicyConfig(encoder="resnet")
    with pytest.raises(ValueError, match="exceeds horizon"):
        DiffusionPolicyConfig(horizon=8, n_obs_steps=2, n_action_steps=8)
    with pytest.raises(ValueError, match="horizon=10"):
        DiffusionPolicyConfig(horizon=10, n_action_steps=8, down_dims=(8, 16, 32))
    with pytest.raises(ValueError, match="inference"):
        DiffusionPolicyConfig(inference="euler")
    with pytest.raises(ValueError, match="num_inference_steps"):
        DiffusionPolicyConfig(num_inference_steps=200)
    with pytest.raises(ValueError, match="tactile"):
        DiffusionPolicy(DiffusionPolicyConfig(), PolicyShapes(action_dim=3, tactile=None))


# ---------------------------------------------------------------------------------------------
# encoders: losses and shapes
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("encoder", ["vitas", "cnn", "transformer"])
def test_loss_terms_and_action_shapes(encoder):
    p = tiny(encoder)
    loss, info = p.compute_loss(random_batch(), update_index=1)
    assert torch.isfinite(loss) and loss.requires_grad
    terms = {k for k in info if k.startswith("losses/loss_")}
    if encoder == "vitas":  # lambda * L_CON + mu * L_VAE added to the diffusion loss
        assert terms == {"losses/loss_diffusion", "losses/loss_con", "losses/loss_recon", "losses/loss_kl"}
    else:
        assert terms == {"losses/loss_diffusion"}
    total = sum(info[t] for t in terms)
    assert info["losses/total"] == pytest.approx(total, rel=1e-5)
    loss.backward()
    grads = [q.grad for n, q in p.named_parameters() if n.startswith("encoder.") and q.grad is not None]
    assert grads and any(float(g.abs().sum()) > 0 for g in grads)  # end-to-end into the encoder
    p.eval()
    obs = {k: v[:2] for k, v in random_batch()["obs"].items()}
    assert p.predict_action(obs).shape == (2, 4, 3)  # [B, n_action_steps, A]
    assert p.predict_action(obs, inference="ddpm").shape == (2, 4, 3)
    assert p.sample_trajectory(obs, num_inference_steps=4).shape == (2, 8, 3)
    with pytest.raises(ValueError, match="n_obs_steps"):
        p.predict_action({k: v[:, :1] for k, v in obs.items()})


def test_vitas_policy_ignores_the_extra_cameras():
    p = tiny("vitas")
    assert p.obs_keys == ("rgb", "tactile", "proprio")
    assert tiny("cnn").obs_keys == ("rgb", "rgb_wrist", "rgb_side", "proprio")


def test_checkpoint_round_trip_keeps_normalizer_and_ema(tmp_path):
    p = tiny("vitas")
    p.fit_normalizer({"action": np.random.rand(50, 3) * 4 - 2, "proprio": np.random.rand(50, 4),
                      "tactile": np.random.rand(50, 6, 8, 8)})
    ema = make_ema(p)
    with torch.no_grad():
        for q in p.parameters():
            q.add_(0.01)
    ema.step(p.parameters())
    tensors = {f"model/{k}": v for k, v in p.state_dict().items()}
    tensors.update({f"ema/{k}": v for k, v in ema_tensors(p, ema).items()})
    save_checkpoint(tmp_path / "step_1", tensors, {"policy": p.config_dict()}, kind=POLICY_KIND)
    raw = load_policy(tmp_path / "step_1", use_ema=False)
    for k, v in p.state_dict().items():
        torch.testing.assert_close(raw.state_dict()[k], v)
    assert float(raw.normalizer.action_scale.sub(p.normalizer.action_scale).abs().max()) == 0
    obs = {k: v[:1] for k, v in random_batch()["obs"].items()}
    p.eval()
    a = p.predict_action(obs, generator=torch.Generator().manual_seed(3))
    b = raw.predict_action(obs, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(a, b)
    with_ema = load_policy(tmp_path / "step_1", use_ema=True)
    for (n, q), s in zip(with_ema.named_parameters(), ema.shadow_params):
        torch.testing.assert_close(q, s, msg=n)


# ---------------------------------------------------------------------------------------------
# overfit: the loss falls and sampled actions approach the demonstrated ones
# ---------------------------------------------------------------------------------------------
OVERFIT_TOLERANCE = 0.25  # mean |a_sampled - a_demo| over all windows, actions span [-0.8, 0.8]


def synthetic_demos(n_ep: int = 2, t: int = 12) -> list[dict[str, np.ndarray]]:
    """Each episode: one image colour + tactile level (which episode), proprio = phase,
    actions = a distinct smooth curve (needs the observation to be told apart)."""
    colours = np.array([[230, 20, 20], [20, 20, 230], [20, 230, 20]], np.uint8)
    rng = np.random.default_rng(0)
    eps = []
    for i in range(n_ep):
        s = np.arange(t)
        img = np.broadcast_to(colours[i], (t, 16, 16, 3)).copy()
        eps.append({
            "rgb": img, "rgb_wrist": img, "rgb_side": img,
            "tactile": (i + 0.1 * rng.standard_normal((t, 6, 8, 8))).astype(np.float32),
            "proprio": np.stack([s / t, np.zeros(t), np.ones(t), -s / t], 1).astype(np.float32),
            "action": np.stack([0.8 * np.sin(0.5 * s + 2.5 * i), 0.6 * np.cos(0.4 * s + 2 * i),
                                np.full(t, 0.5 - i)], 1).clip(-0.8, 0.8).astype(np.float32),
        })
    return eps


def _overfit(steps: int, cosine: bool = False) -> tuple[float, float, float, float]:
    """Train the ViTaS policy on the 10 windows of 2 synthetic demos (full batch, AdamW 3e-3).
    Returns (first loss, last loss, sampled-action MAE before training, MAE after)."""
    torch.set_num_threads(1)
    demos = synthetic_demos()
    torch.manual_seed(0)
    cfg = DiffusionPolicyConfig(
        encoder="vitas", horizon=8, n_obs_steps=2, n_action_steps=4, down_dims=(32, 64),
        vitas_options=TINY_VITAS, num_inference_steps=8,
    )
    p = DiffusionPolicy(cfg, SHAPES)
    p.fit_normalizer({k: np.concatenate([d[k] for d in demos]) for k in ("action", "proprio", "tactile")})
    windows = [(i, s) for i in range(len(demos)) for s in range(12 - 8 + 1)]
    full = {
        "obs": {k: torch.from_numpy(np.stack([demos[i][k][s : s + 2] for i, s in windows]))
                for k in ("rgb", "tactile", "proprio")},
        "action": torch.from_numpy(np.stack([demos[i]["action"][s : s + 8] for i, s in windows])),
    }

    def mae() -> float:
        p.eval()
        pred = p.sample_trajectory(full["obs"], generator=torch.Generator().manual_seed(0))
        p.train()
        return (pred - full["action"]).abs().mean().item()

    before = mae()
    opt = torch.optim.AdamW(p.parameters(), lr=3e-3, weight_decay=1e-6)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps) if cosine else None
    hist = []
    for it in range(steps):
        loss, info = p.compute_loss(full, update_index=it + 1)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if sched is not None:
            sched.step()
        hist.append(info["losses/loss_diffusion"])
    return float(np.mean(hist[:20])), float(np.mean(hist[-20:])), before, mae()


def test_overfit_on_a_handful_of_demos():
    """400 updates: loss falls 5x; DDIM-8 samples within OVERFIT_TOLERANCE (0.25) of the demos."""
    first, last, before, after = _overfit(400)
    assert last < 0.2 * first, (first, last)
    assert after < OVERFIT_TOLERANCE and after < 0.5 * before, (before, after)


@pytest.mark.slow
def test_overfit_longer_reaches_tight_tolerance():
    """1500 updates, cosine LR decay: samples within 0.15 (measured 0.12; actions in [-0.8, 0.8])."""
    first, last, before, after = _overfit(1500, cosine=True)
    assert last < 0.1 * first, (first, last)
    assert after < 0.15, (before, after)
