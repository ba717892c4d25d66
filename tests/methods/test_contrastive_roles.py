"""Which modality plays which role in ViTaS's contrastive term (paper Eqs. 1-4), per variant
and phase, against an independent plain-loop reference.

For phase u = 1 (Eq. 5: vision frozen, tactile trained) and u = 0 (roles swapped) the roles are
written out as a table, not derived from the code's own ``frozen, trained`` swap:

  variant   u   anchor   candidates   positives mined by   gradient reaches
  paper     1   v        t            v (top-K cosine)     t
  paper     0   t        v            t                    v
  intra     1   t        t            v                    t
  intra     0   v        v            t                    v
  time      1   v        t            temporal neighbours  t
  time      0   t        v            temporal neighbours  v
  released  *   0.5 * [ (v vs t.detach(), mined by t) + (t vs v.detach(), mined by v) ]
                (the release's InfoNCELoss: the anchor is trained, the candidates are detached
                 and mine the positives; each direction trains its anchor, so v and t both)

The reference is python loops over float64 scalars (cosine, logits anchor_i . candidate_j / tau,
-log(sum_pos exp / sum_all exp) averaged over i); autograd through it gives the reference
gradient, so both the value and where the gradient goes are compared. v and t are independent
random embeddings, so a role swap changes the number (checked in each test).
"""

import math

import pytest
import torch

from vitas.methods.base import BatchInfo
from vitas.methods.vitas import ViTaSConfig, ViTaSRepresentation
from vitas.spec import ObsSpec

SPEC = ObsSpec(rgb=(1, 16, 16, 3), tactile=(1, 3, 8, 8))
B, D, K, TAU, T_SWITCH, WINDOW = 8, 5, 3, 0.2, 2, 1
# env / episode / step of the 8 samples for the "time" variant: runs of neighbours of uneven length
ENV = [0, 0, 0, 0, 1, 1, 1, 0]
EPISODE = [0, 0, 0, 1, 0, 0, 0, 1]
STEP = [0, 1, 2, 3, 4, 5, 7, 4]

ROLES = {  # (variant, u) -> (anchor, candidates, mining, trained)
    ("paper", 1): ("v", "t", "v", "t"),
    ("paper", 0): ("t", "v", "t", "v"),
    ("intra", 1): ("t", "t", "v", "t"),
    ("intra", 0): ("v", "v", "t", "v"),
    ("time", 1): ("v", "t", "time", "t"),
    ("time", 0): ("t", "v", "time", "v"),
}
UPDATE_INDEX = {1: 1, 0: T_SWITCH + 1}  # Eq. (5) with T_switch = 2: update 1 -> u=1, 3 -> u=0


def unit(x):
    return x / math.sqrt(sum(float(e) ** 2 for e in x.detach()))


def topk_sets(mining, k):
    """P_i: the sample itself, then the k-1 others with the largest cosine similarity."""
    m = [unit(row.detach()) for row in mining]
    sets = []
    for i in range(len(m)):
        sims = {j: float(sum(m[i][d] * m[j][d] for d in range(len(m[i])))) for j in range(len(m)) if j != i}
        sets.append([i] + sorted(sims, key=lambda j: -sims[j])[: k - 1])
    return sets


def temporal_sets():
    return [
        [j for j in range(B)
         if ENV[i] == ENV[j] and EPISODE[i] == EPISODE[j] and abs(STEP[i] - STEP[j]) <= WINDOW]
        for i in range(B)
    ]


def nce_loop(anchor, candidates, pos_sets, tau):
    a = [anchor[i] / anchor[i].norm() for i in range(anchor.shape[0])]
    c = [candidates[j] / candidates[j].norm() for j in range(candidates.shape[0])]
    total = 0.0
    for i in range(len(a)):
        logits = [(a[i] * c[j]).sum() / tau for j in range(len(c))]
        num = sum(torch.exp(logits[j]) for j in pos_sets[i])
        den = sum(torch.exp(x) for x in logits)
        total = total - torch.log(num / den)
    return total / len(a)


def reference(variant, u, v, t):
    """Reference loss on leaf tensors v, t (the frozen one enters detached)."""
    if variant == "released":
        td, vd = t.detach(), v.detach()
        return 0.5 * (nce_loop(v, td, topk_sets(td, K), TAU) + nce_loop(t, vd, topk_sets(vd, K), TAU))
    anchor, cand, mining, trained = ROLES[(variant, u)]
    emb = {name: (x if name == trained else x.detach()) for name, x in (("v", v), ("t", t))}
    pos = temporal_sets() if mining == "time" else topk_sets(emb[mining], K)
    return nce_loop(emb[anchor], emb[cand], pos, TAU)


