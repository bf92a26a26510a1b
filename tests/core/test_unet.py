"""The sparse-conditioned U-Net of Fig. 2."""
import pytest
import torch
from torch.nn import functional as F

from probemde_core.model.unet import TOUCH_RADII_FRAC, DepthUNet, build_unet, count_parameters


def test_paper_widths_reach_h_over_8_with_256_channels_and_output_log_depth():
    m = DepthUNet((64, 128, 256))
    seen = {}
    m.up3.register_forward_hook(lambda mod, inp, out: seen.update(bottom=inp[0].shape))
    m.head.register_forward_hook(lambda mod, inp, out: seen.update(head_in=inp[0].shape))
    out = m(torch.rand(1, 3, 32, 48), -torch.ones(1, 1, 32, 48))
    assert out.shape == (1, 1, 32, 48)
    assert seen["bottom"] == (1, 256, 4, 6)                 # H/8 x W/8, 256 channels
    assert seen["head_in"][1] == 64 + 16                     # last decoder layer + lifted S (16 channels)
    assert m.lift.out_channels == 16 and m.enc1.in_channels == 3 + 16


def test_a_fourth_stage_reaches_h_over_16_and_keeps_the_paper_layers_names():
    m = DepthUNet((4, 8, 8, 16), log_variance_head=True, log_variance_context=True).eval()
    seen = {}
    m.up4.register_forward_hook(lambda mod, inp, out: seen.update(bottom=inp[0].shape))
    x, s = torch.rand(2, 3, 32, 48), -torch.ones(2, 1, 32, 48)
    s[:, :, 5, 7] = 4.0
    log_depth, log_var = m(x, s, with_log_variance=True)
    assert log_depth.shape == log_var.shape == (2, 1, 32, 48)
    assert seen["bottom"] == (2, 16, 2, 3)                   # H/16 x W/16, widths[-1] channels
    three = {n for n, _ in DepthUNet((4, 8, 8)).named_children()}
    assert three <= {n for n, _ in m.named_children()}       # enc1..3, up1..3, dec1..3, lift, head: the paper's
    assert m.dec4.out_channels == 8 and m.dec1.out_channels == 4
    assert build_unet(m.architecture()).widths == (4, 8, 8, 16)
    with pytest.raises(ValueError, match="multiple of 16"):
        m(torch.rand(1, 3, 24, 32), -torch.ones(1, 1, 24, 32))
    with pytest.raises(ValueError, match="widths must be 3 or 4"):
        DepthUNet((4, 8, 8, 16, 32))


def test_head_bias_sets_initial_log_depth_and_sparse_input_matters():
    torch.manual_seed(0)
    m = DepthUNet((4, 8, 8), init_log_depth=-3.0)
    assert float(m.head.bias.detach()) == -3.0
    s = (-torch.ones(1, 1, 16, 16)).requires_grad_(True)
    m(torch.rand(1, 3, 16, 16), s).sum().backward()
    assert s.grad.abs().sum() > 0
    # the lifted S reaches the head directly: the touched pixel's neighbourhood responds
    assert s.grad[0, 0, 8, 8] != 0


def test_rgb_is_normalised_inside_with_buffers():
    m = DepthUNet((4, 8, 8))
    names = dict(m.named_buffers())
    assert set(names) == {"rgb_mean", "rgb_std"}
    x = torch.rand(1, 3, 16, 16)
    s = -torch.ones(1, 1, 16, 16)
    a = m(x, s)
    with torch.no_grad():
        m.rgb_mean += 0.1
    assert not torch.allclose(a, m(x, s))


def test_rejects_sizes_that_are_not_multiples_of_8_or_mismatched_maps():
    m = DepthUNet((4, 8, 8))
    with pytest.raises(ValueError, match="multiple of 8"):
        m(torch.rand(1, 3, 20, 16), -torch.ones(1, 1, 20, 16))
    with pytest.raises(ValueError, match="sparse map"):
        m(torch.rand(1, 3, 16, 16), -torch.ones(1, 1, 8, 16))


def test_bf16_autocast_keeps_a_float32_head():
    m = DepthUNet((4, 8, 8))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = m(torch.rand(1, 3, 16, 16), -torch.ones(1, 1, 16, 16))
    assert out.dtype == torch.float32


