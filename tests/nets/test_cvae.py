"""Known answers of the CVAE (paper Eqs. 6-7): the KL term away from logvar = 0, the
reparameterised sample's mean and variance, the (mu, logvar) split and clamp, the reductions of
``losses`` and decoding from the prior.
"""

import math

import numpy as np
import pytest
import torch
from torch import nn

from vitas.nets.cvae import CVAE, kl_standard_normal


def kl_reference(mu: np.ndarray, var: np.ndarray) -> float:
    """KL(N(mu, var) || N(0, 1)) = 0.5 (var + mu^2 - 1 - ln var), summed over z, mean over batch."""
    b, l = mu.shape
    total = 0.0
    for i in range(b):
        for j in range(l):
            total += 0.5 * (var[i, j] + mu[i, j] ** 2 - 1 - math.log(var[i, j]))
    return total / b


def small_cvae(latent_dim=3, cond_in=6, image_size=32):
    torch.manual_seed(0)
    return CVAE(cond_in=cond_in, image_size=image_size, latent_dim=latent_dim, cond_dim=5, size="small")


def test_kl_at_mu_half_variance_two():
    # 0.5 * (2 + 0.25 - 1 - ln 2) = 0.27843 per dimension: the log-variance term and the
    # variance (not the std) both matter here, unlike at logvar = 0
    per_dim = 0.5 * (2 + 0.25 - 1 - math.log(2))
    assert per_dim == pytest.approx(0.27843, abs=1e-5)
    b, l = 3, 4
    mu = torch.full((b, l), 0.5, dtype=torch.float64)
    logvar = torch.full((b, l), math.log(2), dtype=torch.float64)
    # summed over the 4 latent dims, averaged over the 3 samples
    assert kl_standard_normal(mu, logvar).item() == pytest.approx(l * per_dim, rel=1e-12)


def test_kl_matches_loop_reference_on_uneven_values():
    g = torch.Generator().manual_seed(1)
    mu = torch.randn(5, 3, generator=g, dtype=torch.float64)
    logvar = torch.randn(5, 3, generator=g, dtype=torch.float64)
    ref = kl_reference(mu.numpy(), logvar.exp().numpy())
    assert kl_standard_normal(mu, logvar).item() == pytest.approx(ref, rel=1e-12)


def test_encode_splits_mu_then_logvar_and_clamps_logvar():
    cvae = small_cvae(latent_dim=3)
    with torch.no_grad():
        cvae.to_stats.weight.zero_()
        cvae.to_stats.bias.copy_(torch.tensor([0.5, -1.0, 2.0, 20.0, -20.0, 0.3]))
    mu, logvar = cvae.encode(torch.rand(2, 3, 32, 32), torch.randn(2, 5))
    torch.testing.assert_close(mu, torch.tensor([[0.5, -1.0, 2.0]]).expand(2, 3))
    torch.testing.assert_close(logvar, torch.tensor([[10.0, -10.0, 0.3]]).expand(2, 3))


def fixed_posterior(cvae: CVAE, mu: torch.Tensor, logvar: torch.Tensor, captured: list):
    """Make encode return (mu, logvar) [B, L] and decode record z (returning a blank frame)."""
    cvae.encode = lambda frame, cond: (mu, logvar)

    def decode(z, cond):
        captured.append((z, cond))
        return torch.zeros(z.shape[0], 3, cvae.image_size, cvae.image_size)

    cvae.decode = decode


def test_reparameterised_samples_have_the_posterior_mean_and_variance():
    cvae = small_cvae(latent_dim=2)
    n = 4000
    mu = torch.tensor([0.5, -1.0]).expand(n, 2)
    var = torch.tensor([2.0, 0.25])
    logvar = var.log().expand(n, 2)
    captured = []
    fixed_posterior(cvae, mu, logvar, captured)
    torch.manual_seed(123)
    _, mu_out, logvar_out = cvae(torch.rand(n, 3, 32, 32), torch.randn(n, 6))
    assert mu_out is mu and logvar_out is logvar
    z = captured[0][0]
    assert z.shape == (n, 2)
    # standard errors at n = 4000: mean sqrt(var/n) <= 0.023, variance var*sqrt(2/n) <= 0.045;
    # z = mu (variance 0) or std in place of variance (4.0, 0.0625) are far outside
    torch.testing.assert_close(z.mean(0), torch.tensor([0.5, -1.0]), atol=0.08, rtol=0)
    torch.testing.assert_close(z.var(0), var, atol=0.0, rtol=0.08)
    # the noise is fresh per sample and per dimension
    assert abs(float(torch.corrcoef(z.T)[0, 1])) < 0.06


