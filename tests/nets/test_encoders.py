"""Known answers of the encoders' input handling (``vitas.nets.encoders``).

Every input value is distinct (value = a code of its index), so a wrong permute, a missing
transpose or a pad/frame mix-up puts a different value in a slot and fails. References are
plain loops over the documented layouts:

  rgb      uint8 [B, F, H, W, 3] -> float [B, F*3, H, W]: channel f*3 + c = frame f, colour c
  tactile  [B, F, P*C, H, W] (pad-major: channel p*C + c) -> per pad [B*P, F*C, H, W]:
           row b*P + p, channel f*C + c
"""

import pytest
import torch
from torch import nn

from vitas.nets.encoders import (
    SIZES,
    EarlyFusionEncoder,
    SharedEncoder,
    TactileEncoder,
    VisionEncoder,
    get_size,
    rgb_to_float,
)
from vitas.spec import ObsSpec


def coded(shape: tuple[int, ...], dtype=torch.float32) -> torch.Tensor:
    """A tensor whose entries are all distinct (uint8: distinct modulo 256 up to 256 entries)."""
    return torch.arange(int(torch.tensor(shape).prod())).reshape(shape).to(dtype)


def rgb_reference(rgb: torch.Tensor) -> torch.Tensor:
    b, f, h, w, _ = rgb.shape
    out = torch.empty(b, f * 3, h, w)
    for i in range(b):
        for fr in range(f):
            for c in range(3):
                for y in range(h):
                    for x in range(w):
                        out[i, fr * 3 + c, y, x] = float(rgb[i, fr, y, x, c]) / 255.0
    return out


def per_pad_reference(tactile: torch.Tensor, pads: int, channels: int) -> torch.Tensor:
    b, f, _, h, w = tactile.shape
    out = torch.empty(b * pads, f * channels, h, w)
    for i in range(b):
        for p in range(pads):
            for fr in range(f):
                for c in range(channels):
                    out[i * pads + p, fr * channels + c] = tactile[i, fr, p * channels + c]
    return out


def test_rgb_to_float_layout_and_scale():
    # B=2, F=2, H=3, W=4 (H != W so an H/W swap changes the shape): 144 distinct uint8 values
    rgb = coded((2, 2, 3, 4, 3)).to(torch.uint8)
    out = rgb_to_float(rgb)
    assert out.shape == (2, 6, 3, 4) and out.dtype == torch.float32
    torch.testing.assert_close(out, rgb_reference(rgb), rtol=0, atol=0)
    assert out.max().item() == pytest.approx(143 / 255)  # uint8 is scaled by 1/255 ...
    fl = coded((1, 2, 2, 2, 3)) / 30.0
    torch.testing.assert_close(rgb_to_float(fl), rgb_reference(fl) * 255.0)  # ... floats are not
    assert rgb.max().item() == 143  # the input is not modified in place