def make_rep(variant):
    cfg = ViTaSConfig(embed_dim=D, encoder_size="small", cvae_size="small", latent_dim=2, k=K,
                      tau=TAU, t_switch=T_SWITCH, variant=variant, tc_window=WINDOW)
    return ViTaSRepresentation(SPEC, cfg)


def info_for(u):
    return BatchInfo(update_index=UPDATE_INDEX[u], env_index=torch.tensor(ENV),
                     time_step=torch.tensor(STEP), episode_id=torch.tensor(EPISODE))


def embeddings(seed):
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(B, D, generator=g, dtype=torch.float64)
    t = torch.randn(B, D, generator=g, dtype=torch.float64)
    return v, t


def loss_and_grads(fn, v0, t0):
    v, t = v0.clone().requires_grad_(True), t0.clone().requires_grad_(True)
    loss = fn(v, t)
    loss.backward()
    zero = torch.zeros_like(v0)
    return loss.detach(), (zero if v.grad is None else v.grad), (zero if t.grad is None else t.grad)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("u", [1, 0])
@pytest.mark.parametrize("variant", ["paper", "intra", "time", "released"])
def test_contrastive_terms_match_the_loop_reference(variant, u, seed):
    rep = make_rep(variant)
    v0, t0 = embeddings(seed)
    got, gv, gt = loss_and_grads(lambda v, t: rep._contrastive_terms(v, t, info_for(u))[0], v0, t0)
    assert rep._contrastive_terms(v0, t0, info_for(u))[1] == u
    ref, rv, rt = loss_and_grads(lambda v, t: reference(variant, u, v, t), v0, t0)
    assert got.item() == pytest.approx(ref.item(), rel=1e-10)
    torch.testing.assert_close(gv, rv, rtol=1e-8, atol=1e-12)
    torch.testing.assert_close(gt, rt, rtol=1e-8, atol=1e-12)
    # which side is trained: the frozen modality gets exactly zero L_CON gradient
    if variant == "released":
        assert gv.abs().sum() > 0 and gt.abs().sum() > 0
    else:
        trained = ROLES[(variant, u)][3]
        g_trained, g_frozen = (gt, gv) if trained == "t" else (gv, gt)
        assert g_trained.abs().sum() > 0 and torch.count_nonzero(g_frozen) == 0


@pytest.mark.parametrize("u", [1, 0])
@pytest.mark.parametrize("variant", ["paper", "intra", "time"])
def test_the_inputs_tell_swapped_roles_apart(variant, u):
    """Guard of the test above: with these inputs every role swap gives another number."""
    v0, t0 = embeddings(0)
    anchor, cand, mining, _ = ROLES[(variant, u)]
    emb = {"v": v0, "t": t0}
    pos = temporal_sets() if mining == "time" else topk_sets(emb[mining], K)
    right = nce_loop(emb[anchor], emb[cand], pos, TAU).item()
    other = {"v": "t", "t": "v"}
    wrong = []
    if mining != "time":  # positives mined by the trained modality
        wrong.append(nce_loop(emb[anchor], emb[cand], topk_sets(emb[other[mining]], K), TAU).item())
    if anchor != cand:  # (intra: anchor = candidates, a swap is the same loss)
        wrong.append(nce_loop(emb[cand], emb[anchor], pos, TAU).item())  # anchor <-> candidates
        wrong.append(nce_loop(emb[cand], emb[cand], pos, TAU).item())  # intra instead of cross
    else:  # intra on the frozen modality instead of the trained one
        wrong.append(nce_loop(emb[other[anchor]], emb[other[anchor]], pos, TAU).item())
    assert all(abs(w - right) > 1e-3 for w in wrong), (right, wrong)
    if mining != "time":
        assert topk_sets(v0, K) != topk_sets(t0, K)


def test_released_orientation_is_told_apart_from_the_vitas_orientation():
    """Guard: the release's orientation (anchor trained, candidates mine) gives another number
    than the vitas one (anchor mines) on these inputs."""
    v0, t0 = embeddings(0)
    release = 0.5 * (nce_loop(v0, t0, topk_sets(t0, K), TAU) + nce_loop(t0, v0, topk_sets(v0, K), TAU))
    other = 0.5 * (nce_loop(v0, t0, topk_sets(v0, K), TAU) + nce_loop(t0, v0, topk_sets(t0, K), TAU))
    assert abs(release.item() - other.item()) > 1e-3


def test_released_ignores_the_phase():
    rep = make_rep("released")
    v0, t0 = embeddings(2)
    a = rep._contrastive_terms(v0, t0, info_for(1))[0]
    b = rep._contrastive_terms(v0, t0, info_for(0))[0]
    assert a.item() == b.item()