def test_forward_conditions_decoder_on_the_projected_feature():
    cvae = small_cvae(latent_dim=2)
    captured = []
    fixed_posterior(cvae, torch.zeros(4, 2), torch.zeros(4, 2), captured)
    c = torch.randn(4, 6)
    cvae(torch.rand(4, 3, 32, 32), c)
    torch.testing.assert_close(captured[0][1], cvae.projector(c))


def test_losses_reductions():
    cvae = small_cvae(latent_dim=3)
    with torch.no_grad():
        cvae.to_stats.weight.zero_()
        cvae.to_stats.bias.copy_(torch.tensor([0.5, 0.5, -0.2, math.log(2), math.log(2), 0.4]))
    frame = torch.rand(4, 3, 32, 32)
    torch.manual_seed(5)
    recon, kl, o_hat = cvae.losses(frame, torch.randn(4, 6))
    assert o_hat.shape == frame.shape and o_hat.dtype == torch.float32
    assert 0.0 <= o_hat.min() and o_hat.max() <= 1.0  # sigmoid head
    # recon: mean over pixels, channels and batch
    assert recon.item() == pytest.approx(((o_hat - frame) ** 2).sum().item() / frame.numel(), rel=1e-5)
    mu = np.array([[0.5, 0.5, -0.2]] * 4)
    var = np.exp(np.array([[math.log(2), math.log(2), 0.4]] * 4))
    assert kl.item() == pytest.approx(kl_reference(mu, var), rel=1e-6)


def test_decode_and_sample_from_the_prior():
    cvae = small_cvae(latent_dim=3)
    c = torch.randn(4, 6)
    z = torch.randn(4, 3, generator=torch.Generator().manual_seed(7))
    out = cvae.sample(c, generator=torch.Generator().manual_seed(7))
    # the prior sample is decode(z ~ N(0, I) drawn from the given generator, f_phi(c))
    with torch.no_grad():
        torch.testing.assert_close(out, cvae.decode(z, cvae.projector(c)))
    assert out.shape == (4, 3, 32, 32)
    # decode depends on z and on cond
    with torch.no_grad():
        cond = cvae.projector(c)
        assert not torch.allclose(cvae.decode(z, cond), cvae.decode(z + 1.0, cond))
        assert not torch.allclose(cvae.decode(z, cond), cvae.decode(z, cond + 1.0))


def test_architecture_follows_the_released_code():
    cvae = CVAE(cond_in=10, image_size=64, latent_dim=7, cond_dim=9, size="small")
    convs = [m for m in cvae.encoder_conv if isinstance(m, nn.Conv2d)]
    assert [(m.in_channels, m.out_channels) for m in convs] == [(3, 8), (8, 16), (16, 32), (32, 64)]
    assert all((m.kernel_size, m.stride, m.padding) == ((4, 4), (2, 2), (1, 1)) for m in convs)
    deconvs = [m for m in cvae.decoder_conv if isinstance(m, nn.ConvTranspose2d)]
    assert [(m.in_channels, m.out_channels) for m in deconvs] == [(64, 32), (32, 16), (16, 8), (8, 3)]
    assert all((m.kernel_size, m.stride, m.padding) == ((4, 4), (2, 2), (1, 1)) for m in deconvs)
    slopes = [m.negative_slope for m in [*cvae.encoder_conv, *cvae.decoder_conv]
              if isinstance(m, nn.LeakyReLU)]
    assert slopes == [0.2] * 7
    assert isinstance(cvae.decoder_conv[-1], nn.Sigmoid)
    assert (cvae.projector[0].in_features, cvae.projector[0].out_features) == (10, 9)
    assert isinstance(cvae.projector[1], nn.ReLU)
    assert (cvae.to_stats.in_features, cvae.to_stats.out_features) == (64 * 4 * 4 + 9, 14)
    assert (cvae.from_latent.in_features, cvae.from_latent.out_features) == (7 + 9, 64 * 4 * 4)


@pytest.mark.parametrize("image_size", [32, 48])
def test_shapes_for_multiples_of_16(image_size):
    cvae = CVAE(cond_in=6, image_size=image_size, latent_dim=4, size="small")
    recon, mu, logvar = cvae(torch.rand(2, 3, image_size, image_size), torch.randn(2, 6))
    assert recon.shape == (2, 3, image_size, image_size) and mu.shape == logvar.shape == (2, 4)
    assert torch.isfinite(recon).all() and torch.isfinite(mu).all()


