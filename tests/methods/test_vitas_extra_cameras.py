"""The ViTaS variant ``extra_cameras`` (e.g. the demonstrations' wrist camera): its encoders only
add policy features; L_CON and the CVAE are exactly the head-camera method's, and only the
policy loss trains the extra encoders."""

from __future__ import annotations

import pytest
import torch

from vitas.il.policy import DiffusionPolicy, DiffusionPolicyConfig, PolicyShapes
from vitas.methods.base import BatchInfo
from vitas.methods.registry import build_method
from vitas.methods.vitas import ViTaSConfig
from vitas.spec import ObsSpec

SPEC = ObsSpec(rgb=(2, 32, 32, 3), tactile=(2, 6, 16, 16), proprio=(2, 5), cameras=("rgb_wrist",))
SMALL = {"encoder_size": "small", "cvae_size": "small", "embed_dim": 16, "k": 3}


@pytest.fixture(autouse=True)
def _one_thread(torch_threads):
    torch_threads(1)


def make_obs(b: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    img = (b, *SPEC.rgb)
    return {
        "rgb": torch.randint(0, 256, img, dtype=torch.uint8, generator=g),
        "rgb_wrist": torch.randint(0, 256, img, dtype=torch.uint8, generator=g),
        "tactile": torch.randn(b, *SPEC.tactile, generator=g),
        "proprio": torch.randn(b, *SPEC.proprio, generator=g),
    }


def pair():
    """(head-camera ViTaS, the same weights + a wrist encoder)."""
    torch.manual_seed(0)
    base = build_method("vitas", SPEC, **SMALL)
    wrist = build_method("vitas", SPEC, **SMALL, extra_cameras="rgb_wrist")
    missing, unexpected = wrist.load_state_dict(base.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith("extra_vision.rgb_wrist.") for k in missing)
    return base, wrist


def test_features_are_the_head_method_plus_a_wrist_embedding():
    base, wrist = pair()
    base.eval(), wrist.eval()
    obs = make_obs(6)
    d = SMALL["embed_dim"]
    fb, fw = base.encode(obs), wrist.encode(obs)
    assert wrist.feature_dim == base.feature_dim + d == fw.shape[1]
    torch.testing.assert_close(fw[:, : 2 * d], fb[:, : 2 * d], rtol=0, atol=0)  # vision, touch
    torch.testing.assert_close(fw[:, -10:], fb[:, -10:], rtol=0, atol=0)  # proprio (2 x 5)
    ref = wrist.extra_vision["rgb_wrist"](obs["rgb_wrist"])
    torch.testing.assert_close(fw[:, 2 * d : 3 * d], ref, rtol=0, atol=0)
    # the wrist image changes the wrist slice only; the head method never reads it
    other = dict(obs, rgb_wrist=make_obs(6, seed=1)["rgb_wrist"])
    fo = wrist.encode(other)
    assert not torch.allclose(fo[:, 2 * d : 3 * d], fw[:, 2 * d : 3 * d])
    torch.testing.assert_close(fo[:, : 2 * d], fw[:, : 2 * d], rtol=0, atol=0)


def test_auxiliary_losses_equal_and_do_not_train_the_wrist_encoder():
    base, wrist = pair()
    obs, info = make_obs(8), BatchInfo(update_index=1)
    torch.manual_seed(1)
    ob = base(obs, info)
    torch.manual_seed(1)  # the CVAE's reparameterisation draws the same noise
    ow = wrist(obs, info)
    assert set(ow.losses) == set(ob.losses) == {"loss_con", "loss_recon", "loss_kl"}
    for name in ob.losses:
        torch.testing.assert_close(ow.losses[name], ob.losses[name], rtol=1e-6, atol=1e-7)
    sum(ow.losses.values()).backward(retain_graph=True)
    grads = [p.grad for p in wrist.extra_vision.parameters()]
    assert all(g is None or not g.any() for g in grads)
    ow.features.square().mean().backward()  # a policy-side loss does reach it
    assert any(p.grad is not None and p.grad.any() for p in wrist.extra_vision.parameters())


def test_bad_extra_cameras_are_refused():
    with pytest.raises(ValueError, match=r"extra_cameras \['rgb_side'\] are not in the observation spec"):
        build_method("vitas", SPEC, **SMALL, extra_cameras=["rgb_side"])
    for bad in (["rgb"], ["rgb_wrist", "rgb_wrist"], [3], [""]):
        with pytest.raises(ValueError, match="extra_cameras="):
            ViTaSConfig(extra_cameras=bad)
    assert ViTaSConfig(extra_cameras="rgb_wrist, rgb_side").extra_cameras == ("rgb_wrist", "rgb_side")
    assert ViTaSConfig(extra_cameras=["rgb_wrist"]).extra_cameras == ("rgb_wrist",)


def test_diffusion_policy_reads_the_wrist_camera():
    """The policy's observation keys (what eval-il renders) include the wrist camera exactly
    when the variant asks for it."""
    shapes = PolicyShapes(action_dim=3, image_size=32, tactile=(6, 16, 16), proprio_dim=5,
                          cameras=("rgb_wrist", "rgb_side"))
    opts = dict(SMALL)
    head = DiffusionPolicy(DiffusionPolicyConfig(method_options=opts), shapes)
    wrist = DiffusionPolicy(DiffusionPolicyConfig(method_options={**opts, "extra_cameras": ["rgb_wrist"]}), shapes)
    assert "rgb_wrist" not in head.obs_keys and "rgb_side" not in head.obs_keys
    assert "rgb_wrist" in wrist.obs_keys and "rgb_side" not in wrist.obs_keys
