"""Diffusion Policy: schedulers, normaliser, EMA, methods as encoders, the executed action
window, persistence, and an overfit check."""

import math

import numpy as np
import pytest
import torch

from vitas.checkpoint import save_checkpoint
from vitas.il.evaluate import rollout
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
    random_shift,
)
from vitas.methods.base import BatchInfo

TINY_VITAS = {
    "encoder_size": "small", "cvae_size": "small", "embed_dim": 16, "latent_dim": 8, "k": 2
}
TINY_OPTIONS = {"vitas": TINY_VITAS, "dp-cnn": {"feature_dim": 8}, "dp-transformer": {"feature_dim": 8}}
SHAPES = PolicyShapes(action_dim=3, image_size=16, tactile=(6, 8, 8), proprio_dim=4,
                      cameras=("rgb_wrist", "rgb_side"))


def tiny(method: str, method_options: dict | None = None, **kw) -> DiffusionPolicy:
    torch.manual_seed(0)
    kw = {"horizon": 8, "n_obs_steps": 2, "n_action_steps": 4, **kw}
    opts = TINY_OPTIONS.get(method, {}) if method_options is None else method_options
    cfg = DiffusionPolicyConfig(method=method, method_options=opts, down_dims=(16, 32), **kw)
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
    p = tiny("dp-cnn")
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
    p = tiny("dp-cnn")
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
    p = tiny("dp-cnn")
    ema = make_ema(p)
    for step in (1, 2, 10, 1000):
        want = min(1 - (1 + (step - 1)) ** -0.75, 0.9999)
        assert ema.get_decay(step) == pytest.approx(want)
    assert ema.get_decay(10**9) == pytest.approx(0.9999)
    names = [n for n, _ in p.named_parameters()]
    assert list(ema_tensors(p, ema)) == names


def test_config_validation():
    with pytest.raises(ValueError, match=r"unknown method 'resnet'; valid methods: .*dp-cnn"):
        DiffusionPolicyConfig(method="resnet")
    with pytest.raises(ValueError, match="exceeds horizon"):
        DiffusionPolicyConfig(horizon=8, n_obs_steps=2, n_action_steps=8)
    with pytest.raises(ValueError, match="horizon=10"):
        DiffusionPolicyConfig(horizon=10, n_action_steps=8, down_dims=(8, 16, 32))
    with pytest.raises(ValueError, match="inference"):
        DiffusionPolicyConfig(inference="euler")
    with pytest.raises(ValueError, match="num_inference_steps"):
        DiffusionPolicyConfig(num_inference_steps=200)
    with pytest.raises(ValueError, match="tactile"):  # the method's own check
        DiffusionPolicy(DiffusionPolicyConfig(method_options=TINY_VITAS), PolicyShapes(action_dim=3, tactile=None))
    with pytest.raises(ValueError, match="unknown option"):
        tiny("dp-cnn", {"not_an_option": 1})
    with pytest.raises(ValueError, match="random_shift"):
        DiffusionPolicyConfig(random_shift=-1)
    with pytest.raises(ValueError, match="ddim_eta"):
        DiffusionPolicyConfig(ddim_eta=1.5)