def test_bad_construction():
    with pytest.raises(ValueError, match="multiple of 32 for the 'paper'"):
        CVAE(cond_in=4, image_size=48)
    with pytest.raises(ValueError, match="multiple of 16 for the 'small'"):
        CVAE(cond_in=4, image_size=40, size="small")
    with pytest.raises(ValueError, match="cvae size must be one of"):
        CVAE(cond_in=4, size="huge")


def test_paper_size_is_the_released_cvae():
    """The released models/cvae.py layout (docs/reference/released_code_facts.md, Q4)."""
    cvae = CVAE(cond_in=256)
    assert (cvae.image_size, cvae.latent_dim, cvae.side) == (64, 256, 2)
    convs = [m for m in cvae.encoder_conv if isinstance(m, nn.Conv2d)]
    assert [(m.in_channels, m.out_channels) for m in convs] == [
        (3, 32), (32, 64), (64, 128), (128, 256), (256, 512)]
    assert all((m.kernel_size, m.stride, m.padding) == ((3, 3), (2, 2), (1, 1)) for m in convs)
    kinds = [type(m).__name__ for m in cvae.encoder_conv]
    assert kinds == ["Conv2d", "BatchNorm2d", "LeakyReLU"] * 5
    assert [m.negative_slope for m in cvae.encoder_conv if isinstance(m, nn.LeakyReLU)] == [0.01] * 5
    # condition: one Linear to 256, no activation; fc(cat(h, cond)) + ReLU, then mu/logvar
    assert len(cvae.projector) == 1 and cvae.projector[0].out_features == 256
    fc, act, heads = cvae.to_stats
    assert (fc.in_features, fc.out_features) == (512 * 4 + 256, 512 * 4) and isinstance(act, nn.ReLU)
    assert (heads.in_features, heads.out_features) == (512 * 4, 2 * 256)
    assert (cvae.from_latent.in_features, cvae.from_latent.out_features) == (2 * 256, 512 * 4)
    deconvs = [m for m in cvae.decoder_conv if isinstance(m, nn.ConvTranspose2d)]
    assert [(m.in_channels, m.out_channels) for m in deconvs] == [
        (512, 256), (256, 128), (128, 64), (64, 32), (32, 32)]
    assert all((m.kernel_size, m.stride, m.padding, m.output_padding)
               == ((3, 3), (2, 2), (1, 1), (1, 1)) for m in deconvs)
    tail = list(cvae.decoder_conv)[-5:]
    assert [type(m).__name__ for m in tail] == ["ConvTranspose2d", "BatchNorm2d", "LeakyReLU",
                                                "Conv2d", "Sigmoid"]
    assert (tail[3].in_channels, tail[3].out_channels, tail[3].kernel_size) == (32, 3, (3, 3))
    recon, mu, logvar = cvae(torch.rand(4, 3, 64, 64), torch.randn(4, 256))
    assert recon.shape == (4, 3, 64, 64) and mu.shape == logvar.shape == (4, 256)
    assert float(recon.detach().min()) >= 0.0 and float(recon.detach().max()) <= 1.0


def test_small_size_defaults():
    cvae = CVAE(cond_in=4, size="small")
    assert (cvae.image_size, cvae.latent_dim, cvae.side) == (64, 64, 4)
    assert cvae.projector[0].out_features == 128 and cvae.to_stats.out_features == 2 * 64


def test_decoder_channels_last_matches_the_planar_decoder():
    # decode() feeds the transposed convolutions a channels-last map (a speed choice only): the
    # frame and the weight gradients equal those of the planar layout on the same weights.
    torch.manual_seed(0)
    cvae = CVAE(cond_in=6, image_size=64, latent_dim=3, cond_dim=5, size="small")
    z, cond = torch.randn(16, 3), torch.randn(16, 5)
    runs = []
    for planar in (False, True):
        cvae.zero_grad()
        if planar:
            h = cvae.from_latent(torch.cat([z, cond], dim=1)).reshape(-1, cvae._ch_last, 4, 4)
            out = cvae.decoder_conv(h.contiguous())
        else:
            out = cvae.decode(z, cond)
        out.pow(2).sum().backward()
        runs.append((out.detach(), [p.grad.clone() for p in cvae.parameters() if p.grad is not None]))
    (o_cl, g_cl), (o_pl, g_pl) = runs
    assert o_cl.shape == (16, 3, 64, 64)
    torch.testing.assert_close(o_cl, o_pl, rtol=1e-4, atol=1e-6)
    assert len(g_cl) == len(g_pl) > 0
    for a, b in zip(g_cl, g_pl):
        torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-6)
