"""The ViTaS representation: phases and gradients, CVAE, named losses, learning check."""

import pytest
import torch

from vitas.data.synthetic import make_paired_dataset, retrieval_accuracy
from vitas.methods.base import BatchInfo
from vitas.methods.registry import build_method
from vitas.methods.vitas import ViTaSConfig, ViTaSRepresentation
from vitas.nets.cvae import CVAE, kl_standard_normal
from vitas.spec import ObsSpec

SPEC = ObsSpec(rgb=(2, 64, 64, 3), tactile=(2, 6, 32, 32), proprio=(2, 5))


def batch(b=12, spec=SPEC, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = {
        "rgb": torch.randint(0, 256, (b, *spec.rgb), generator=g, dtype=torch.uint8),
        "tactile": torch.rand(b, *spec.tactile, generator=g),
    }
    if spec.proprio:
        obs["proprio"] = torch.rand(b, *spec.proprio, generator=g)
    return obs


def grad_norms(module):
    return sum(p.grad.abs().sum().item() for p in module.parameters() if p.grad is not None)


@pytest.mark.parametrize("variant", ["paper", "intra"])
def test_frozen_encoder_gets_zero_con_gradient(variant):
    torch.manual_seed(0)
    rep = ViTaSRepresentation(SPEC, ViTaSConfig(encoder_size="small", k=3, t_switch=2, variant=variant))
    obs = batch()
    for update_index, trained, frozen in [(1, "tactile", "vision"), (3, "vision", "tactile")]:
        rep.zero_grad(set_to_none=True)
        out = rep(obs, BatchInfo(update_index=update_index))
        assert out.metrics["phase"].item() == (1 if trained == "tactile" else 0)
        out.losses["loss_con"].backward()
        enc = {"vision": [rep.vision, rep.proj_v], "tactile": [rep.tactile, rep.proj_t]}
        assert sum(grad_norms(m) for m in enc[frozen]) == 0.0
        assert grad_norms(enc[trained][0]) > 0.0
        assert grad_norms(rep.cvae) == 0.0


def test_released_variant_trains_both():
    rep = build_method("vitas-released", SPEC, encoder_size="small")
    assert (rep.config.k, rep.config.lam, rep.config.mu) == (5, 0.1, 0.01)
    rep(batch(), BatchInfo(update_index=1)).losses["loss_con"].backward()
    assert grad_norms(rep.vision) > 0 and grad_norms(rep.tactile) > 0


def test_cvae_sends_gradient_into_both_encoders():
    rep = ViTaSRepresentation(SPEC, ViTaSConfig(encoder_size="small", cvae_size="small", lam=0.0))
    out = rep(batch(), BatchInfo(update_index=1))
    assert set(out.losses) == {"loss_recon", "loss_kl"}
    (out.losses["loss_recon"] + out.losses["loss_kl"]).backward()
    assert grad_norms(rep.vision) > 0 and grad_norms(rep.tactile) > 0


def test_named_losses_are_weighted_copies():
    cfg = ViTaSConfig(encoder_size="small", cvae_size="small", k=3, lam=0.7, mu=0.2)
    rep = ViTaSRepresentation(SPEC, cfg)
    torch.manual_seed(1)
    out = rep(batch(), BatchInfo(update_index=1))
    assert set(out.losses) == {"loss_con", "loss_recon", "loss_kl"}
    torch.testing.assert_close(out.losses["loss_con"], 0.7 * out.metrics["raw_loss_con"])
    torch.testing.assert_close(out.losses["loss_recon"], 0.2 * out.metrics["raw_loss_recon"])
    torch.testing.assert_close(out.losses["loss_kl"], 0.2 * out.metrics["raw_loss_kl"])
    assert out.features.shape == (12, 2 * 128 + 2 * 5) == (12, rep.feature_dim)
    torch.testing.assert_close(out.features, rep.encode(batch()))


def test_one_encoder_forward_per_update():
    rep = ViTaSRepresentation(SPEC, ViTaSConfig(encoder_size="small", cvae_size="small", k=3))
    calls = {"v": 0, "t": 0}
    rep.vision.register_forward_hook(lambda *a: calls.__setitem__("v", calls["v"] + 1))
    rep.tactile.register_forward_hook(lambda *a: calls.__setitem__("t", calls["t"] + 1))
    rep(batch(), BatchInfo(update_index=1))
    assert calls == {"v": 1, "t": 1}


def test_cvae_kl_zero_shapes_and_prior_decoding():
    assert kl_standard_normal(torch.zeros(4, 8), torch.zeros(4, 8)).item() == 0.0
    # known value: KL(N(1, e^0) || N(0,1)) = 0.5 per dim
    assert kl_standard_normal(torch.ones(3, 4), torch.zeros(3, 4)).item() == pytest.approx(2.0)
    cvae = CVAE(cond_in=20, image_size=64, latent_dim=8, size="small")
    frame, c = torch.rand(5, 3, 64, 64), torch.randn(5, 20)
    recon, mu, logvar = cvae(frame, c)
    assert recon.shape == (5, 3, 64, 64) and mu.shape == logvar.shape == (5, 8)
    sample = cvae.sample(c)
    assert sample.shape == (5, 3, 64, 64) and 0 <= sample.min() and sample.max() <= 1
    rep = ViTaSRepresentation(SPEC, ViTaSConfig(encoder_size="small", cvae_size="small"))
    assert rep.reconstruct(batch(3), from_prior=True).shape == (3, 3, 64, 64)


def test_ablations_change_what_they_say():
    no_t = build_method("vitas-no-tactile", SPEC, encoder_size="small")
    assert no_t.tactile is None and "loss_con" not in no_t(batch(), BatchInfo()).losses
    assert no_t.feature_dim == 128 + 10
    assert build_method("vitas-no-cvae", SPEC).cvae is None
    assert "loss_con" not in build_method("vitas-no-contrastive", SPEC)(batch(), BatchInfo()).losses
    shared = build_method("vitas-shared-encoder", SPEC, encoder_size="small")
    assert shared.vision is None and shared.shared_encoder is not None
    assert shared(batch(), BatchInfo()).features.shape == (12, 266)
    # ablation U as the paper defines it: one encoder on the stacked inputs, one embedding,
    # no contrastive term (nothing to contrast), the CVAE conditioned on that embedding
    uni = build_method("vitas-unified", SPEC, encoder_size="small")
    assert uni.vision is None and uni.tactile is None and uni.fusion_encoder is not None
    out = uni(batch(), BatchInfo())
    assert out.features.shape == (12, 128 + 10) and set(out.losses) == {"loss_recon", "loss_kl"}
    assert uni.cvae.projector[0].in_features == 128


def test_time_contrastive_positives_are_temporal_neighbours():
    rep = build_method("vitas-time-contrastive", SPEC, encoder_size="small", tc_window=1)
    env = torch.tensor([0, 0, 0, 0, 1, 1])
    ts = torch.tensor([0, 1, 2, 5, 1, 2])
    ep = torch.tensor([0, 0, 0, 0, 0, 0])
    pos = rep._temporal_positives(BatchInfo(1, env, ts, ep), 6, torch.device("cpu"))
    expected = torch.tensor([
        [1, 1, 0, 0, 0, 0], [1, 1, 1, 0, 0, 0], [0, 1, 1, 0, 0, 0],
        [0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 1, 1], [0, 0, 0, 0, 1, 1],
    ]).bool()
    assert torch.equal(pos, expected)
    with pytest.raises(ValueError, match="variant='time' needs"):
        rep(batch(6), BatchInfo(update_index=1))


def test_gripper_hand_and_real_sensor_specs():
    for spec in [
        ObsSpec(rgb=(4, 64, 64, 3), tactile=(4, 3, 32, 32), proprio=(4, 48)),  # hand canvas
        ObsSpec(rgb=(4, 64, 64, 3), tactile=(4, 2, 16, 16), tactile_channels=1),  # 2 real pads
    ]:
        rep = build_method("vitas", spec, encoder_size="small", cvae_size="small", k=2)
        out = rep(batch(4, spec), BatchInfo(update_index=1))
        assert out.features.shape[0] == 4 and all(torch.isfinite(v) for v in out.losses.values())


@pytest.mark.parametrize(
    "kwargs, match",
    [({"k": 0}, "k=0"), ({"tau": 0}, "tau=0"), ({"variant": "x"}, "variant='x'"),
     ({"t_switch": 0}, "t_switch=0"), ({"encoder_size": "huge"}, "encoder_size='huge'"),
     ({"lam": -1.0}, "lam=-1.0")],
)
def test_bad_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ViTaSConfig(**kwargs)


def test_bad_method_option_and_k_above_batch():
    with pytest.raises(ValueError, match="unknown option"):
        build_method("vitas", SPEC, kk=3)
    rep = build_method("vitas", SPEC, encoder_size="small", k=20)
    with pytest.raises(ValueError, match="k must be"):
        rep(batch(8), BatchInfo(update_index=1))


def test_learning_check_on_synthetic_pairs(torch_threads):
    """L_CON alone: vision->touch top-1 retrieval on held-out pairs far above chance (1/128);
    L_VAE alone falls.

    Threshold 0.15 (19x chance). 75 updates with T_switch=25 end on a tactile-training phase;
    measured 0.31-0.66 over seeds 0-2 (retrieval dips while the vision encoder is moving)."""
    torch.manual_seed(0)
    torch_threads(2)
    spec = ObsSpec(rgb=(1, 64, 64, 3), tactile=(1, 6, 32, 32))
    train, test = make_paired_dataset(1024, seed=0), make_paired_dataset(128, seed=1)
    rep = build_method("vitas", spec, encoder_size="small", use_cvae=False, t_switch=25)
    opt = torch.optim.Adam(rep.parameters(), 1e-3)
    rep.eval()
    before = retrieval_accuracy(*rep.contrastive_embeddings(test))
    rep.train()
    for i in range(1, 76):
        idx = torch.randint(0, 1024, (128,))
        out = rep({k: x[idx] for k, x in train.items()}, BatchInfo(update_index=i))
        opt.zero_grad()
        out.total_aux_loss.backward()
        opt.step()
    rep.eval()
    after = retrieval_accuracy(*rep.contrastive_embeddings(test))
    assert before < 0.05
    assert after >= 0.15, f"retrieval {after:.3f} (chance 0.008)"

    vae = build_method("vitas", spec, encoder_size="small", cvae_size="small", lam=0.0)
    opt = torch.optim.Adam(vae.parameters(), 1e-3)
    losses = []
    for i in range(1, 61):
        idx = torch.randint(0, 1024, (64,))
        out = vae({k: x[idx] for k, x in train.items()}, BatchInfo(update_index=i))
        opt.zero_grad()
        out.total_aux_loss.backward()
        opt.step()
        losses.append(out.metrics["raw_loss_recon"].item() + out.metrics["raw_loss_kl"].item())
    assert sum(losses[-10:]) / 10 < 0.5 * sum(losses[:10]) / 10


def test_cvae_batch_is_the_same_loss_on_a_subsample():
    torch.manual_seed(0)
    full = ViTaSRepresentation(SPEC, ViTaSConfig(encoder_size="small", cvae_size="small", lam=0.0))
    sub = ViTaSRepresentation(
        SPEC, ViTaSConfig(encoder_size="small", cvae_size="small", lam=0.0, cvae_batch=5)
    )
    sub.load_state_dict(full.state_dict())
    seen = []
    sub.cvae.register_forward_hook(lambda m, args, out: seen.append(args[0].shape[0]))
    obs = batch(12)
    torch.manual_seed(3)
    a = sub(obs, BatchInfo(update_index=1))
    torch.manual_seed(3)
    b = full({k: v[:5] for k, v in obs.items()}, BatchInfo(update_index=1))
    assert seen == [5] and a.features.shape[0] == 12  # the policy still sees all 12
    torch.testing.assert_close(a.metrics["raw_loss_recon"], b.metrics["raw_loss_recon"])
    torch.testing.assert_close(a.metrics["raw_loss_kl"], b.metrics["raw_loss_kl"])
    with pytest.raises(ValueError, match="cvae_batch"):
        ViTaSConfig(cvae_batch=-1)


def test_bf16_autocast_runs_encoders_in_bf16_and_returns_float32():
    torch.manual_seed(0)
    cfg = ViTaSConfig(encoder_size="small", cvae_size="small", k=3)
    ref = ViTaSRepresentation(SPEC, cfg)
    amp = ViTaSRepresentation(SPEC, cfg)
    amp.load_state_dict(ref.state_dict())
    assert amp.set_compute_dtype(torch.bfloat16) and amp.compute_dtype == torch.bfloat16
    dtypes = []
    amp.vision.trunk[0].register_forward_hook(lambda m, a, out: dtypes.append(out.dtype))
    obs = batch()
    torch.manual_seed(1)
    o32 = ref(obs, BatchInfo(update_index=1))
    torch.manual_seed(1)
    o16 = amp(obs, BatchInfo(update_index=1))
    assert dtypes == [torch.bfloat16]  # the convs ran in bfloat16 ...
    assert o16.features.dtype == torch.float32  # ... features and losses are float32
    assert all(v.dtype == torch.float32 for v in o16.losses.values())
    torch.testing.assert_close(o16.features, o32.features, atol=0.1, rtol=0.05)
    for name in o32.losses:
        torch.testing.assert_close(o16.losses[name], o32.losses[name], atol=0.05, rtol=0.05)
    sum(o16.losses.values()).backward()
    assert all(p.grad is None or p.grad.dtype == torch.float32 for p in amp.parameters())
    assert amp.set_compute_dtype(None) and amp.compute_dtype is None


def test_methods_without_autocast_support_stay_float32():
    m = build_method("m3l", SPEC, size="small")
    assert not m.supports_autocast
    assert m.set_compute_dtype(torch.bfloat16) is False and m.compute_dtype is None


def test_current_frame_is_the_newest_frame_channels_first():
    rgb = torch.arange(2 * 3 * 4 * 5 * 3).reshape(2, 3, 4, 5, 3).remainder(256).to(torch.uint8)
    out = ViTaSRepresentation.current_frame({"rgb": rgb})
    assert out.shape == (2, 3, 4, 5)
    for b in range(2):
        for c in range(3):
            for y in range(4):
                for x in range(5):
                    assert out[b, c, y, x].item() == pytest.approx(rgb[b, 2, y, x, c].item() / 255.0)


def test_cvae_gets_the_fused_feature_and_the_current_frame():
    torch.manual_seed(0)
    spec = ObsSpec(rgb=(2, 16, 16, 3), tactile=(2, 6, 8, 8))
    # embed_dim 2: c has 4 columns, fewer than the 6 samples (a rows/columns mix-up shows)
    cfg = ViTaSConfig(embed_dim=2, encoder_size="small", cvae_size="small", latent_dim=4, lam=0.0, mu=0.4)
    rep = ViTaSRepresentation(spec, cfg)
    obs = batch(6, spec)
    seen = []
    rep.cvae.register_forward_hook(lambda m, args, out: seen.append(args))
    torch.manual_seed(2)
    out = rep(obs, BatchInfo(update_index=1))
    frame, c = seen[0]
    assert c.shape == (6, 4) and frame.shape == (6, 3, 16, 16)  # cvae_batch=0: the whole batch
    v, t = rep.embed(obs)
    torch.testing.assert_close(c, torch.cat([v, t], dim=1))  # c = concat(vision, tactile)
    torch.testing.assert_close(frame, ViTaSRepresentation.current_frame(obs))
    torch.manual_seed(2)
    recon, kl, _ = rep.cvae.losses(frame, c)
    torch.testing.assert_close(out.metrics["raw_loss_recon"], recon)
    torch.testing.assert_close(out.losses["loss_kl"], 0.4 * kl)
    # reconstruct: the posterior path decodes the current frame, the prior path decodes z ~ N(0, I)
    torch.manual_seed(5)
    r = rep.reconstruct(obs)
    torch.manual_seed(5)
    torch.testing.assert_close(r, rep.cvae(frame, c)[0])
    torch.manual_seed(6)
    p = rep.reconstruct(obs, from_prior=True)
    torch.manual_seed(6)
    torch.testing.assert_close(p, rep.cvae.sample(c))
    with pytest.raises(ValueError, match="no CVAE"):
        build_method("vitas-no-cvae", spec, encoder_size="small").reconstruct(obs)


def test_no_tactile_cvae_is_conditioned_on_vision_only():
    rep = build_method("vitas-no-tactile", SPEC, encoder_size="small", cvae_size="small")
    seen = []
    rep.cvae.register_forward_hook(lambda m, args, out: seen.append(args[1]))
    obs = batch(4)
    out = rep(obs, BatchInfo(update_index=1))
    torch.testing.assert_close(seen[0], rep.embed(obs)[0])
    assert "retrieval_v2t_top1" not in out.metrics and rep.reconstruct(obs).shape == (4, 3, 64, 64)
    with pytest.raises(ValueError, match=r"^no tactile embedding \(use_tactile=False\)$"):
        rep.contrastive_embeddings(obs)


def test_legacy_unified_flag_is_the_shared_encoder():
    # configs saved before the paper's ablation U existed said unified=True for the weight-shared
    # two-branch encoder: they still build it, and a contradiction is a clear error
    old = build_method("vitas", SPEC, encoder_size="small", unified=True)
    assert old.shared_encoder is not None and old.config.encoder == "shared"
    assert old.config_dict()["unified"] is True
    assert build_method("vitas", SPEC, encoder_size="small").config_dict()["unified"] is False
    with pytest.raises(ValueError, match="contradicts encoder='fused'"):
        build_method("vitas-unified", SPEC, unified=True)
    with pytest.raises(ValueError, match="encoder='bogus'"):
        build_method("vitas", SPEC, encoder="bogus")