# ---------------------------------------------------------------------------------------------
# training-only image augmentation and the DDIM eta
# ---------------------------------------------------------------------------------------------
def test_random_shift_is_a_replicate_padded_crop_shared_by_the_frames():
    """Against a second implementation: replicate-pad by p, crop H x W at (p + dy, p + dx)."""
    x = torch.randint(0, 256, (5, 2, 12, 10, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
    y = random_shift(x, 3, generator=torch.Generator().manual_seed(7))
    shift = torch.randint(-3, 4, (5, 2), generator=torch.Generator().manual_seed(7))
    assert y.shape == x.shape and y.dtype == torch.uint8
    padded = torch.nn.functional.pad(x.permute(0, 1, 4, 2, 3).float().flatten(0, 1), (3, 3, 3, 3), mode="replicate")
    padded = padded.unflatten(0, (5, 2)).permute(0, 1, 3, 4, 2)  # [B, T, H+6, W+6, C]
    for b, (dy, dx) in enumerate(shift.tolist()):
        want = padded[b, :, 3 + dy : 3 + dy + 12, 3 + dx : 3 + dx + 10]
        assert torch.equal(y[b].float(), want)  # both frames of a sample shifted alike
    assert len({tuple(s) for s in shift.tolist()}) > 1  # the samples' shifts differ
    assert random_shift(x, 0) is x
    with pytest.raises(ValueError, match=r"\[B, T, H, W, C\]"):
        random_shift(x[:, 0], 2)


def test_random_shift_applies_in_training_only(monkeypatch):
    """In train mode the method sees random_shift(images) (same RNG draw); in eval mode, and at
    random_shift=0, the loss is exactly the unshifted one."""
    batch = random_batch()
    p0, p4 = tiny("vitas"), tiny("vitas", random_shift=4)
    p4.load_state_dict(p0.state_dict())
    seen = {}
    forward = type(p4.method).forward
    monkeypatch.setattr(type(p4.method), "forward", lambda self, obs, info: (seen.update(rgb=obs["rgb"]), forward(self, obs, info))[1])
    p0.eval(), p4.eval()  # first eval mode (a training call may change the method's state)
    torch.manual_seed(3)
    l0 = p0.compute_loss(batch)[0]
    torch.manual_seed(3)
    l4 = p4.compute_loss(batch)[0]
    assert torch.equal(seen["rgb"], batch["obs"]["rgb"]) and torch.equal(l0, l4)
    p4.train()
    torch.manual_seed(3)
    p4.compute_loss(batch)
    torch.manual_seed(3)
    assert torch.equal(seen["rgb"], random_shift(batch["obs"]["rgb"], 4))
    assert not torch.equal(seen["rgb"], batch["obs"]["rgb"])


def test_ddim_eta_adds_the_schedulers_noise_and_the_config_sets_the_default():
    p = tiny("dp-cnn", ddim_eta=0.0).eval()
    p.sampler_runtime = "eager"
    obs = random_batch(2)["obs"]
    def run(**kw):
        return p.sample_trajectory(obs, generator=torch.Generator().manual_seed(3), **kw)
    torch.testing.assert_close(run(), run(ddim_eta=0.0), atol=0, rtol=0)
    noisy = run(ddim_eta=1.0)
    assert (noisy - run()).abs().max() > 1e-3
    with torch.no_grad():  # the reference loop: diffusers' DDIM step with eta=1
        g = torch.Generator().manual_seed(3)
        cond = p.method.encode(p._prepare_obs(obs))
        p.ddim_scheduler.set_timesteps(p.config.num_inference_steps)
        x = torch.randn((2, p.config.horizon, 3), generator=g)
        for t in p.ddim_scheduler.timesteps:
            x = p.ddim_scheduler.step(p.unet(x, t, cond), t, x, eta=1.0, generator=g).prev_sample
    torch.testing.assert_close(noisy, p.normalizer.unnormalize("action", x), atol=1e-5, rtol=0)
    p.config.ddim_eta = 1.0  # the config's value is the default
    torch.testing.assert_close(run(), noisy, atol=0, rtol=0)


# ---------------------------------------------------------------------------------------------
# registered methods as encoders: losses and shapes
# ---------------------------------------------------------------------------------------------
# the named losses each method adds to L_diffusion (Eq. 8); a DP encoder adds none
METHOD_LOSSES = {
    "vitas": {"loss_con", "loss_recon", "loss_kl"},
    "m3l": {"loss_recon_image", "loss_recon_tactile"},
    "dp-cnn": set(),
    "dp-transformer": set(),
}


@pytest.mark.parametrize("method", list(METHOD_LOSSES))
def test_loss_terms_and_action_shapes(method):
    p = tiny(method)
    loss, info = p.compute_loss(random_batch(), update_index=1)
    assert torch.isfinite(loss) and loss.requires_grad
    terms = {k for k in info if k.startswith("losses/loss_")}
    assert terms == {"losses/loss_diffusion"} | {f"losses/{n}" for n in METHOD_LOSSES[method]}
    total = sum(info[t] for t in terms)  # L = L_diffusion + the method's named losses
    assert info["losses/total"] == pytest.approx(total, rel=1e-5)
    loss.backward()
    grads = [q.grad for n, q in p.named_parameters() if n.startswith("method.") and q.grad is not None]
    assert grads and any(float(g.abs().sum()) > 0 for g in grads)  # end-to-end into the encoder
    p.eval()
    obs = {k: v[:2] for k, v in random_batch()["obs"].items()}
    assert p.predict_action(obs).shape == (2, 4, 3)  # [B, n_action_steps, A]
    assert p.predict_action(obs, inference="ddpm").shape == (2, 4, 3)
    assert p.sample_trajectory(obs, num_inference_steps=4).shape == (2, 8, 3)
    with pytest.raises(ValueError, match="n_obs_steps"):
        p.predict_action({k: v[:, :1] for k, v in obs.items()})


def test_the_loss_is_the_diffusion_loss_plus_the_methods_losses():
    """The total is exactly L_diffusion + sum(method losses): recompute both from the same RNG."""
    p = tiny("vitas")
    batch = random_batch()
    torch.manual_seed(5)
    loss, info = p.compute_loss(batch, update_index=1)
    torch.manual_seed(5)
    obs = p._prepare_obs(batch["obs"])
    out = p.method(obs, BatchInfo(update_index=1))
    x0 = p.normalizer.normalize("action", batch["action"])
    noise = torch.randn_like(x0)
    k = torch.randint(0, 100, (4,))
    diff = torch.nn.functional.mse_loss(p.unet(p.noise_scheduler.add_noise(x0, noise, k), k, out.features), noise)
    want = diff + sum(out.losses.values())
    torch.testing.assert_close(loss, want)
    assert info["losses/loss_diffusion"] == pytest.approx(float(diff.detach()))


@pytest.mark.parametrize("runtime", ["onnx", "trace"])
@pytest.mark.parametrize("sampler", ["ddim", "ddpm"])
@pytest.mark.parametrize("b", [1, 3])
def test_sampled_actions_equal_the_reference_sampler_on_the_same_weights(monkeypatch, sampler, b, runtime):
    """The sampler's speed paths (GEMM convolutions, every step's FiLM computed up front, the
    U-Net step on ONNX Runtime or as a TorchScript trace) give
    the actions of the plain loop (native Conv1d, the U-Net conditioned step by step) for the
    same weights, observation and generator: within 1e-4 (actions in [-1, 1] before
    unnormalising; float32 summation order is the only difference)."""
    from vitas.il.unet import GemmConv1d

    p = tiny("vitas").eval()
    obs = random_batch(b)["obs"]
    fast = p.sample_trajectory(obs, generator=torch.Generator().manual_seed(3), inference=sampler,
                               runtime=runtime)
    p.sampler_runtime = "eager"  # the eager step with the same speed-ups gives the same
    eager = p.sample_trajectory(obs, generator=torch.Generator().manual_seed(3), inference=sampler)
    torch.testing.assert_close(fast, eager, atol=1e-5, rtol=0)
    with torch.no_grad(), monkeypatch.context() as mp:
        mp.setattr(GemmConv1d, "forward", torch.nn.Conv1d.forward)
        g = torch.Generator().manual_seed(3)
        cond = p.method.encode(p._prepare_obs(obs))
        sched = p.ddim_scheduler if sampler == "ddim" else p.noise_scheduler
        sched.set_timesteps(p.config.num_inference_steps if sampler == "ddim" else 100)
        x = torch.randn((b, p.config.horizon, 3), generator=g)
        eta = {"eta": p.config.ddim_eta} if sampler == "ddim" else {}  # DDIM's noise (default 1)
        for t in sched.timesteps:
            x = sched.step(p.unet(x, t, cond), t, x, generator=g, **eta).prev_sample
        ref = p.normalizer.unnormalize("action", x)
    torch.testing.assert_close(fast, ref, atol=1e-4, rtol=0)


def test_policy_reads_the_keys_its_method_reads():
    assert tiny("vitas").obs_keys == ("rgb", "tactile", "proprio")  # the extra cameras unused
    assert tiny("m3l").obs_keys == ("rgb", "tactile", "proprio")
    assert tiny("dp-cnn").obs_keys == ("rgb", "rgb_wrist", "rgb_side", "proprio")  # no touch
    assert tiny("dp-cnn", {"feature_dim": 8, "cameras": "rgb,rgb_side"}).obs_keys == ("rgb", "rgb_side", "proprio")
    assert tiny("dp-cnn", use_proprio=False).obs_keys == ("rgb", "rgb_wrist", "rgb_side")
    p = tiny("dp-cnn")
    assert p.method.feature_dim == 2 * (3 * 8 + 4) == p.feature_dim  # To * (cams * 8 + D)
    assert set(p.normalizer.keys) == {"action", "proprio"}  # no tactile statistics without touch
    assert set(tiny("vitas").normalizer.keys) == {"action", "proprio", "tactile"}


# ---------------------------------------------------------------------------------------------
# the executed action window (issue 19): predicted steps [To-1, To-1+Ta) of the horizon
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("to,ta,horizon", [(2, 8, 16), (3, 5, 8), (1, 4, 8), (2, 7, 8)])
def test_predict_action_executes_steps_to_minus_1_onwards(monkeypatch, to, ta, horizon):
    p = tiny("dp-cnn", n_obs_steps=to, n_action_steps=ta, horizon=horizon)
    traj = torch.arange(horizon, dtype=torch.float32)[None, :, None] + torch.tensor([0.0, 100.0])[:, None, None]
    traj = traj.expand(2, horizon, 3)  # sample b, step j: j + 100 b in every action dimension
    monkeypatch.setattr(p, "sample_trajectory", lambda obs, generator=None, **kw: traj)
    out = p.predict_action({})
    want = [[[float(to - 1 + i + 100 * b)] * 3 for i in range(ta)] for b in range(2)]
    assert out.tolist() == want


def test_predict_action_passes_obs_generator_and_options_to_the_sampler(monkeypatch):
    p = tiny("dp-cnn", n_obs_steps=2, n_action_steps=4, horizon=8)
    calls = []

    def fake(obs, generator=None, **kw):
        calls.append((obs, generator, kw))
        return torch.zeros(1, 8, 3)

    monkeypatch.setattr(p, "sample_trajectory", fake)
    obs, g = {"proprio": torch.zeros(1, 2, 4)}, torch.Generator()
    p.predict_action(obs, generator=g, inference="ddpm", num_inference_steps=3)
    p.predict_action(obs)
    assert calls == [(obs, g, {"inference": "ddpm", "num_inference_steps": 3}), (obs, None, {})]
    assert calls[0][0] is obs and calls[0][1] is g


class _CountingEnv:
    """Every observation holds its step index t (rgb value t, proprio [t, ...]); records actions."""

    def __init__(self) -> None:
        self.t, self.actions = 0, []

    def _obs(self) -> dict:
        return {"rgb": np.full((16, 16, 3), self.t, np.uint8), "proprio": np.full(4, self.t, np.float32)}

    def reset(self, seed=None):
        self.t, self.actions = 0, []
        return self._obs(), {"is_success": False}

    def step(self, a):
        self.actions.append(np.asarray(a).copy())
        self.t += 1
        return self._obs(), 0.0, False, False, {"is_success": False}


def test_rollout_executes_the_window_and_conditions_on_the_last_to_steps(monkeypatch):
    """To=3, Ta=5, horizon 8: query q at step t = 5q sees steps t-2, t-1, t (step 0 repeated at the
    start) and the env receives predicted steps 2..6 of each query's trajectory, in order."""
    p = tiny("dp-cnn", {"feature_dim": 8, "cameras": "rgb"}, n_obs_steps=3, n_action_steps=5)
    seen = []

    def fake_sample(obs, generator=None, **kw):
        seen.append(obs["rgb"][0, :, 0, 0, 0].tolist())
        q = len(seen) - 1
        return ((q * 10 + torch.arange(8.0)) / 100)[None, :, None].expand(1, 8, 3)

    monkeypatch.setattr(p, "sample_trajectory", fake_sample)
    env = _CountingEnv()
    res = rollout(env, p, seed=0, max_steps=12)
    assert res["steps"] == 12 and not res["success"]
    assert seen == [[0, 0, 0], [3, 4, 5], [8, 9, 10]]
    executed = [round(float(a[0]) * 100) for a in env.actions]
    assert executed == [2, 3, 4, 5, 6, 12, 13, 14, 15, 16, 22, 23]


def test_checkpoint_round_trip_keeps_method_normalizer_and_ema(tmp_path):
    p = tiny("dp-cnn", {"feature_dim": 6, "size": "small"})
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
    assert raw.config.method == "dp-cnn" and raw.config.method_options == {"feature_dim": 6, "size": "small"}
    assert raw.method.feature_dim == p.method.feature_dim == 2 * (3 * 6 + 4)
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


def test_old_encoder_checkpoints_are_refused_with_a_clear_message(tmp_path):
    d = tiny("dp-cnn").config_dict()
    d["config"]["encoder"] = "cnn"
    with pytest.raises(ValueError, match="retrain it with `vitas train-il --method"):
        DiffusionPolicy.from_config_dict(d)


def _overfit(steps: int, cosine: bool = False) -> tuple[float, float, float, float]:
    """Train the ViTaS policy on the 10 windows of 2 synthetic demos (full batch, AdamW 3e-3).
    Returns (first loss, last loss, sampled-action MAE before training, MAE after)."""
    demos = synthetic_demos()
    torch.manual_seed(0)
    cfg = DiffusionPolicyConfig(
        method="vitas", horizon=8, n_obs_steps=2, n_action_steps=4, down_dims=(32, 64),
        method_options=TINY_VITAS, num_inference_steps=8,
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


def test_overfit_on_a_handful_of_demos(torch_threads):
    """400 updates: loss falls 5x; DDIM-8 samples within OVERFIT_TOLERANCE (0.25) of the demos."""
    torch_threads(1)
    first, last, before, after = _overfit(400)
    assert last < 0.2 * first, (first, last)
    assert after < OVERFIT_TOLERANCE and after < 0.5 * before, (before, after)


@pytest.mark.slow
def test_overfit_longer_reaches_tight_tolerance(torch_threads):
    """1500 updates, cosine LR decay: samples within 0.15 (measured 0.12; actions in [-0.8, 0.8])."""
    torch_threads(1)
    first, last, before, after = _overfit(1500, cosine=True)
    assert last < 0.1 * first, (first, last)
    assert after < 0.15, (before, after)


def test_the_trainers_fused_update_equals_a_plain_adamw_update_with_a_loop_ema():
    """update_step with the fused AdamW and the multi-tensor EMA (make_optimizer, make_ema) gives
    the parameters and EMA weights of torch's per-tensor AdamW + clip + a per-tensor EMA loop,
    on the same weights and batch, within 1e-6 after 3 updates. Exception: a parameter whose
    gradient is zero in exact arithmetic (a Linear bias feeding BatchNorm) gets float noise of
    ~1e-6, which Adam scales to lr-sized steps in either implementation; parameters whose
    gradients stay below 1e-5 only have to stay within 3 x lr of each other."""
    from diffusers.training_utils import EMAModel

    from vitas.il.policy import make_ema, make_optimizer, update_step

    a, b = tiny("vitas"), tiny("vitas")
    b.load_state_dict(a.state_dict())
    opt_a = make_optimizer(a, 1e-3, 1e-6)
    assert opt_a.defaults["fused"] is True
    opt_b = torch.optim.AdamW(b.parameters(), lr=1e-3, betas=(0.95, 0.999), weight_decay=1e-6, foreach=False)
    ema_a = make_ema(a)
    ema_b = EMAModel(b.parameters(), decay=0.9999, min_decay=0.0, update_after_step=0,
                     use_ema_warmup=True, inv_gamma=1.0, power=0.75, foreach=False)
    gmax = {n: 0.0 for n, _ in b.named_parameters()}
    for i in range(3):
        batch = random_batch(seed=i)
        torch.manual_seed(10 + i)
        _, info = update_step(a, opt_a, batch, i + 1, grad_clip=1.0, ema=ema_a)
        torch.manual_seed(10 + i)
        loss, _ = b.compute_loss(batch, update_index=i + 1)
        opt_b.zero_grad()
        loss.backward()
        gn = torch.nn.utils.clip_grad_norm_(b.parameters(), 1.0, foreach=False)
        for n, q in b.named_parameters():
            if q.grad is not None:
                gmax[n] = max(gmax[n], float(q.grad.abs().max()))
        opt_b.step()
        ema_b.step(b.parameters())
        assert info["charts/grad_norm"] == pytest.approx(float(gn), rel=1e-5)
    noise = {n for n, g in gmax.items() if g < 1e-5}  # float-noise gradients (or none at all)
    assert "method.proj_t.0.bias" in noise and len(noise) < len(gmax) // 2
    for ((name, pa), pb), sa, sb in zip(zip(a.named_parameters(), b.parameters()), ema_a.shadow_params,
                                        ema_b.shadow_params):
        tol = 3e-3 if name in noise else 1e-6
        torch.testing.assert_close(pa, pb, atol=tol, rtol=0)
        torch.testing.assert_close(sa, sb, atol=tol, rtol=0)
    assert not torch.equal(next(iter(a.parameters())), next(iter(tiny("vitas").parameters())))  # it trained


def test_update_step_refuses_a_non_finite_loss_before_changing_anything(monkeypatch):
    from vitas.config import NonFiniteLoss
    from vitas.il.policy import make_optimizer, update_step

    p = tiny("vitas")
    before = {k: v.clone() for k, v in p.state_dict().items()}
    monkeypatch.setattr(p, "compute_loss", lambda batch, update_index: (torch.tensor(float("nan")), {}))
    with pytest.raises(NonFiniteLoss, match="non-finite loss at update 4"):
        update_step(p, make_optimizer(p, 1e-3, 0.0), random_batch(), 5, grad_clip=1.0)
    for k, v in p.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_a_checkpointed_policy_keeps_its_method_when_a_default_changes():
    """``config_dict`` records the method's every option; ``from_config_dict`` rebuilds a field
    whose value would differ today (a changed default) with the recorded value."""
    import json

    p = tiny("vitas")
    d = json.loads(json.dumps(p.config_dict()))
    assert d["method_config"]["tau"] == p.method.config.tau == 0.1
    same = DiffusionPolicy.from_config_dict(d)
    assert same.config.method_options == p.config.method_options  # nothing pinned
    d["method_config"]["tau"] = 0.25  # "trained" when the default was 0.25
    old = DiffusionPolicy.from_config_dict(d)
    assert old.method.config.tau == 0.25 and old.config.method_options["tau"] == 0.25
    del d["method_config"]  # checkpoints from before the record: today's build
    assert DiffusionPolicy.from_config_dict(d).method.config.tau == 0.1


@pytest.mark.parametrize("clip", [True, False])
@pytest.mark.parametrize("eta", [0.0, 1.0, 0.3])
def test_the_fast_ddim_update_is_diffusers_step_bit_for_bit(clip, eta):
    """``DDIMUpdate`` precomputes each step's coefficients; the result and the generator draws
    equal diffusers' ``DDIMScheduler.step`` exactly (atol 0), for DDIM 16 and 5."""
    from diffusers import DDIMScheduler

    from vitas.il.policy import DDIMUpdate

    p = tiny("dp-cnn", clip_sample=clip)
    for n in (16, 5):
        sched = DDIMScheduler.from_config(p.ddim_scheduler.config)
        sched.set_timesteps(n)
        fast = DDIMUpdate.for_scheduler(sched, eta)
        g1, g2 = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
        x1 = x2 = torch.randn(2, 8, 3, generator=torch.Generator().manual_seed(1)) * 3
        for i, t in enumerate(sched.timesteps):
            eps = torch.randn(2, 8, 3, generator=torch.Generator().manual_seed(100 + i)) * 2
            x1 = sched.step(eps, t, x1, eta=eta, generator=g1).prev_sample
            x2 = fast.step(i, eps, x2, g2)
            torch.testing.assert_close(x2, x1, atol=0, rtol=0)
        assert torch.equal(g1.get_state(), g2.get_state())  # the same draws
    p.ddim_scheduler.register_to_config(thresholding=True)  # not covered: diffusers' own step
    assert DDIMUpdate.for_scheduler(p.ddim_scheduler, eta) is None
