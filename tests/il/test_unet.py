"""ConditionalUnet1D: shapes for several horizons, conditioning is used, bad inputs rejected."""

import pytest
import torch

from vitas.il.unet import ConditionalUnet1D, GemmConv1d, SinusoidalStepEmbedding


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


@pytest.mark.parametrize("k,stride,pad", [(1, 1, 0), (3, 2, 1), (5, 1, 2), (4, 2, 1), (5, 1, 0)])
@pytest.mark.parametrize("batch,length", [(1, 4), (1, 16), (3, 9)])
def test_gemm_conv1d_equals_conv1d_forward_and_backward(k, stride, pad, batch, length):
    """GemmConv1d (unfold + one matmul) = F.conv1d on the same weights, values and gradients
    (float32, tolerance 1e-5 absolute on outputs of magnitude ~1)."""
    torch.manual_seed(k * 100 + length)
    m = GemmConv1d(6, 5, k, stride=stride, padding=pad)
    x = torch.randn(batch, 6, length, requires_grad=True)
    x_ref = x.detach().clone().requires_grad_(True)
    if length + 2 * pad < k:  # too short for the kernel: both refuse
        with pytest.raises(RuntimeError):
            torch.nn.functional.conv1d(x_ref, m.weight, m.bias, stride=stride, padding=pad)
        with pytest.raises(RuntimeError):
            m(x)
        return
    y = m(x)
    y_ref = torch.nn.functional.conv1d(x_ref, m.weight, m.bias, stride=stride, padding=pad)
    assert y.shape == y_ref.shape == (batch, 5, (length + 2 * pad - k) // stride + 1)
    torch.testing.assert_close(y, y_ref, atol=1e-5, rtol=0)
    g = torch.randn_like(y)
    gw, gb, gx = torch.autograd.grad((y * g).sum(), (m.weight, m.bias, x))
    gw_ref, gb_ref, gx_ref = torch.autograd.grad((y_ref * g).sum(), (m.weight, m.bias, x_ref))
    for a, b in ((gw, gw_ref), (gb, gb_ref), (gx, gx_ref)):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0)


def test_gemm_conv1d_is_a_conv1d_for_checkpoints_and_rejects_what_it_does_not_compute():
    ref = torch.nn.Conv1d(4, 8, 5, padding=2)
    m = GemmConv1d(4, 8, 5, padding=2)
    m.load_state_dict(ref.state_dict())  # same keys and shapes: old checkpoints load
    x = torch.randn(2, 4, 7)
    torch.testing.assert_close(m(x), ref(x), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="groups=1"):
        GemmConv1d(4, 8, 3, groups=2)
    with pytest.raises(ValueError, match="groups=1"):
        GemmConv1d(4, 8, 3, padding="same")
    with pytest.raises(ValueError, match=r"\[B, 4, L\]"):
        m(torch.randn(2, 3, 7))


def test_unet_with_gemm_convs_equals_the_native_conv_path(monkeypatch):
    """The whole U-Net: the GEMM convolutions give the native Conv1d path's noise prediction on
    the same weights (batch 1, the server's case, and batch 8), within 1e-5."""
    torch.manual_seed(0)
    net = ConditionalUnet1D(action_dim=7, global_cond_dim=12, down_dims=(16, 32, 64)).eval()
    assert any(isinstance(m, GemmConv1d) for m in net.modules())
    for b in (1, 8):
        x, k, c = torch.randn(b, 16, 7), torch.randint(0, 100, (b,)), torch.randn(b, 12)
        with torch.no_grad():
            ours = net(x, k, c)
            with monkeypatch.context() as mp:
                mp.setattr(GemmConv1d, "forward", torch.nn.Conv1d.forward)
                native = net(x, k, c)
        torch.testing.assert_close(ours, native, atol=1e-5, rtol=0)


def test_precomputed_films_equal_the_step_by_step_conditioning():
    """precompute_films over a whole schedule gives each step's forward the same noise
    prediction as conditioning that step alone (batch 1 and 3), within 1e-5; bad films refused."""
    torch.manual_seed(0)
    net = ConditionalUnet1D(action_dim=4, global_cond_dim=6, down_dims=(16, 32, 64)).eval()
    steps = torch.tensor([90, 60, 30, 0])
    for b in (1, 3):
        x, c = torch.randn(b, 8, 4), torch.randn(b, 6)
        with torch.no_grad():
            films = net.precompute_films(steps, c)
            assert len(films) == len(steps) and len(films[0]) == len(net.res_blocks())
            for t, film in zip(steps, films):
                torch.testing.assert_close(net(x, t, films=film), net(x, t, c), atol=1e-5, rtol=0)
            # and the steps differ from each other (the films carry the step)
            assert not torch.allclose(net(x, 0, films=films[0]), net(x, 0, films=films[-1]))
    with pytest.raises(ValueError, match="films must hold"):
        net(torch.randn(1, 8, 4), 0, films=films[0][:-1])
    with pytest.raises(ValueError, match="films must hold"):
        net(torch.randn(2, 8, 4), 0, films=films[0])  # films of batch 3


def test_traced_step_equals_forward_follows_the_weights_and_falls_back(monkeypatch):
    """The sampler's TorchScript step: the same noise prediction as forward; it shares the
    parameter tensors (an in-place change is seen), new parameter tensors trace again, and a
    failing trace warns and returns None (eager sampling)."""
    torch.manual_seed(0)
    net = ConditionalUnet1D(action_dim=3, global_cond_dim=5, down_dims=(16, 32)).eval()
    x, c = torch.randn(1, 8, 3), torch.randn(1, 5)
    with torch.no_grad():
        film = net.precompute_films(torch.tensor([7]), c)[0]
        flat = [v for pair in film for v in pair]
        step = net.traced_step(x, film)
        assert isinstance(step, torch.jit.ScriptModule)
        assert net.traced_step(x, film) is step  # cached
        torch.testing.assert_close(step(x, *flat), net(x, 7, c), atol=1e-6, rtol=0)
        net.final[1].bias.add_(0.5)  # in place: the trace sees it
        torch.testing.assert_close(step(x, *flat), net(x, 7, c), atol=1e-6, rtol=0)
        net.final[1].bias = torch.nn.Parameter(net.final[1].bias + 1.0)  # new tensor: new trace
        step2 = net.traced_step(x, film)
        assert step2 is not step
        torch.testing.assert_close(step2(x, *flat), net(x, 7, c), atol=1e-6, rtol=0)

        def broken(*a, **k):
            raise RuntimeError("no TorchScript")

        monkeypatch.setattr(torch.jit, "trace", broken)
        with pytest.warns(RuntimeWarning, match="sampling eagerly"):
            assert net.traced_step(torch.randn(2, 8, 3), net.precompute_films(torch.tensor([7]), c.repeat(2, 1))[0]) is None
