"""The six baselines of Table I under the method contract: build, shapes, finite named losses,
learning on synthetic data, exact gradient routing, and the known answers of each method."""

from __future__ import annotations

import json
import math

import pytest
import torch

from vitas.methods.base import BatchInfo
from vitas.methods.registry import build_method, list_methods, method_info

BASELINES = tuple(list_methods("baseline"))  # derived from the registry
from vitas.methods.baselines._common import (
    contact_labels,
    misaligned_partners,
    random_shift,
    sincos_2d,
    split_pads,
)
from vitas.methods.baselines.poe import kl_normal_standard, product_of_experts
from vitas.spec import ObsSpec


@pytest.fixture(autouse=True)
def _one_thread(torch_threads):
    torch_threads(1)  # small models: one thread is faster and leaves a core to xdist

SPECS = {
    "gripper": ObsSpec(rgb=(4, 64, 64, 3), tactile=(4, 6, 32, 32), proprio=(4, 10)),
    "hand": ObsSpec(rgb=(4, 64, 64, 3), tactile=(4, 3, 32, 32), proprio=(4, 48)),
    "real16": ObsSpec(rgb=(4, 64, 64, 3), tactile=(4, 2, 16, 16), tactile_channels=1),
}
# a quarter-size gripper observation (2 frames, 32x32 image, 16x16 pads) for the learning test
LEARN_SPEC = ObsSpec(rgb=(2, 32, 32, 3), tactile=(2, 6, 16, 16), proprio=(2, 10))