def test_rgb_to_float_is_channels_last_and_encodes_as_planar_input():
    # The channels-last layout is a speed choice only: the encoder's output and its weight
    # gradients must match the planar (NCHW-contiguous) input on the same weights and data.
    rgb = torch.randint(0, 256, (8, 4, 64, 64, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    x = rgb_to_float(rgb)
    assert x.is_contiguous(memory_format=torch.channels_last) and not x.is_contiguous()
    torch.manual_seed(0)
    enc = VisionEncoder(frames=4, image_size=64, embed_dim=16, size="small")
    outs, grads = [], []
    for inp in (x, x.contiguous()):
        enc.zero_grad()
        out = enc.head(enc.trunk(inp).flatten(1))
        out.pow(2).sum().backward()
        outs.append(out.detach())
        grads.append([p.grad.clone() for p in enc.parameters()])
    torch.testing.assert_close(outs[0], outs[1], rtol=1e-4, atol=1e-5)
    for g_cl, g_planar in zip(*grads):
        torch.testing.assert_close(g_cl, g_planar, rtol=1e-3, atol=1e-5)
    torch.testing.assert_close(enc(rgb), outs[1], rtol=1e-4, atol=1e-5)  # forward() uses it


@pytest.mark.parametrize("shape", [(2, 3, 4, 3), (2, 2, 3, 4, 4), (1, 2, 2, 3, 4, 3)])
def test_rgb_to_float_bad_shape(shape):
    with pytest.raises(ValueError, match=r"\[B, F, H, W, 3\]"):
        rgb_to_float(torch.zeros(shape, dtype=torch.uint8))


def test_vision_encoder_sees_frames_stacked_on_channels():
    torch.manual_seed(0)
    enc = VisionEncoder(frames=2, image_size=16, embed_dim=8, size="small")
    rgb = torch.randint(0, 256, (3, 2, 16, 16, 3), dtype=torch.uint8)
    with torch.no_grad():
        expected = enc.head(enc.trunk(rgb_reference(rgb)).flatten(1))
        torch.testing.assert_close(enc(rgb), expected)
        # the newest frame matters and frame order matters
        assert not torch.allclose(enc(rgb), enc(rgb.flip(1)), atol=1e-4)
    assert enc(rgb).shape == (3, 8)


def test_per_pad_layout():
    # B=2, F=3, P=2, C=2, H=2, W=3: a pad/frame transpose or a channel mix-up moves values
    enc = TactileEncoder(frames=3, pads=2, channels=2, height=8, width=8, embed_dim=4, size="small")
    tac = coded((2, 3, 4, 2, 3))
    out = enc.per_pad(tac)
    assert out.shape == (4, 6, 2, 3)
    torch.testing.assert_close(out, per_pad_reference(tac, 2, 2), rtol=0, atol=0)
    # spot check by hand: pad 1 of sample 0, frame 2, channel 1 = input channel 1*2 + 1 of frame 2
    torch.testing.assert_close(out[1, 2 * 2 + 1], tac[0, 2, 3])
    assert enc.per_pad(tac.to(torch.float64)).dtype == torch.float32


def test_tactile_encoder_concatenates_pads_in_order():
    torch.manual_seed(0)
    enc = TactileEncoder(frames=2, pads=3, channels=1, height=8, width=8, embed_dim=6, size="small")
    tac = torch.rand(2, 2, 3, 8, 8)
    with torch.no_grad():
        maps = []
        for i in range(2):
            per = [enc.trunk(per_pad_reference(tac[i : i + 1], 3, 1)[p : p + 1]).flatten(1)
                   for p in range(3)]
            maps.append(torch.cat(per, dim=1))
        expected = enc.head(torch.cat(maps, dim=0))
        torch.testing.assert_close(enc(tac), expected)
        # pads are not interchangeable: swapping two pads changes the embedding
        assert not torch.allclose(enc(tac), enc(tac[:, :, [1, 0, 2]]), atol=1e-4)


@pytest.mark.parametrize("shape, match", [
    ((2, 3, 4, 8), "must have shape"),
    ((2, 3, 5, 8, 8), "does not match"),
    ((2, 2, 4, 8, 8), "does not match"),
])
def test_per_pad_bad_shapes(shape, match):
    enc = TactileEncoder(frames=3, pads=2, channels=2, height=8, width=8, embed_dim=4, size="small")
    with pytest.raises(ValueError, match=match):
        enc.per_pad(torch.zeros(shape))


def test_tactile_encoder_bad_construction():
    for pads, channels in [(0, 3), (2, 0)]:
        with pytest.raises(ValueError, match="pads >= 1 and channels >= 1"):
            TactileEncoder(frames=1, pads=pads, channels=channels, height=8, width=8)


def test_shared_encoder_pads_channels_and_resizes():
    torch.manual_seed(0)
    enc = SharedEncoder(frames=2, image_size=16, pads=2, channels=2, embed_dim=5, size="small")
    rgb = torch.randint(0, 256, (2, 2, 16, 16, 3), dtype=torch.uint8)
    tac = torch.rand(2, 2, 4, 8, 8)
    with torch.no_grad():
        v, t = enc(rgb, tac)
        torch.testing.assert_close(v, enc.enc(rgb))
        embeds = torch.empty(2, 2, 5)
        for i in range(2):
            for p in range(2):
                img = torch.zeros(1, 2 * 3, 16, 16)
                for fr in range(2):
                    for c in range(2):  # channel 2 of each frame stays zero
                        src = tac[i, fr, p * 2 + c]
                        img[0, fr * 3 + c] = src.repeat_interleave(2, 0).repeat_interleave(2, 1)
                embeds[i, p] = enc.enc.head(enc.enc.trunk(img).flatten(1))[0]
        torch.testing.assert_close(t, embeds.mean(1))
    # the shared encoder is the requested size preset
    assert enc.enc.trunk[0].out_channels == SIZES["small"].channels[0]
    with pytest.raises(ValueError, match="<= 3 tactile channels"):
        SharedEncoder(frames=1, image_size=16, pads=1, channels=4, embed_dim=4, size="small")


def test_shared_encoder_with_three_channels_needs_no_padding():
    torch.manual_seed(0)
    enc = SharedEncoder(frames=1, image_size=8, pads=1, channels=3, embed_dim=4, size="small")
    tac = torch.rand(2, 1, 3, 8, 8)
    with torch.no_grad():
        _, t = enc(torch.zeros(2, 1, 8, 8, 3, dtype=torch.uint8), tac)
        torch.testing.assert_close(t, enc.enc.head(enc.enc.trunk(tac[:, 0]).flatten(1)))


def test_early_fusion_encoder_stacks_resampled_touch_on_the_image_channels():
    # ablation U: input channels = F*3 image channels (f*3 + c) then F*P*C touch channels
    # (F*3 + f*P*C + j), the touch bilinearly resampled from 8x8 to the 16x16 image grid
    torch.manual_seed(0)
    enc = EarlyFusionEncoder(frames=2, image_size=16, pads=2, channels=3, embed_dim=5, size="small")
    rgb = coded((3, 2, 16, 16, 3)).remainder(256).to(torch.uint8)
    tac = torch.rand(3, 2, 6, 8, 8)
    x = enc.fuse(rgb, tac)
    assert x.shape == (3, 2 * 3 + 2 * 6, 16, 16)
    assert x.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(x[:, :6], rgb_to_float(rgb), rtol=0, atol=0)
    for f in range(2):
        for j in range(6):
            want = torch.nn.functional.interpolate(
                tac[:, f, j][:, None], size=(16, 16), mode="bilinear", align_corners=False
            )[:, 0]
            torch.testing.assert_close(x[:, 6 + f * 6 + j], want)
    # a constant touch map resamples to the same constant
    flat = enc.fuse(rgb, torch.full((3, 2, 6, 8, 8), 0.25))[:, 6:]
    torch.testing.assert_close(flat, torch.full_like(flat, 0.25))
    # one encoder: its first conv reads all 18 channels, and touch changes the embedding
    assert enc.enc.trunk[0].in_channels == 18
    with torch.no_grad():
        e = enc(rgb, tac)
        assert e.shape == (3, 5)
        assert not torch.allclose(e, enc(rgb, tac + 1.0))
    with pytest.raises(ValueError, match="tactile must have shape"):
        enc.fuse(rgb, torch.rand(3, 2, 4, 8, 8))


def test_from_spec():
    spec = ObsSpec(rgb=(2, 32, 32, 3), tactile=(2, 6, 16, 8), tactile_channels=3)
    v = VisionEncoder.from_spec(spec, 12, "small")
    assert (v.frames, v.image_size, v.head[0].out_features) == (2, 32, 12)
    assert (v.trunk[0].in_channels, v.trunk[0].out_channels) == (6, SIZES["small"].channels[0])
    t = TactileEncoder.from_spec(spec, 10, "small")
    assert (t.frames, t.pads, t.channels) == (2, 2, 3)
    assert (t.trunk[0].in_channels, t.trunk[0].out_channels) == (6, SIZES["small"].channels[0])
    assert t(torch.rand(3, 2, 6, 16, 8)).shape == (3, 10)
    with pytest.raises(ValueError, match="square"):
        VisionEncoder.from_spec(ObsSpec(rgb=(1, 32, 16, 3), tactile=None), 4, "small")
    with pytest.raises(ValueError, match=r"^this encoder needs an 'rgb' observation$"):
        VisionEncoder.from_spec(ObsSpec(rgb=None, tactile=(1, 3, 8, 8)), 4, "small")
    with pytest.raises(ValueError, match=r"^this encoder needs a 'tactile' observation$"):
        TactileEncoder.from_spec(ObsSpec(rgb=(1, 8, 8, 3), tactile=None), 4, "small")


def test_size_presets_and_architecture():
    assert get_size("paper") is SIZES["paper"]
    with pytest.raises(ValueError, match="encoder size must be one of"):
        get_size("huge")
    v = VisionEncoder(frames=2, image_size=32, embed_dim=8, size="paper")
    convs = [m for m in v.trunk if isinstance(m, nn.Conv2d)]
    assert [(m.in_channels, m.out_channels, m.kernel_size, m.stride, m.padding) for m in convs] == [
        (6, 32, (4, 4), (2, 2), (1, 1)), (32, 64, (4, 4), (2, 2), (1, 1)),
        (64, 128, (4, 4), (2, 2), (1, 1)), (128, 256, (1, 1), (1, 1), (0, 0)),
    ]
    assert v.head[0].in_features == 256 * 4 * 4 and isinstance(v.head[1], nn.LayerNorm)
    t = TactileEncoder(frames=2, pads=2, channels=3, height=16, width=16, embed_dim=8, size="small")
    convs = [m for m in t.trunk if isinstance(m, nn.Conv2d)]
    assert [(m.in_channels, m.out_channels, m.kernel_size, m.stride, m.padding) for m in convs] == [
        (6, 16, (4, 4), (2, 2), (1, 1)), (16, 32, (4, 4), (2, 2), (1, 1)),
        (32, 64, (3, 3), (1, 1), (1, 1)),
    ]
    assert t.head[0].in_features == 2 * 64 * 4 * 4 and isinstance(t.head[1], nn.LayerNorm)
    # the paper-size token head is the released 1x1 conv without activation; "small" keeps a ReLU
    assert isinstance(v.trunk[-1], nn.Conv2d) and sum(isinstance(m, nn.ReLU) for m in v.trunk) == 3
    vs = VisionEncoder(frames=2, image_size=32, embed_dim=8, size="small")
    assert isinstance(vs.trunk[-1], nn.ReLU) and sum(isinstance(m, nn.ReLU) for m in vs.trunk) == 4
    assert sum(isinstance(m, nn.ReLU) for m in t.trunk) == 3


def test_defaults_are_the_paper_preset_and_embed_128():
    v = VisionEncoder(frames=1, image_size=16)
    t = TactileEncoder(frames=1, pads=1, channels=3, height=8, width=8)
    for enc in (v, t):
        assert enc.trunk[0].out_channels == SIZES["paper"].channels[0] == 32
        assert enc.head[0].out_features == 128 and enc.head[1].normalized_shape == (128,)


def test_lite_size_is_small_with_a_stride_two_last_tactile_conv():
    small = TactileEncoder(frames=4, pads=6, channels=3, height=32, width=32, embed_dim=8, size="small")
    lite = TactileEncoder(frames=4, pads=6, channels=3, height=32, width=32, embed_dim=8, size="lite")
    def layout(t):
        return [(m.in_channels, m.out_channels, m.kernel_size, m.stride)
                for m in t.trunk if isinstance(m, nn.Conv2d)]
    assert layout(lite)[:2] == layout(small)[:2]
    assert layout(lite)[2] == (32, 64, (3, 3), (2, 2)) and layout(small)[2][3] == (1, 1)
    # 32x32 pads -> 16 -> 8 -> 4: the head reads 6 pads x 64 x 4 x 4 (small: x 8 x 8)
    assert lite.head[0].in_features == 6 * 64 * 4 * 4 == small.head[0].in_features // 4
    out = lite(torch.randn(3, 4, 18, 32, 32))
    assert out.shape == (3, 8)
    # the vision encoder of "lite" is the "small" one
    assert SIZES["lite"].channels == SIZES["small"].channels
    assert SIZES["lite"].token_dim == SIZES["small"].token_dim