def test_architecture_round_trip_and_parameter_count():
    m = DepthUNet((8, 16, 32), sparse_channels=16)
    m2 = build_unet(m.architecture())
    assert m2.architecture() == m.architecture()
    assert count_parameters(m2) == count_parameters(m) > 0
    with pytest.raises(ValueError):
        build_unet({"name": "ResNet"})
    with pytest.raises(ValueError):
        DepthUNet((8, 16))


def test_two_convs_per_stage_round_trip():
    torch.manual_seed(0)
    m = DepthUNet((4, 8, 8), convs_per_stage=2).eval()
    assert hasattr(m, "enc1_2") and hasattr(m, "dec1_2")
    again = build_unet(m.architecture())
    assert again.convs_per_stage == 2
    again.load_state_dict(m.state_dict())
    x, s = torch.rand(1, 3, 16, 16), -torch.ones(1, 1, 16, 16)
    with torch.no_grad():
        torch.testing.assert_close(again.eval()(x, s), m(x, s))


def test_log_variance_head_is_optional_and_recorded():
    plain = DepthUNet((4, 8, 8))
    with pytest.raises(ValueError, match="no log-variance head"):
        plain(torch.rand(1, 3, 16, 16), -torch.ones(1, 1, 16, 16), with_log_variance=True)
    assert "log_variance_head" not in plain.architecture()
    members = []
    for k in range(2):
        torch.manual_seed(k)
        members.append(DepthUNet((4, 8, 8), log_variance_head=True))
    assert build_unet(members[0].architecture()).has_log_variance
    x, s = torch.rand(2, 3, 16, 16), -torch.ones(2, 1, 16, 16)
    s[:, :, 4, 4] = 5.0
    log_depth, log_var = members[0](x, s, with_log_variance=True)
    assert log_depth.shape == log_var.shape == (2, 1, 16, 16)
    torch.testing.assert_close(log_depth, members[0](x, s))            # the depth path is the paper's network
    assert float(log_var.detach().mean()) == pytest.approx(-4.0, abs=0.5)   # initialised near INIT_LOG_VARIANCE


def test_context_variance_head_sees_where_the_touches_are():
    members = []
    for k in range(2):
        torch.manual_seed(k)
        members.append(DepthUNet((4, 8, 8), log_variance_head=True, log_variance_context=True))
    arch = members[0].architecture()
    assert arch["log_variance_context"] and build_unet(arch).log_variance_context
    assert not DepthUNet((4, 8, 8), log_variance_context=True).log_variance_context   # only with a head
    x, s = torch.rand(2, 3, 32, 32), -torch.ones(2, 1, 32, 32)
    s[:, :, 4, 4] = 5.0
    near = members[0]._touch_near(s)
    assert near.shape == (2, 3, 32, 32)
    # within 1 px (32/32), 3 px (32/12) and 6 px (32/5) of the touch, nowhere else
    assert [int(near[0, i].sum()) for i in range(3)] == [9, 49, 121]
    log_depth, log_var = members[0](x, s, with_log_variance=True)
    torch.testing.assert_close(log_depth, members[0](x, s))            # the depth path is still the paper's
    far = s.clone()
    far[:, :, 4, 4], far[:, :, 28, 28] = -1.0, 5.0
    moved = members[0](x, far, with_log_variance=True)[1]
    assert not torch.allclose(moved[..., :10, :10], log_var[..., :10, :10]), "the head sees where the touch is"


def test_touch_maps_equal_a_square_max_filter_at_every_radius():
    # the separable (row, then column) max filter of _touch_near is the square one, exactly
    torch.manual_seed(1)
    net = DepthUNet((4, 8, 8), log_variance_head=True, log_variance_context=True)
    s = -torch.ones(3, 1, 64, 64)
    s[torch.rand(3, 1, 64, 64) < 0.01] = 4.0
    near = net._touch_near(s)
    touched = (s >= 0).float()
    for i, f in enumerate(TOUCH_RADII_FRAC):
        r = max(1, round(f * 64))
        torch.testing.assert_close(near[:, i:i + 1], F.max_pool2d(touched, 2 * r + 1, stride=1, padding=r),
                                   rtol=0, atol=0)
