"""``encoder_epochs``: the first epochs of an update run the method (encoders + auxiliary
losses), the later ones train the actor-critic heads alone on features computed once.

Known answers: the method's parameters after an update of E epochs with ``encoder_epochs=1``
are exactly those after a 1-epoch update (the same minibatches, drawn from the same generator);
``encoder_epochs`` 0 and ``update_epochs`` are the same update, bit for bit; a heads-only epoch's
policy step is the step taken on ``method.encode`` of the updated method, in evaluation mode.
"""

import copy

import pytest
import torch
from torch import nn

from tests.rl.test_ppo_update import CLIP, _agent, _rollout
from vitas.methods.base import BatchInfo, Method, MethodOutput
from vitas.rl.config import preset_config
from vitas.rl.ppo import ActorCritic, PPOHyper, ppo_update, rollout_features
from vitas.spec import ObsSpec


class AuxMethod(Method):
    """features = tanh(W proprio) with one auxiliary loss and a dropout that only training mode
    applies (so evaluation- and training-mode features differ, and the test can tell which one
    the heads-only epochs used). Records the BatchInfo of every training forward."""

    name = "test-aux"

    def __init__(self) -> None:
        super().__init__(ObsSpec(rgb=None, tactile=None, proprio=(1, 2)))
        torch.manual_seed(0)
        self.lin = nn.Linear(2, 3)
        self.drop = nn.Dropout(0.5)
        self.feature_dim = 3
        self.infos: list[BatchInfo] = []

    def encode(self, obs):
        return torch.tanh(self.drop(self.lin(obs["proprio"][:, -1])))

    def forward(self, obs, info: BatchInfo) -> MethodOutput:
        self.infos.append(info)
        f = self.encode(obs)
        return MethodOutput(f, losses={"loss_aux": 0.1 * f.pow(2).mean()})


def _setup():
    torch.manual_seed(1)
    method = AuxMethod()
    policy = ActorCritic(3, 1, hidden_sizes=(8,), log_std_init=-0.5)
    opt = torch.optim.Adam([*method.parameters(), *policy.parameters()], lr=1e-2)
    return method, policy, opt


def _update(epochs: int, encoder_epochs: int, seed: int = 3):
    method, policy, opt = _setup()
    hp = PPOHyper(update_epochs=epochs, encoder_epochs=encoder_epochs, minibatch_size=4,
                  clip_coef=CLIP)
    torch.manual_seed(seed)  # dropout masks
    stats, upd = ppo_update(method, policy, opt, _rollout(3), hp, 0, torch.device("cpu"),
                            torch.Generator().manual_seed(7))
    return method, policy, stats, upd


def _params(m: nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in m.parameters()]


def test_the_method_after_heads_only_epochs_is_the_method_after_its_encoder_epochs():
    m1, p1, s1, upd1 = _update(epochs=1, encoder_epochs=0)
    m3, p3, s3, upd3 = _update(epochs=3, encoder_epochs=1)
    for a, b in zip(_params(m1), _params(m3)):
        assert torch.equal(a, b)  # the heads-only epochs did not touch the method
    # ... but they trained the heads further
    assert any(not torch.equal(a, b) for a, b in zip(_params(p1), _params(p3)))
    # the method ran on the 3 minibatches of the first epoch only; update_index counts them
    assert upd1 == upd3 == 3 and [i.update_index for i in m3.infos] == [1, 2, 3]
    assert s3["minibatch_updates"] == 9 and s3["heads_only_updates"] == 6
    # the auxiliary loss is averaged over the minibatches that computed it
    assert s3["loss_aux"] == pytest.approx(s1["loss_aux"], rel=1e-6)


def test_encoder_epochs_zero_and_all_are_the_same_update():
    ma, pa, sa, _ = _update(epochs=2, encoder_epochs=0)
    mb, pb, sb, _ = _update(epochs=2, encoder_epochs=2)
    for a, b in zip(_params(ma) + _params(pa), _params(mb) + _params(pb)):
        assert torch.equal(a, b)
    assert sa["heads_only_updates"] == sb["heads_only_updates"] == 0
    assert sa == sb


def test_heads_only_steps_use_the_evaluation_mode_features_of_the_updated_method():
    """Replay the heads-only epoch by hand: after the encoder epoch, take eval-mode features of
    the updated method for all 12 samples and run a plain PPO epoch of a features-only method
    on them with a copy of the policy and optimizer; the heads must come out the same."""
    method, policy, opt = _setup()
    rollout = _rollout(3)
    gen = torch.Generator().manual_seed(7)
    hp1 = PPOHyper(update_epochs=1, minibatch_size=4, clip_coef=CLIP)
    torch.manual_seed(3)
    ppo_update(method, policy, opt, rollout, hp1, 0, torch.device("cpu"), gen)
    feats = rollout_features(method, rollout, torch.device("cpu"))
    assert method.training  # rollout_features restores training mode
    method.eval()
    with torch.no_grad():
        assert torch.equal(feats, method.encode({"proprio": rollout.obs["proprio"]}))
    method.train()

    class Cached(Method):
        def __init__(self) -> None:
            super().__init__(ObsSpec(rgb=None, tactile=None, proprio=(1, 2)))
            self.feature_dim = 3

        def encode(self, obs):
            return feats[obs["proprio"][:, 0, 0].long()]

        def forward(self, obs, info):
            return MethodOutput(self.encode(obs))

    # the heads-only epoch by hand: the policy and its optimizer (Adam state included) as they
    # are after the encoder epoch, one more PPO epoch on the cached features
    ref_policy, ref_opt = copy.deepcopy((policy, opt))
    ref_rollout = copy.copy(rollout)
    ref_rollout.obs = {"proprio": torch.arange(12.0)[:, None, None].expand(12, 1, 2).clone()}
    ppo_update(Cached(), ref_policy, ref_opt, ref_rollout, hp1, 3, torch.device("cpu"), gen)

    # the same update in one call: epochs 1 (method) + 2 (heads only) from the same start
    m2, p2, o2 = _setup()
    hp2 = PPOHyper(update_epochs=2, encoder_epochs=1, minibatch_size=4, clip_coef=CLIP)
    torch.manual_seed(3)
    ppo_update(m2, p2, o2, rollout, hp2, 0, torch.device("cpu"), torch.Generator().manual_seed(7))
    for a, b in zip(_params(ref_policy), _params(p2)):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)


def test_bad_encoder_epochs_are_clear_errors():
    method, policy = _agent()
    opt = torch.optim.SGD([*method.parameters(), *policy.parameters()], lr=0.0)
    with pytest.raises(ValueError, match="encoder_epochs"):
        ppo_update(method, policy, opt, _rollout(), PPOHyper(encoder_epochs=-1), 0,
                   torch.device("cpu"))
    for bad in (-1, 9, 1.5):
        with pytest.raises(ValueError, match="encoder_epochs"):
            preset_config("cpu", update_epochs=8, encoder_epochs=bad)
    assert preset_config("cpu", encoder_epochs=0).encoder_epochs == 0
