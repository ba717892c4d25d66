"""ViTaS and its registered ablations (Table V): every preset builds for the gripper and hand
specs, its named losses are the ones it claims, gradients reach exactly the encoders its phase
trains, and the time-contrastive positives are exactly the temporal neighbours."""

from __future__ import annotations

import math

import pytest
import torch

from vitas.methods.base import BatchInfo
from vitas.methods.registry import build_method, list_methods, method_info
from vitas.methods.vitas import ViTaSRepresentation
from vitas.spec import ObsSpec


@pytest.fixture(autouse=True)
def _one_thread(torch_threads):
    torch_threads(1)  # small models: one thread is faster and leaves a core to xdist

SPECS = {
    "gripper": ObsSpec(rgb=(4, 64, 64, 3), tactile=(4, 6, 32, 32), proprio=(4, 10)),
    "hand": ObsSpec(rgb=(4, 64, 64, 3), tactile=(4, 3, 32, 32), proprio=(4, 48)),
}
SMALL = {"encoder_size": "small", "cvae_size": "small"}  # CPU-sized encoders for the tests
T_SWITCH = 100  # ViTaSConfig default


def make_obs(spec: ObsSpec, b: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    obs = {
        "rgb": torch.randint(0, 256, (b, *spec.rgb), dtype=torch.uint8, generator=g),
        "tactile": torch.randn(b, *spec.tactile, generator=g),
    }
    if spec.proprio is not None:
        obs["proprio"] = torch.randn(b, *spec.proprio, generator=g)
    return obs


def _loop_nce(anchor: torch.Tensor, cand: torch.Tensor, pos: torch.Tensor, tau: float) -> torch.Tensor:
    """Independent reference: mean_i -log(sum_{j in pos_i} e^{l_ij} / sum_j e^{l_ij}) with
    l_ij = cos(anchor_i, candidate_j) / tau, in plain Python loops (float64)."""
    a, c = anchor.detach().double().tolist(), cand.detach().double().tolist()
    norm = [math.sqrt(sum(x * x for x in r)) for r in a], [math.sqrt(sum(x * x for x in r)) for r in c]
    total = 0.0
    for i in range(len(a)):
        e = [math.exp(sum(x * y for x, y in zip(a[i], c[j])) / (norm[0][i] * norm[1][j]) / tau)
             for j in range(len(c))]
        total -= math.log(sum(e[j] for j in range(len(c)) if pos[i, j]) / sum(e))
    return torch.tensor(total / len(a), dtype=anchor.dtype)


def make_info(b: int, update_index: int = 1) -> BatchInfo:
    return BatchInfo(
        update_index=update_index,
        env_index=torch.arange(b) % 2,
        time_step=torch.arange(b) // 2,
        episode_id=torch.zeros(b, dtype=torch.long),
    )


# name -> (expected loss names, modules present)
EXPECTED = {
    "vitas": ({"loss_con", "loss_recon", "loss_kl"}, {"vision", "tactile", "cvae"}),
    "vitas-released": ({"loss_con", "loss_recon", "loss_kl"}, {"vision", "tactile", "cvae"}),
    "vitas-intra": ({"loss_con", "loss_recon", "loss_kl"}, {"vision", "tactile", "cvae"}),
    "vitas-no-tactile": ({"loss_recon", "loss_kl"}, {"vision", "cvae"}),
    "vitas-unified": ({"loss_recon", "loss_kl"}, {"fusion_encoder", "cvae"}),
    "vitas-shared-encoder": ({"loss_con", "loss_recon", "loss_kl"}, {"shared_encoder", "cvae"}),
    "vitas-no-contrastive": ({"loss_recon", "loss_kl"}, {"vision", "tactile", "cvae"}),
    "vitas-no-cvae": ({"loss_con"}, {"vision", "tactile"}),
    "vitas-time-contrastive": (
        {"loss_con", "loss_recon", "loss_kl"},
        {"vision", "tactile", "cvae"},
    ),
    "vitas-block-con-grad": ({"loss_con", "loss_recon", "loss_kl"}, {"vision", "tactile", "cvae"}),
    "vitas-block-cvae-grad": ({"loss_con", "loss_recon", "loss_kl"}, {"vision", "tactile", "cvae"}),
    "cnn": (set(), {"vision", "tactile"}),
}


def test_every_vitas_family_method_is_covered():
    fam = set(list_methods("vitas")) | set(list_methods("ablation")) | set(list_methods("reference"))
    fam = {n for n in fam if method_info(n).build.__module__ == "vitas.methods.vitas"}  # no plugins
    assert fam == set(EXPECTED)
    assert {n for n in EXPECTED if method_info(n).family == "ablation"} == {
        "vitas-no-tactile", "vitas-unified", "vitas-shared-encoder", "vitas-no-contrastive",
        "vitas-no-cvae", "vitas-time-contrastive", "vitas-block-con-grad", "vitas-block-cvae-grad",
    }


def _head(m: torch.nn.Module, name: str) -> set[str]:
    """{name} if the representation has a contrastive projection head ``name`` with parameters
    (``proj_v`` / ``proj_t`` belong to their modality's side of the phase), else {}."""
    mod = getattr(m, name, None)
    return {name} if mod is not None and any(True for _ in mod.parameters()) else set()


def _project(
    m: torch.nn.Module, v: torch.Tensor, t: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """What L_CON compares: the embeddings through the projection heads when the model has them."""
    if hasattr(m, "project"):
        return m.project(v, t)
    pv, pt = getattr(m, "proj_v", None), getattr(m, "proj_t", None)
    return (pv(v) if pv is not None else v), (pt(t) if pt is not None else t)


def _modules_with_grad(m: torch.nn.Module) -> set[str]:
    """Top-level submodules with a non-zero gradient on at least one parameter."""
    return {
        n.split(".")[0]
        for n, p in m.named_parameters()
        if p.grad is not None and p.grad.abs().sum() > 0
    }


@pytest.mark.parametrize("spec_name", list(SPECS))
@pytest.mark.parametrize("name", list(EXPECTED))
def test_preset_builds_with_its_losses(name, spec_name):
    spec = SPECS[spec_name]
    torch.manual_seed(0)
    m = build_method(name, spec, **SMALL)
    losses, modules = EXPECTED[name]
    present = {
        n
        for n in ("vision", "tactile", "shared_encoder", "fusion_encoder", "cvae")
        if getattr(m, n) is not None
    }
    assert present == modules
    b = 12
    obs = make_obs(spec, b)
    out = m(obs, make_info(b))
    assert out.features.shape == (b, m.feature_dim)
    n_mod = 1 if name in ("vitas-no-tactile", "vitas-unified") else 2
    assert m.feature_dim == n_mod * m.config.embed_dim + spec.proprio[0] * spec.proprio[1]
    assert set(out.losses) == losses
    assert all(torch.isfinite(v) for v in out.losses.values())
    with torch.no_grad():
        assert m.encode(obs).shape == (b, m.feature_dim)


@pytest.mark.parametrize(
    "name", ["vitas", "vitas-intra", "vitas-no-cvae", "vitas-time-contrastive"]
)
def test_contrastive_term_trains_one_encoder_per_phase(name):
    """Eq. (5): phase u=1 (updates 1..T) trains only the tactile side, u=0 only the vision side."""
    torch.manual_seed(0)
    m = build_method(name, SPECS["gripper"], **SMALL)
    obs = make_obs(SPECS["gripper"], 12)
    tac, vis = {"tactile"} | _head(m, "proj_t"), {"vision"} | _head(m, "proj_v")
    for update, trained in ((1, tac), (T_SWITCH, tac), (T_SWITCH + 1, vis)):
        m.zero_grad()
        m(obs, make_info(12, update)).losses["loss_con"].backward()
        assert _modules_with_grad(m) == trained, update


def test_released_variant_trains_both_encoders_every_update():
    torch.manual_seed(0)
    m = build_method("vitas-released", SPECS["gripper"], **SMALL)
    assert (m.config.k, m.config.lam, m.config.mu) == (5, 0.1, 0.01)
    obs = make_obs(SPECS["gripper"], 12)
    for update in (1, T_SWITCH + 1):
        m.zero_grad()
        m(obs, make_info(12, update)).losses["loss_con"].backward()
        assert _modules_with_grad(m) == {"vision", "tactile", "proj_shared"}


def test_released_projection_is_one_shared_l2_normalised_linear():
    """vitas-released's head as released: one Linear(D -> 1024) for both modalities, orthogonal
    weights, zero bias, unit-norm outputs; the other variants keep a head per modality."""
    torch.manual_seed(0)
    m = build_method("vitas-released", SPECS["gripper"], **SMALL)
    head = m.proj_shared
    assert head is not None and not any(True for _ in m.proj_v.parameters())
    w = head.linear.weight.detach()
    assert w.shape == (1024, m.config.embed_dim) and not head.linear.bias.detach().any()
    torch.testing.assert_close(w.T @ w, torch.eye(m.config.embed_dim), atol=1e-5, rtol=0)
    x = torch.randn(6, m.config.embed_dim)
    pv, pt = m.project(x, x.clone())
    torch.testing.assert_close(pv, pt)  # the same weights on both modalities
    torch.testing.assert_close(pv.norm(dim=1), torch.ones(6))
    torch.testing.assert_close(pv, torch.nn.functional.normalize(x @ w.T, dim=1))
    assert build_method("vitas", SPECS["gripper"], **SMALL).proj_shared is None


def test_shared_encoder_contrastive_term_trains_the_shared_encoder():
    torch.manual_seed(0)
    m = build_method("vitas-shared-encoder", SPECS["gripper"], **SMALL)
    m(make_obs(SPECS["gripper"], 12), make_info(12)).losses["loss_con"].backward()
    assert _modules_with_grad(m) == {"shared_encoder"} | _head(
        m, "proj_t"
    )  # phase 1: the touch side


@pytest.mark.parametrize("name", ["vitas", "vitas-no-contrastive", "vitas-no-tactile"])
def test_cvae_terms_reach_the_encoders_and_the_cvae(name):
    torch.manual_seed(0)
    m = build_method(name, SPECS["gripper"], **SMALL)
    out = m(make_obs(SPECS["gripper"], 12), make_info(12))
    (out.losses["loss_recon"] + out.losses["loss_kl"]).backward()
    expected = {"vision", "cvae"} if name == "vitas-no-tactile" else {"vision", "tactile", "cvae"}
    assert _modules_with_grad(m) == expected


def test_cnn_has_no_auxiliary_loss_and_policy_trains_both_encoders():
    torch.manual_seed(0)
    m = build_method("cnn", SPECS["hand"], **SMALL)
    out = m(make_obs(SPECS["hand"], 8), make_info(8))
    assert out.losses == {} and float(out.total_aux_loss) == 0.0
    out.features.pow(2).mean().backward()
    assert _modules_with_grad(m) == {"vision", "tactile"}


def test_no_tactile_ignores_the_touch_input():
    torch.manual_seed(0)
    m = build_method("vitas-no-tactile", SPECS["gripper"], **SMALL).eval()
    obs = make_obs(SPECS["gripper"], 4)
    zeroed = dict(obs, tactile=torch.zeros_like(obs["tactile"]))
    with torch.no_grad():
        torch.testing.assert_close(m.encode(obs), m.encode(zeroed))


def test_table_v_options_are_plain_options():
    m = build_method("vitas", SPECS["gripper"], k=20, lam=0.5, mu=0.2, **SMALL)
    assert (m.config.k, m.config.lam, m.config.mu) == (20, 0.5, 0.2)
    for k in (1, 10, 20, 50):
        assert build_method("vitas", SPECS["gripper"], k=k, **SMALL).config.k == k
    with pytest.raises(ValueError, match="valid"):
        build_method("vitas-no-cvae", SPECS["gripper"], kk=3)
    with pytest.raises(ValueError, match="k="):
        build_method("vitas", SPECS["gripper"], k=0)


# -- time-contrastive ablation: positives are exactly the temporal neighbours -------------------
def _brute_force_neighbours(env, ep, ts, window):
    b = len(env)
    return torch.tensor(
        [
            [env[i] == env[j] and ep[i] == ep[j] and abs(ts[i] - ts[j]) <= window for j in range(b)]
            for i in range(b)
        ]
    )


def test_time_contrastive_positives_are_exactly_the_temporal_neighbours():
    m = build_method("vitas-time-contrastive", SPECS["gripper"], tc_window=2, **SMALL)
    assert isinstance(m, ViTaSRepresentation)
    env = [0, 0, 0, 0, 1, 1, 1, 0, 0, 1]
    ep = [0, 0, 0, 0, 0, 0, 0, 1, 1, 1]
    ts = [0, 1, 3, 7, 2, 4, 5, 2, 3, 0]
    info = BatchInfo(
        update_index=1,
        env_index=torch.tensor(env),
        time_step=torch.tensor(ts),
        episode_id=torch.tensor(ep),
    )
    pos = m._temporal_positives(info, len(env), torch.device("cpu"))
    expected = _brute_force_neighbours(env, ep, ts, 2)
    assert torch.equal(pos, expected)
    # a hand-checked row: sample 0 (env 0, ep 0, t 0) -> itself and sample 1 (t 1); not 2 (t 3),
    # not 7 (same env and time window but another episode), not 9 (another env)
    assert pos[0].nonzero().flatten().tolist() == [0, 1]
    assert pos[4].nonzero().flatten().tolist() == [4, 5]  # env 1: t 2 and t 4 (|dt| = 2)
    # the loss uses exactly that mask: phase 1 -> anchor = vision (frozen), candidates = touch
    torch.manual_seed(0)
    d = m.config.embed_dim
    v, t = torch.randn(len(env), d), torch.randn(len(env), d)
    pv, pt = _project(m, v, t)
    loss, u = m.contrastive_loss(v, t, info)
    assert u == 1
    torch.testing.assert_close(loss, _loop_nce(pv, pt, expected, m.config.tau))
    info.update_index = T_SWITCH + 1  # phase 0: roles swap
    loss0, u0 = m.contrastive_loss(v, t, info)
    assert u0 == 0
    torch.testing.assert_close(loss0, _loop_nce(pt, pv, expected, m.config.tau))


def test_time_contrastive_needs_the_rollout_indices():
    m = build_method("vitas-time-contrastive", SPECS["gripper"], **SMALL)
    with pytest.raises(ValueError, match="env_index"):
        m(make_obs(SPECS["gripper"], 4), BatchInfo(update_index=1))


@pytest.mark.parametrize(
    "name, blocked, trained",
    [("vitas-block-con-grad", "loss_con", {"proj_t"}),  # phase 1: the touch side's head
     ("vitas-block-cvae-grad", "loss_recon", {"cvae"}),
     ("vitas-block-cvae-grad", "loss_kl", {"cvae"})],
)
def test_gradient_blocking_ablations(name, blocked, trained):
    """Fig. 6 (c): the blocked loss gives exactly zero gradient to both encoders and a non-zero
    one to its own networks; the unblocked method sends the same loss into the encoders."""
    torch.manual_seed(0)
    obs = make_obs(SPECS["gripper"], 12)
    m = build_method(name, SPECS["gripper"], **SMALL)
    m(obs, make_info(12)).losses[blocked].backward()
    enc = [p for mod in (m.vision, m.tactile) for p in mod.parameters()]
    assert all(p.grad is None or torch.count_nonzero(p.grad) == 0 for p in enc)
    assert _modules_with_grad(m) == trained
    torch.manual_seed(0)
    ref = build_method("vitas", SPECS["gripper"], **SMALL)
    ref(obs, make_info(12)).losses[blocked].backward()
    assert {"vision", "tactile"} & _modules_with_grad(ref)