def make_obs(spec: ObsSpec, b: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """Synthetic paired observations with shared structure: each sample has an object cell on a
    4x4 grid, drawn as a bright square in the image and as a pressure patch on the normal channel of
    every pad at the same cell; even samples press hard (contact), odd ones barely (no contact)."""
    g = torch.Generator().manual_seed(seed)
    f, h, w, _ = spec.rgb
    _, pc, th, tw = spec.tactile
    c = spec.tactile_channels
    cell = torch.randint(0, 16, (b,), generator=g)
    rgb = torch.randint(0, 60, (b, f, h, w, 3), dtype=torch.uint8, generator=g)
    tac = torch.zeros(b, f, pc // c, c, th, tw)
    if c > 1:
        tac[:, :, :, 1:] = 0.05 * torch.randn(
            b, f, pc // c, c - 1, th, tw, generator=g
        )  # shear noise
    for i in range(b):
        r, q = divmod(int(cell[i]), 4)
        rgb[i, :, r * h // 4 : (r + 1) * h // 4, q * w // 4 : (q + 1) * w // 4] = 230
        level = 0.5 if i % 2 == 0 else 0.002
        tac[i, :, :, 0, r * th // 4 : (r + 1) * th // 4, q * tw // 4 : (q + 1) * tw // 4] = level
    obs = {"rgb": rgb, "tactile": tac.reshape(b, f, pc, th, tw)}
    if spec.proprio is not None:
        obs["proprio"] = torch.randn(b, *spec.proprio, generator=g)
    return obs


def make_info(b: int, update_index: int = 1) -> BatchInfo:
    return BatchInfo(
        update_index=update_index,
        env_index=torch.arange(b) % 4,
        time_step=torch.arange(b) * 3,
        episode_id=torch.zeros(b, dtype=torch.long),
    )


def test_all_six_registered_with_reference():
    assert set(BASELINES) == {"m3l", "vtt", "poe", "concat", "mvitac", "convitac"}
    for n in BASELINES:
        info = method_info(n)
        assert info.description and "Table I" in info.reference
        # the paper preset gives every baseline its paper size, the cpu preset the small one
        assert info.preset_options("paper") == {"size": "paper"}
        assert info.preset_options("cpu") == {"size": "small"}


@pytest.mark.parametrize("spec_name", list(SPECS))
@pytest.mark.parametrize("name", BASELINES)
def test_builds_forward_shapes_and_finite_losses(name, spec_name):
    spec = SPECS[spec_name]
    torch.manual_seed(0)
    m = build_method(name, spec)
    b = 8
    obs = make_obs(spec, b)
    for i in (1, 2):
        out = m(obs, make_info(b, update_index=i))
        assert out.features.shape == (b, m.feature_dim)
        assert out.losses, f"{name} has no auxiliary loss"
        for k, v in out.losses.items():
            assert k.startswith("loss_") and v.dim() == 0 and torch.isfinite(v), (k, v)
        for k, v in out.metrics.items():
            assert torch.isfinite(v).all(), k
    m.eval()
    with torch.no_grad():
        assert m.encode(obs).shape == (b, m.feature_dim)
    # proprio appended when present (use_proprio default True)
    extra = spec.proprio[0] * spec.proprio[1] if spec.proprio else 0
    assert build_method(name, spec, use_proprio=False).feature_dim == m.feature_dim - extra
    # config round trip through JSON
    cfg = json.loads(json.dumps(m.config_dict()))
    assert build_method(name, spec, **cfg).config_dict() == cfg


@pytest.mark.parametrize("name", BASELINES)
def test_unknown_option_lists_valid_ones(name):
    with pytest.raises(ValueError, match="valid") as e:
        build_method(name, SPECS["gripper"], not_an_option=1)
    assert "use_proprio" in str(e.value) and "not_an_option" in str(e.value)


@pytest.mark.parametrize(
    "name,option,value",
    [
        ("m3l", "mask_ratio", 1.0),
        ("m3l", "size", "huge"),
        ("vtt", "align_weight", -1.0),
        ("poe", "kl_weight", -0.1),
        ("concat", "z_dim", 0),
        ("mvitac", "momentum", 1.0),
        ("mvitac", "query_view", "both"),
        ("convitac", "tau", 0.0),
    ],
)
def test_bad_option_value_names_option(name, option, value):
    with pytest.raises(ValueError, match=option):
        build_method(name, SPECS["gripper"], **{option: value})


def test_needs_both_modalities():
    with pytest.raises(ValueError, match="tactile"):
        build_method("vtt", ObsSpec(rgb=(4, 64, 64, 3), tactile=None))


def _grad_names(m: torch.nn.Module) -> set[str]:
    return {n for n, p in m.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}


@pytest.mark.parametrize("name", BASELINES)
def test_gradients_reach_exactly_the_declared_parameters(name):
    torch.manual_seed(1)
    spec = SPECS["gripper"]
    m = build_method(name, spec)
    obs, info = make_obs(spec, 8), make_info(8)
    params = dict(m.named_parameters())
    momentum = (
        {n for n in params if n.startswith(m.momentum_prefixes)} if m.momentum_prefixes else set()
    )
    policy_only = (
        {n for n in params if n.startswith(m.policy_only_prefixes)}
        if m.policy_only_prefixes
        else set()
    )
    trainable = {n for n, p in params.items() if p.requires_grad}
    assert trainable == set(params) - momentum  # momentum copies are the only frozen parameters
    # 1) auxiliary losses alone: every trainable parameter except the policy-only ones
    m.zero_grad()
    m(obs, info).total_aux_loss.backward()
    got = _grad_names(m)
    assert got == trainable - policy_only, (sorted(got ^ (trainable - policy_only)))[:10]
    assert all(params[n].grad is None for n in momentum)
    # 2) the policy's gradient (dummy head on the features) reaches the policy-only parameters
    m.zero_grad()
    out = m(obs, info)
    (out.features.pow(2).mean() + out.total_aux_loss).backward()
    assert _grad_names(m) == trainable
    if policy_only:
        m.zero_grad()
        m(obs, info).features.pow(2).mean().backward()
        assert policy_only <= _grad_names(m)


@pytest.mark.parametrize("name", BASELINES)
def test_few_updates_lower_the_auxiliary_loss(name):
    torch.manual_seed(2)
    spec = LEARN_SPEC
    m = build_method(name, spec)
    b = 8
    obs, info = make_obs(spec, b, seed=3), make_info(b)
    opt = torch.optim.Adam([p for p in m.parameters() if p.requires_grad], lr=1e-3)
    losses = []
    for i in range(25):
        info.update_index = i + 1
        out = m(obs, info)
        loss = out.total_aux_loss
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    first, last = sum(losses[:3]) / 3, sum(losses[-3:]) / 3
    assert math.isfinite(last) and last < 0.8 * first, (name, losses)


# -- known answers ------------------------------------------------------------------------------
def test_poe_two_gaussians_and_prior_match_closed_form():
    m1, v1, m2, v2 = 1.5, 0.5, -2.0, 2.0
    mus = torch.tensor([[[m1, m2]]])
    var = torch.tensor([[[v1, v2]]])
    mu, v = product_of_experts(mus, var, prior=True)
    v_ref = 1.0 / (1 / v1 + 1 / v2 + 1.0)  # prior N(0, 1): precision 1, mean 0
    assert v.item() == pytest.approx(v_ref)
    assert mu.item() == pytest.approx(v_ref * (m1 / v1 + m2 / v2))
    mu_np, v_np = product_of_experts(mus, var, prior=False)
    assert v_np.item() == pytest.approx(1 / (1 / v1 + 1 / v2))
    assert mu_np.item() == pytest.approx((m1 / v1 + m2 / v2) / (1 / v1 + 1 / v2))
    # KL(N(mu, var) || N(0, 1)) = 0.5 (var + mu^2 - 1 - log var)
    kl = kl_normal_standard(torch.tensor([[1.0, 0.0]]), torch.tensor([[2.0, 1.0]]))
    assert kl.item() == pytest.approx(0.5 * (2 + 1 - 1 - math.log(2)))


def test_poe_method_fuses_its_experts_by_the_rule():
    torch.manual_seed(0)
    m = build_method("poe", SPECS["hand"])
    obs = make_obs(SPECS["hand"], 4)
    ev, et = m.vision(obs["rgb"]), m.tactile(obs["tactile"])
    (mv, vv), (mt, vt) = m.experts(ev), m.experts(et)
    var = 1 / (1 / vv + 1 / vt + 1)
    mu = var * (mv / vv + mt / vt)
    torch.testing.assert_close(m.encode(obs)[:, : m.config.z_dim], mu)
    assert (var < torch.minimum(vv, vt)).all()  # the product is sharper than each expert


@pytest.mark.parametrize(
    "spec_name,visible", [("gripper", (4, 3)), ("hand", (4, 3)), ("real16", (4, 1))]
)
def test_m3l_masking_keeps_the_stated_visible_tokens_per_modality(spec_name, visible):
    spec = SPECS[spec_name]
    m = build_method("m3l", spec)
    n_img, n_tac, pads = m.n_img, m.n_tac, m.pads
    n = n_img + pads * n_tac
    # M3L's rule: int(0.95 N) masked, image share proportional to its token count, rest split by pad
    n_mask = int(0.95 * n)
    mi = int(n_mask * n_img / n)
    assert m.visible_counts() == (n_img - mi, n_tac - (n_mask - mi) // pads) == visible
    vis = m.sample_visible(32, torch.device("cpu"))
    assert vis.shape == (32, visible[0] + pads * visible[1])
    for row in vis:
        assert len(set(row.tolist())) == len(row)  # no duplicates
        assert int(((row >= 0) & (row < n_img)).sum()) == visible[0]
        for p in range(pads):
            lo = n_img + p * n_tac
            assert int(((row >= lo) & (row < lo + n_tac)).sum()) == visible[1]
    # the MAE encoder pass sees only the visible tokens, the policy pass sees all of them
    seen: list[int] = []
    h = m.encoder.register_forward_hook(lambda mod, inp, out: seen.append(inp[0].shape[1]))
    m(make_obs(spec, 2), BatchInfo())
    h.remove()
    assert sorted(seen) == sorted([n, visible[0] + pads * visible[1]])


def test_mvitac_momentum_encoders_move_by_the_ema_rule():
    torch.manual_seed(0)
    m = build_method("mvitac", SPECS["gripper"], momentum=0.9)
    obs, info = make_obs(SPECS["gripper"], 8), make_info(8)
    opt = torch.optim.Adam([p for p in m.parameters() if p.requires_grad], lr=1e-2)
    m(obs, info).total_aux_loss.backward()
    opt.step()  # query weights now differ from the keys (which started as copies)
    q = {n: p.detach().clone() for n, p in m.vision.named_parameters()}
    k = {n: p.detach().clone() for n, p in m.key_vision.named_parameters()}
    assert any(not torch.equal(q[n], k[n]) for n in q)
    m.train()
    m(obs, info)  # one EMA step at the start of the training forward
    for n, p in m.key_vision.named_parameters():
        torch.testing.assert_close(p, 0.9 * k[n] + 0.1 * q[n])
    before = {n: p.clone() for n, p in m.key_touch.named_parameters()}
    m.eval()
    m(obs, info)
    m.encode(obs)
    for n, p in m.key_touch.named_parameters():
        assert torch.equal(p, before[n])  # eval-mode forward / encode never move the keys


def test_misaligned_partners_come_from_other_times():
    b = 12
    env = torch.tensor([0] * 6 + [1] * 6)
    ts = torch.tensor([0, 1, 2, 10, 11, 12] * 2)
    ep = torch.zeros(b, dtype=torch.long)
    info = BatchInfo(env_index=env, time_step=ts, episode_id=ep)
    for seed in range(5):
        j = misaligned_partners(
            info, b, torch.device("cpu"), min_gap=5, generator=torch.Generator().manual_seed(seed)
        )
        ok = (env[j] != env) | (ep[j] != ep) | ((ts[j] - ts).abs() >= 5)
        assert ok.all() and (j != torch.arange(b)).all()
    # without BatchInfo: the minibatch rolled by one
    assert misaligned_partners(BatchInfo(), 4, torch.device("cpu"), 5).tolist() == [1, 2, 3, 0]
    # one trajectory, all within the gap: no valid partner -> roll
    near = BatchInfo(env_index=torch.zeros(3), time_step=torch.arange(3), episode_id=torch.zeros(3))
    assert misaligned_partners(near, 3, torch.device("cpu"), 5).tolist() == [1, 2, 0]


def test_contact_labels_sum_the_normal_channel():
    tac = torch.zeros(2, 1, 6, 4, 4)  # 2 pads x (normal, shear_x, shear_y)
    tac[0, 0, 3, 0, 0] = 0.7  # pad 1 normal
    tac[0, 0, 0, 1, 1] = 0.5  # pad 0 normal: total 1.2
    tac[1, 0, 1, :, :] = 5.0  # shear only: no contact
    assert contact_labels(tac, 2, 3, 1.0).tolist() == [[1.0], [0.0]]
    assert split_pads(tac, 2, 3).shape == (2, 2, 3, 4, 4)


def test_random_shift_is_a_crop_of_the_padded_image():
    x = torch.arange(2 * 3 * 6 * 6, dtype=torch.float32).reshape(2, 3, 6, 6)
    assert torch.equal(random_shift(x, 0), x)
    y = random_shift(x, 2, generator=torch.Generator().manual_seed(0))
    padded = torch.nn.functional.pad(x, (2, 2, 2, 2), mode="replicate")
    for i in range(2):
        crops = [padded[i, :, oy : oy + 6, ox : ox + 6] for oy in range(5) for ox in range(5)]
        assert any(torch.equal(y[i], c) for c in crops)


def test_sincos_2d_encoding():
    pe = sincos_2d(2, 3, 8)
    assert pe.shape == (6, 8)
    # token 0 is (row 0, col 0): sin(0) = 0 and cos(0) = 1 in both halves
    assert pe[0].tolist() == [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0]
    # tokens of the same row share the row half; the same column shares the column half
    assert torch.equal(pe[0, :4], pe[2, :4]) and torch.equal(pe[1, 4:], pe[4, 4:])


def test_methods_cli_lists_every_method_with_reference(capsys):
    from vitas.methods.cli import main

    assert main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(list_methods())
    for n, line in zip(list_methods(), lines):
        assert line.split()[0] == n and f"[{method_info(n).reference}]" in line
    assert main(["show", "mvitac"]) == 0
    out = capsys.readouterr().out
    assert "momentum = 0.99" in out and "EMA coefficient" in out
    assert main(["show", "no-such-method"]) == 2


def test_state_method_is_the_flattened_proprio_and_needs_it():
    spec = ObsSpec(rgb=(2, 16, 16, 3), tactile=None, proprio=(2, 5))
    m = build_method("state", spec)
    x = torch.randn(3, 2, 5)
    torch.testing.assert_close(m.encode({"proprio": x}), x.reshape(3, 10), rtol=0, atol=0)
    assert m.feature_dim == 10 and not list(m.parameters())
    with pytest.raises(ValueError, match=r"\[B, 2, 5\]"):
        m.encode({"proprio": torch.randn(3, 2, 4)})
    with pytest.raises(ValueError, match="needs a low-dimensional observation"):
        build_method("state", ObsSpec(rgb=(2, 16, 16, 3), tactile=None))
