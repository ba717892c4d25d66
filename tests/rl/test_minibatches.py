"""PPO's minibatches (``vitas.rl.ppo.minibatch_indices``): shuffled samples by default, whole
trajectory segments for the time-contrastive ablation, whose positives are then the temporal
neighbours of each sample (paper Table V, "TC")."""

import pytest
import torch

from vitas.methods.base import BatchInfo
from vitas.methods.registry import build_method
from vitas.rl.ppo import minibatch_indices
from vitas.spec import ObsSpec

T, N = 32, 4  # rollout steps x environments; sample index t * N + e


def test_default_is_one_permutation_of_the_generator():
    # the default path draws exactly torch.randperm(n): runs stay bit-identical to before
    got = minibatch_indices(T * N, 32, torch.Generator().manual_seed(3))
    want = torch.randperm(T * N, generator=torch.Generator().manual_seed(3))
    assert len(got) == 4 and torch.equal(torch.cat(got), want)
    assert len(minibatch_indices(130, 32, torch.Generator().manual_seed(0))) == 4  # partial dropped


@pytest.mark.parametrize("seg", [1, 4, 8, 16])
def test_segments_are_whole_consecutive_steps_of_one_environment(seg):
    batches = minibatch_indices(T * N, 32, torch.Generator().manual_seed(0), N, seg)
    flat = torch.cat(batches)
    assert sorted(flat.tolist()) == list(range(T * N))  # every sample once per epoch
    for b in batches:
        env, step = b % N, b // N
        for k in range(0, len(b), seg):  # segment k: one env, steps s, s+1, ..., s+seg-1
            e, s = env[k : k + seg], step[k : k + seg]
            assert (e == e[0]).all() and torch.equal(s, s[0] + torch.arange(seg))
            assert int(s[0]) % seg == 0
    # segments are shuffled: the first minibatch is not simply environment 0's first steps
    assert not torch.equal(batches[0], minibatch_indices(T * N, 32, None, N, seg)[0]) or seg == 1


def test_segments_need_a_whole_rollout():
    with pytest.raises(ValueError, match="num_envs=3"):
        minibatch_indices(100, 20, None, 3, 4)


def _rollout_info():
    """env index, rollout step, episode step and episode id of each sample t * N + e; episodes
    of environment e end every 10 + 3 * e steps."""
    t = torch.arange(T).repeat_interleave(N)
    e = torch.arange(N).repeat(T)
    length = 10 + 3 * e
    return e, t, t % length, t // length


def _positives(method, idx, env, tstep, ep):
    info = BatchInfo(env_index=env[idx], time_step=tstep[idx], episode_id=ep[idx])
    return method._temporal_positives(info, len(idx), torch.device("cpu"))


def test_time_contrastive_positives_are_the_neighbours_in_the_segment():
    spec = ObsSpec(rgb=(2, 16, 16, 3), tactile=(2, 6, 8, 8), proprio=None, tactile_channels=3)
    m = build_method("vitas-time-contrastive", spec, encoder_size="small", cvae_size="small",
                     tc_window=2, tc_segment=8)
    assert m.minibatch_segment() == 8
    assert build_method("vitas", spec, encoder_size="small", cvae_size="small").minibatch_segment() == 0
    env, t, tstep, ep = _rollout_info()
    full = 0
    for idx in minibatch_indices(T * N, 32, torch.Generator().manual_seed(1), N, 8):
        pos = _positives(m, idx, env, tstep, ep)
        in_mb = torch.zeros(T * N, dtype=torch.bool)
        in_mb[idx] = True
        for i, si in enumerate(idx.tolist()):
            # positives = every sample of the minibatch from the same env and episode, |dt| <= 2
            near = (env == env[si]) & (ep == ep[si]) & ((t - t[si]).abs() <= 2)
            got = torch.zeros(T * N, dtype=torch.bool)
            got[idx[pos[i]]] = True
            assert torch.equal(got, near & in_mb), f"sample {si}"
            # ... and that includes all its neighbours in its own segment
            seg = (env == env[si]) & (t // 8 == t[si] // 8)
            assert not (near & seg & ~got).any(), f"sample {si}"
            full += int(got.sum()) == int(near.sum())
    # away from segment and episode ends every sample has all 4 neighbours + itself
    assert full / (T * N) > 0.5
    # shuffled minibatches (what PPO did before): many samples keep only themselves (44% here,
    # ~59% with the cpu preset's 128 of 1024) and hardly any has all its neighbours
    alone = full_shuffled = 0
    for idx in minibatch_indices(T * N, 32, torch.Generator().manual_seed(1)):
        n_pos = _positives(m, idx, env, tstep, ep).sum(1)
        alone += int((n_pos == 1).sum())
        full_shuffled += int((n_pos == 5).sum())
    assert alone / (T * N) > 0.3 and full_shuffled / (T * N) < 0.05


def test_tc_segment_must_divide_the_minibatch():
    spec = ObsSpec(rgb=(2, 16, 16, 3), tactile=(2, 6, 8, 8), proprio=None, tactile_channels=3)
    m = build_method("vitas-time-contrastive", spec, encoder_size="small", cvae_size="small", tc_segment=16)
    m.check_minibatch_size(128)
    with pytest.raises(ValueError, match="tc_segment=16 does not divide minibatch_size=100"):
        m.check_minibatch_size(100)


def test_trainer_builds_segment_minibatches_for_the_time_contrastive_ablation(monkeypatch):
    from tests.rl import _toys
    from vitas.rl import ppo
    from vitas.rl.config import preset_config
    from vitas.rl.train import Trainer

    _toys.register()
    seen = []
    real = ppo.minibatch_indices

    def spy(n, mb, gen=None, num_envs=1, segment_length=0):
        seen.append((n, mb, num_envs, segment_length))
        return real(n, mb, gen, num_envs, segment_length)

    monkeypatch.setattr(ppo, "minibatch_indices", spy)
    for method, seg in (("vitas-time-contrastive", 8), ("vitas", 0)):
        cfg = preset_config(
            "cpu", task=_toys.TOY_TASK, method=method, num_envs=2, num_steps=16,
            minibatch_size=16, update_epochs=2, progress=False, eval_episodes=0, device="cpu",
            env_options=("image_size=16",), method_options=("tc_segment=8", "k=4"),
        )
        tr = Trainer(cfg, torch.device("cpu"))
        try:
            seen.clear()
            tr._start_episodes()
            stats = tr._update(tr._rollout())
        finally:
            tr.close()
        assert seen == [(32, 16, 2, seg)] * 2 and stats["minibatch_updates"] == 4.0
