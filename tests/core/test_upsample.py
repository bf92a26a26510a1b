"""Depth at the camera's resolution: the output_resolution spellings, RGB-guided upsampling that puts a depth edge
where the image has it, NaN-awareness, and the planner's view of an upsampled prediction."""
import numpy as np
import pytest

from probemde_core.errors import ProbeMDEError
from probemde_core.model.prediction import Prediction
from probemde_core.resolution import output_size
from probemde_core.model.upsample import bilinear_upsample, guided_upsample


@pytest.mark.parametrize("spec, size", [("model", (64, 64)), ("camera", (640, 480)), ("320x240", (320, 240)),
                                        (" 1280 X 1024 ", (1280, 1024))])
def test_output_size_spellings(spec, size):
    assert output_size(spec, (64, 64), (640, 480)) == size


@pytest.mark.parametrize("spec", ["huge", "0x10", "64", "64x", "-3x4", "9000x10"])
def test_a_bad_output_resolution_is_named(spec):
    with pytest.raises(ProbeMDEError, match="output_resolution"):
        output_size(spec, (64, 64), (640, 480))


def _step_scene(edge_px: int = 37, size: int = 64, grid: int = 16):
    """A camera image with a sharp colour edge at column ``edge_px`` and the depth a coarse network would give:
    near (10 mm) left of the edge, far (20 mm) right of it, on a ``grid`` x ``grid`` grid."""
    truth = np.where(np.arange(size) < edge_px, 0.010, 0.020)[None, :].repeat(size, 0)
    rgb = np.where(truth[..., None] < 0.015, [200, 80, 70], [60, 20, 20]).astype(np.uint8)
    coarse = truth.reshape(grid, size // grid, grid, size // grid).mean(axis=(1, 3))   # the edge block is a mix
    return truth, rgb, coarse


def test_guided_upsampling_puts_the_depth_edge_where_the_image_has_it():
    truth, rgb, coarse = _step_scene()
    guided = guided_upsample({"depth": coarse}, rgb, (64, 64))["depth"]
    plain = bilinear_upsample({"depth": coarse}, (64, 64))["depth"]
    err_guided, err_plain = np.abs(guided - truth).mean(), np.abs(plain - truth).mean()
    assert err_guided < 0.5 * err_plain, (err_guided, err_plain)
    assert (guided[:, 30:35] < 0.0125).all() and (guided[:, 40:45] > 0.0175).all()   # a sharp edge, not a ramp
    assert guided.dtype == np.float32 and guided.shape == (64, 64)


def test_a_flat_map_stays_flat_whatever_the_image():
    rgb = np.random.default_rng(0).integers(0, 256, (40, 48, 3), dtype=np.uint8)
    out = guided_upsample({"depth": np.full((8, 8), 0.012), "variance": np.full((8, 8), 4e-6)}, rgb, (48, 40))
    assert out["depth"].shape == (40, 48) == out["variance"].shape
    np.testing.assert_allclose(out["depth"], 0.012, rtol=1e-5)
    np.testing.assert_allclose(out["variance"], 4e-6, rtol=1e-5)


def test_non_finite_grid_values_get_no_weight():
    depth = np.full((8, 8), 0.015)
    depth[3, 3] = np.nan                                  # one unknown grid pixel: its neighbours fill it in
    rgb = np.full((32, 32, 3), 128, dtype=np.uint8)
    out = guided_upsample({"depth": depth}, rgb, (32, 32))["depth"]
    np.testing.assert_allclose(out, 0.015, rtol=1e-5)
    nothing = guided_upsample({"depth": np.full((4, 4), np.nan)}, rgb, (32, 32))["depth"]
    assert np.isnan(nothing).all()                        # no finite neighbour: NaN, not an invented depth


def test_maps_of_different_shapes_are_refused():
    with pytest.raises(ProbeMDEError, match="one shape"):
        guided_upsample({"depth": np.ones((4, 4)), "variance": np.ones((4, 5))}, np.zeros((8, 8, 3)), (8, 8))


def test_the_planner_sees_an_upsampled_prediction_on_the_gradients_grid():
    truth, rgb, coarse = _step_scene()
    maps = guided_upsample({"depth": coarse, "variance": coarse ** 2}, rgb, (64, 64))
    pred = Prediction.from_server(maps["depth"], maps["variance"], 1e-6, np.zeros((16, 16)))
    assert pred.depth.shape == (16, 16) == pred.variance.shape
    np.testing.assert_allclose(pred.depth, coarse, rtol=0.05)     # back on the grid, close to what was predicted
    same = Prediction.from_server(coarse, coarse, 1e-6, np.zeros((16, 16)))
    assert same.depth is coarse                                   # model resolution: untouched