def test_contrastive_loss_projects_each_modality_with_its_own_head():
    rep = make_rep("paper").double()
    v0, t0 = embeddings(3)
    got = rep.contrastive_loss(v0, t0, info_for(1))[0]
    with torch.no_grad():
        pv, pt = rep.proj_v(v0), rep.proj_t(t0)
    assert got.item() == pytest.approx(reference("paper", 1, pv, pt).item(), rel=1e-10)
    with torch.no_grad():
        swapped = reference("paper", 1, rep.proj_t(v0), rep.proj_v(t0)).item()
    assert abs(swapped - got.item()) > 1e-3


@pytest.mark.parametrize("u", [1, 0])
def test_forward_weights_the_reference_and_reports_phase_and_retrieval(u):
    torch.manual_seed(0)
    cfg = ViTaSConfig(embed_dim=D, encoder_size="small", cvae_size="small", latent_dim=2, k=K,
                      tau=TAU, t_switch=T_SWITCH, lam=0.3, use_cvae=False)
    rep = ViTaSRepresentation(SPEC, cfg).double()
    v0, t0 = embeddings(4)
    rep.embed = lambda obs: (v0, t0)
    obs = {"rgb": torch.zeros(B, 1, 16, 16, 3, dtype=torch.uint8), "tactile": torch.zeros(B, 1, 3, 8, 8)}
    out = rep(obs, BatchInfo(update_index=UPDATE_INDEX[u]))
    with torch.no_grad():
        pv, pt = rep.proj_v(v0), rep.proj_t(t0)
    ref = reference("paper", u, pv, pt).item()
    assert out.metrics["raw_loss_con"].item() == pytest.approx(ref, rel=1e-10)
    assert out.losses["loss_con"].item() == pytest.approx(0.3 * ref, rel=1e-10)
    assert out.metrics["phase"].item() == float(u)
    # retrieval: fraction of i whose most cosine-similar projected touch row is its own
    hits = 0
    for i in range(B):
        sims = [float((unit(pv[i]) * unit(pt[j])).sum()) for j in range(B)]
        hits += max(range(B), key=lambda j: sims[j]) == i
    assert out.metrics["retrieval_v2t_top1"].item() == pytest.approx(hits / B)
    torch.testing.assert_close(out.features, torch.cat([v0, t0], dim=1))


def test_contrastive_embeddings_are_the_projected_embeddings():
    torch.manual_seed(0)
    rep = make_rep("paper")
    obs = {"rgb": torch.randint(0, 256, (B, 1, 16, 16, 3), dtype=torch.uint8),
           "tactile": torch.rand(B, 1, 3, 8, 8)}
    pv, pt = rep.contrastive_embeddings(obs)
    v, t = rep.embed(obs)
    torch.testing.assert_close(pv, rep.proj_v(v))
    torch.testing.assert_close(pt, rep.proj_t(t))


@pytest.mark.parametrize("missing", ["env_index", "time_step", "episode_id"])
def test_time_variant_needs_every_batch_field(missing):
    rep = make_rep("time")
    info = info_for(1)
    setattr(info, missing, None)
    msg = r"^variant='time' needs BatchInfo.env_index, time_step and episode_id for every sample$"
    with pytest.raises(ValueError, match=msg):
        rep._temporal_positives(info, B, torch.device("cpu"))


def test_temporal_positives_follow_the_device_and_the_loop():
    rep = make_rep("time")
    pos = rep._temporal_positives(info_for(1), B, torch.device("cpu"))
    assert [[j for j in range(B) if pos[i, j]] for i in range(B)] == temporal_sets()
    # the mask is built on the requested device (the meta device runs shapes only)
    assert rep._temporal_positives(info_for(1), B, torch.device("meta")).device.type == "meta"


def test_retrieval_metric_ranks_by_cosine_not_by_dot_product():
    # rows of t have very different norms: by cosine every v_i retrieves t_i (4/4), by the raw
    # dot product v_0 retrieves the long t_3 (3/4)
    cfg = ViTaSConfig(embed_dim=5, encoder_size="small", use_cvae=False, projection=False, k=1)
    rep = ViTaSRepresentation(SPEC, cfg)
    eye = torch.eye(5)
    v = eye[:4].clone()
    t = torch.stack([0.1 * eye[0], 0.1 * eye[1], 0.1 * eye[2], 10 * (eye[3] + 0.5 * eye[0])])
    rep.embed = lambda obs: (v, t)
    obs = {"rgb": torch.zeros(4, 1, 16, 16, 3, dtype=torch.uint8), "tactile": torch.zeros(4, 1, 3, 8, 8)}
    out = rep(obs, BatchInfo(update_index=1))
    assert out.metrics["retrieval_v2t_top1"].item() == 1.0
    rep.embed = lambda obs: (v, t[[1, 0, 2, 3]])  # two rows swapped: 2 of 4 retrieved
    assert rep(obs, BatchInfo(update_index=1)).metrics["retrieval_v2t_top1"].item() == 0.5
