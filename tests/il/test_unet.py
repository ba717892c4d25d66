"""ConditionalUnet1D: shapes for several horizons, conditioning is used, bad inputs rejected."""

import pytest
import torch

from vitas.il.unet import ConditionalUnet1D, SinusoidalStepEmbedding


@pytest.mark.parametrize("horizon", [4, 8, 16, 32])
@pytest.mark.parametrize("down_dims", [(16, 32), (16, 32, 64)])
def test_shapes_for_several_horizons(horizon, down_dims):
    net = ConditionalUnet1D(action_dim=7, global_cond_dim=10, down_dims=down_dims)
    if horizon % net.horizon_multiple:
        with pytest.raises(ValueError, match="multiple"):
            net(torch.randn(2, horizon, 7), torch.tensor([1, 2]), torch.randn(2, 10))
        return
    out = net(torch.randn(3, horizon, 7), torch.tensor([0, 5, 99]), torch.randn(3, 10))
    assert out.shape == (3, horizon, 7)
    assert torch.isfinite(out).all()


def test_scalar_timestep_and_no_condition():
    net = ConditionalUnet1D(action_dim=2, global_cond_dim=0, down_dims=(8, 16))
    assert net(torch.randn(2, 8, 2), 3).shape == (2, 8, 2)


def test_output_depends_on_step_and_condition():
    torch.manual_seed(0)
    net = ConditionalUnet1D(action_dim=3, global_cond_dim=4, down_dims=(16, 32)).eval()
    x, c = torch.randn(1, 8, 3), torch.randn(1, 4)
    base = net(x, torch.tensor([10]), c)
    assert not torch.allclose(base, net(x, torch.tensor([60]), c), atol=1e-5)  # step embedding
    assert not torch.allclose(base, net(x, torch.tensor([10]), c + 1.0), atol=1e-5)  # FiLM on cond
    assert torch.allclose(base, net(x, torch.tensor([10]), c))  # deterministic


def test_bad_inputs():
    net = ConditionalUnet1D(action_dim=3, global_cond_dim=4, down_dims=(16, 32))
    with pytest.raises(ValueError, match="global_cond"):
        net(torch.randn(2, 8, 3), torch.tensor([1, 1]), torch.randn(2, 5))
    with pytest.raises(ValueError, match="sample"):
        net(torch.randn(2, 8, 4), torch.tensor([1, 1]), torch.randn(2, 4))
    with pytest.raises(ValueError, match="n_groups"):
        ConditionalUnet1D(3, 4, down_dims=(12, 32))
    with pytest.raises(ValueError, match="kernel_size"):
        ConditionalUnet1D(3, 4, down_dims=(16, 32), kernel_size=4)


def test_step_embedding_known_values():
    emb = SinusoidalStepEmbedding(4)(torch.tensor([0.0, 1.0]))
    # half = 2 frequencies: 1 and 1e-4 -> [sin(k), sin(1e-4 k), cos(k), cos(1e-4 k)]
    want = torch.tensor([[0.0, 0.0, 1.0, 1.0],
                         [torch.sin(torch.tensor(1.0)), torch.sin(torch.tensor(1e-4)),
                          torch.cos(torch.tensor(1.0)), torch.cos(torch.tensor(1e-4))]])
    assert torch.allclose(emb, want, atol=1e-6)
