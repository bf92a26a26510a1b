"""Whole-arm safety: the tube bodies' axis and radii, the depth-map tissue, the mask's body check and the probe's
body guard (issue 13, "whole-arm safety"). The property test over random probes is in test_arm_probe.py."""
import numpy as np
import pytest

from probemde_core.arm import arcs, workspace
from probemde_core.arm.body import (NO_BODY_CHECK, DepthMapTissue, body_axis, body_penetration_m,
                                    carved_penetration_m, controller_limit_m, decisive_distance_m, seen_tissue,
                                    unseen_clearance_m, unseen_wall)
from probemde_core.arm.arm_config import load_arm_config, load_arm_configs
from probemde_core.arm.kinematics import arm_kinematics
from probemde_core.arm.touch import ArmTouch
from probemde_core.arm.workspace import reachability_mask
from probemde_core.camera import PinholeCamera
from probemde_core.config import split_seed_ranges
from probemde_core.errors import ProbeMDEError
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene

VAL_SEEDS = split_seed_ranges()["val"]


class Plane:
    """Tissue filling z >= depth_m (a wall facing the camera)."""

    def __init__(self, depth_m):
        self.depth_m = depth_m

    def signed_distance(self, points_m):
        return self.depth_m - np.asarray(points_m)[:, 2]


def test_depth_map_tissue_of_a_flat_wall_is_its_signed_distance():
    cam = PinholeCamera.from_fov(48, 48, 85.0)
    tissue = DepthMapTissue(cam, np.full((48, 48), 0.010))
    pts = np.array([[0.0, 0.0, 0.008], [0.0, 0.0, 0.0115], [0.0005, -0.0005, 0.0095], [0.0, 0.05, 0.001]])
    sd = tissue.signed_distance(pts)
    np.testing.assert_allclose(sd[:3], [0.002, -0.0015, 0.0005], atol=2e-4)    # within a pixel's footprint
    assert sd[3] > 0                                   # out of view: free (what the camera does not see)
    np.testing.assert_allclose(tissue.depth_at(np.array([[5.0, 7.0]]), cam.scaled(24, 24)), [0.010])
    assert np.isinf(DepthMapTissue(cam, np.full((48, 48), np.nan)).signed_distance(pts)).all()
    with pytest.raises(ValueError, match="does not match"):
        DepthMapTissue(cam, np.ones((10, 10)))


def test_tissue_outside_the_view_is_assumed_unseen_clearance_nearer():
    cam = PinholeCamera.from_fov(48, 48, 85.0)
    depth = np.full((48, 48), 0.010)
    plain, wary = DepthMapTissue(cam, depth), DepthMapTissue(cam, depth, unseen_m=0.001)
    in_view = np.array([[0.0, 0.0, 0.008], [0.0, 0.0, 0.0115]])
    np.testing.assert_array_equal(wary.signed_distance(in_view), plain.signed_distance(in_view))
    beside = np.array([[0.0, 0.0105, 0.0095]])                # just past the view's edge, near the seen wall
    assert not cam.contains(cam.project(beside)[0])[0]
    np.testing.assert_allclose(wary.signed_distance(beside), plain.signed_distance(beside) - 0.001)
    with pytest.raises(ValueError, match="unseen_m"):
        DepthMapTissue(cam, depth, far_m=0.001, unseen_m=0.001)
    cfg = load_arm_config()
    with pytest.raises(ProbeMDEError, match="unseen_clearance_m"):
        cfg.replace(**{"safety.unseen_clearance_m": -0.001})


def test_the_wall_at_the_border_goes_on_beside_the_lens():
    """safety.unseen_tissue 'wall': outside the view, tissue lies beyond the wall of the border pixel continued
    toward the lens along the optical axis (the airway wraps around the endoscope); 'nearest' is unchanged."""
    cam = PinholeCamera.from_fov(48, 48, 85.0)
    depth = np.full((48, 48), 0.010)
    nearest, wall = DepthMapTissue(cam, depth), DepthMapTissue(cam, depth, unseen_wall=True)
    edge_x = (0 - cam.cx) / cam.fx * 0.010                     # the left border's wall, 10 mm deep
    pts = np.array([[edge_x - 0.0005, 0.0, 0.005],             # beside the lens, 0.5 mm into the continued wall
                    [edge_x + 0.001, 0.0, 0.005],              # 1 mm inside the lumen
                    [0.0, 0.0, 0.008]])                        # in view: the map's own distance
    assert not cam.contains(cam.project(pts[:2])[0]).any()
    np.testing.assert_allclose(wall.signed_distance(pts[:2]), [-0.0005, 0.001], atol=1e-9)
    assert (nearest.signed_distance(pts[:2]) > 0.001).all()   # today's model: free, whatever the wall does
    np.testing.assert_array_equal(wall.signed_distance(pts[2:]), nearest.signed_distance(pts[2:]))
    open_border = depth.copy()
    open_border[:, 0] = np.nan                                 # no surface at the border: no wall to continue
    np.testing.assert_array_equal(DepthMapTissue(cam, open_border, unseen_wall=True).signed_distance(pts[:2]),
                                  DepthMapTissue(cam, open_border).signed_distance(pts[:2]))
    older = [c.replace(**{"safety.unseen_tissue": "nearest"}) for c in load_arm_configs()]
    assert seen_tissue(cam, depth, load_arm_configs(), std_m=None).unseen_wall     # the default
    assert not seen_tissue(cam, depth, older, std_m=None).unseen_wall
    with pytest.raises(ProbeMDEError, match="unseen_tissue must be one of nearest, wall"):
        load_arm_config().replace(**{"safety.unseen_tissue": "plane"})


def test_the_continued_wall_finds_the_tissue_beside_the_lens_of_a_real_scene():
    """Validation scene 100037, whose left wall runs beside the left arm's channel: points of the true wall just
    outside the view (found by tracing the scene's own field) lie in the continued wall of the rendered depth,
    which the nearest-surface model shows 0.3 to 1.5 mm away."""
    scene = AirwayScene.from_seed(100037)
    frame = render_frame(scene, 128, 128)
    cam, depth = frame.camera, np.asarray(frame.depth, dtype=np.float64)
    nearest, wall = DepthMapTissue(cam, depth), DepthMapTissue(cam, depth, unseen_wall=True)
    t = np.linspace(0.001, 0.02, 4000)
    for u, v in ((-5.0, 60.0), (-12.0, 74.0), (-20.0, 90.0), (-45.0, 74.0)):
        ray = cam.rays(np.array([[u, v]]))[0]
        inside = scene.signed_distance(t[:, None] * ray[None]) < 0
        on_wall = t[int(np.argmax(inside))] * ray                # the first tissue along this unseen ray
        assert inside.any() and not cam.contains(cam.project(on_wall[None])[0])[0]
        sd_wall, sd_nearest = wall.signed_distance(on_wall[None])[0], nearest.signed_distance(on_wall[None])[0]
        assert sd_wall <= 5e-5, (u, v)                           # the tissue is there, or nearer, to 0.05 mm
        assert sd_nearest >= 2.5e-4 + max(sd_wall, 0.0), (u, v)  # the nearest seen surface: farther


@pytest.mark.parametrize("unseen_tissue", ["nearest", "wall"])
def test_capping_the_seen_tissue_at_the_decisive_distance_changes_no_verdict(monkeypatch, unseen_tissue):
    cfgs = [c.replace(**{"safety.unseen_tissue": unseen_tissue}) for c in load_arm_configs()]
    frame = render_frame(AirwayScene.from_seed(VAL_SEEDS[0]), 48, 48)
    depth = np.asarray(frame.depth, dtype=np.float64)
    unseen = unseen_clearance_m(cfgs)
    full = DepthMapTissue(frame.camera, depth, unseen_m=unseen, unseen_wall=unseen_wall(cfgs))
    capped = seen_tissue(frame.camera, depth, cfgs, std_m=None)
    cap = decisive_distance_m(cfgs)
    assert capped.far_m == cap < full.far_m
    for cfg in cfgs:
        kin = arm_kinematics(cfg)
        a = np.random.default_rng(1).uniform(kin.lower.numpy(), kin.upper.numpy(), (400, 4))
        points, radius = arcs.body_axis_camera(cfg, a)
        pen_full, pen_capped = body_penetration_m(points, radius, full), body_penetration_m(points, radius, capped)
        for limit in (controller_limit_m(cfg), cfg.safety.max_body_penetration_m):
            np.testing.assert_array_equal(pen_full > limit, pen_capped > limit)
        assert (pen_full > controller_limit_m(cfg)).any()
        if unseen_tissue == "nearest":      # with the wall beside the lens, every random pose here presses into it
            assert (pen_full <= controller_limit_m(cfg)).any()
        tips = points[:, -1]
        sd_full, sd_capped = full.signed_distance(tips), capped.signed_distance(tips)
        np.testing.assert_array_equal(sd_full < -cfg.safety.max_penetration_m,
                                      sd_capped < -cfg.safety.max_penetration_m)
        near = np.abs(sd_full) < cap - unseen
        np.testing.assert_array_equal(sd_full[near], sd_capped[near])      # below the cap, the same distances
    capped_mask = reachability_mask(frame.camera, depth, cfgs)
    monkeypatch.setattr(workspace, "seen_tissue",                                            # uncapped
                        lambda camera, d, _cfgs, std_m: DepthMapTissue(camera, d, unseen_m=unseen,
                                                                       unseen_wall=unseen_wall(cfgs)))
    np.testing.assert_array_equal(reachability_mask(frame.camera, depth, cfgs), capped_mask)



def test_the_cached_runs_of_every_pixel_are_each_rays_own_runs():
    """The reach mask takes each pixel's first reachable run from a table per camera and arm: exact, because a
    ray's run depends on the optics and the arm alone (not on the depth or on which other rays are traced)."""
    cam = PinholeCamera.from_fov(40, 30, 85.0)
    for cfg in load_arm_configs():
        start, end = workspace.pixel_first_runs_m(cam, cfg)
        assert workspace.pixel_first_runs_m(cam, cfg)[0] is start, "computed once per camera and arm"
        assert not start.flags.writeable and np.isfinite(start).any()
        px = np.random.default_rng(0).integers(0, [40, 30], (200, 2))
        own_start, own_end = workspace.first_runs_m(cfg, cam.rays(px))
        row_major = px[:, 1] * 40 + px[:, 0]
        np.testing.assert_array_equal(start[row_major], own_start)
        np.testing.assert_array_equal(end[row_major], own_end)
        other = workspace.pixel_first_runs_m(cam.scaled(20, 15), cfg)[0]
        assert other.shape == (300,), "another camera has its own table"

def test_body_axis_runs_from_the_channel_exit_to_the_inner_tube_end_and_the_closed_form_agrees():
    for cfg in load_arm_configs():
        kin = arm_kinematics(cfg)
        a = np.random.default_rng(0).uniform(kin.lower.numpy(), kin.upper.numpy(), (20, 4))
        bb = kin.backbone(a).numpy()
        points, radius = body_axis(bb, kin.backbone_names, cfg)
        names = kin.backbone_names
        exit_, inner = [next(i for i, n in enumerate(names) if n.endswith(s)) for s in ("channel_exit", "inner_tip")]
        np.testing.assert_allclose(points[:, 0], bb[:, exit_])
        np.testing.assert_allclose(points[:, -1], bb[:, inner])       # the probe wire is the tip's, not the body's
        assert set(np.unique(radius)) == {cfg.outer.outer_diameter_m / 2, cfg.inner.outer_diameter_m / 2}
        closed, closed_radius = arcs.body_axis_camera(cfg, a)
        np.testing.assert_allclose(closed[:, -1], bb[:, inner], atol=1e-8)
        np.testing.assert_allclose(closed[:, 0], bb[:, exit_], atol=1e-8)
        assert closed_radius[0] == radius[0] and closed_radius[-1] == radius[-1]


def test_body_penetration_counts_the_tube_radius():
    cfg = load_arm_config()
    points = np.array([[[0.0, 0.0, 0.009], [0.0, 0.0, 0.0095]]])
    radius = np.array([cfg.outer.outer_diameter_m / 2, cfg.inner.outer_diameter_m / 2])
    pen = body_penetration_m(points, radius, Plane(0.010))
    np.testing.assert_allclose(pen, [radius[1] - 0.0005])           # the inner tube, 0.5 mm short of the wall
    assert controller_limit_m(cfg) == pytest.approx(cfg.safety.max_body_penetration_m - cfg.safety.body_margin_m)


def test_free_space_the_tip_crossed_is_carved_out_of_a_wrong_map():
    """A predicted wall at 10 mm that the tip crossed to 12 mm untouched is wrong near the ray: body points within
    free_radius of the crossed stretch stop counting as pressed; points farther off the ray still do."""
    ray = np.array([0.0, 0.0, 1.0])
    near = np.array([[[0.0005, 0.0, 0.0105]]])                 # on the crossed stretch, 0.5 mm into the map's wall
    far = np.array([[[0.004, 0.0, 0.0105]]])                   # 4 mm off the ray
    radius = np.array([0.0006])
    wall = Plane(0.010)
    for pts in (near, far):
        np.testing.assert_allclose(carved_penetration_m(pts, radius, wall, ray, np.array([0.0]), 0.002),
                                   body_penetration_m(pts, radius, wall))          # nothing crossed: the map
    assert carved_penetration_m(near, radius, wall, ray, np.array([0.012]), 0.002)[0] < 0
    np.testing.assert_allclose(carved_penetration_m(far, radius, wall, ray, np.array([0.012]), 0.002),
                               body_penetration_m(far, radius, wall))


def test_the_carving_ends_where_the_tip_went_furthest():
    """The tip stopped at 12 mm: the free capsule (2 mm around the crossed stretch) ends there, so a body point
    beside or beyond the stopping point lies outside it and presses as far as it is from the capsule plus its
    radius; a point of the crossed stretch nearer the lens is freed."""
    ray = np.array([0.0, 0.0, 1.0])
    radius = np.array([0.0006])
    wall = Plane(0.010)
    end = np.array([0.0, 0.0, 0.010])                         # the capsule's axis ends 2 mm before the stop
    for beside in ([0.001, 0.0, 0.012], [0.0005, 0.0, 0.0125]):
        pts = np.array([[beside]])
        outside = np.linalg.norm(pts[0, 0] - end) - 0.002
        assert outside > 0
        np.testing.assert_allclose(carved_penetration_m(pts, radius, wall, ray, np.array([0.012]), 0.002),
                                   radius + outside)
    assert carved_penetration_m(np.array([[[0.001, 0.0, 0.0105]]]), radius, wall, ray, np.array([0.012]),
                                0.002)[0] < 0


def test_body_limits_are_validated():
    cfg = load_arm_config()
    with pytest.raises(ProbeMDEError, match="max_body_penetration_m"):
        cfg.replace(**{"safety.max_body_penetration_m": -0.001})
    with pytest.raises(ProbeMDEError, match="body_margin_m"):
        cfg.replace(**{"safety.body_margin_m": -0.001})


@pytest.fixture(scope="module")
def val_world():
    scene = AirwayScene.from_seed(VAL_SEEDS[0])
    return scene, render_frame(scene, 40, 40)


#: the arms with the nearest-surface model of unseen tissue: the in-view body check alone, what the two tests below
#: measure (the continued wall beside the lens takes more pixels out on this scene: test_the_continued_wall_...)
NEAREST = [c.replace(**{"safety.unseen_tissue": "nearest"}) for c in load_arm_configs()]


def test_the_mask_leaves_out_pixels_whose_tube_body_would_press_into_the_wall(val_world):
    scene, frame = val_world
    with_body = reachability_mask(frame.camera, frame.depth, NEAREST)
    without = reachability_mask(frame.camera, frame.depth, body=False)
    assert (with_body <= without).all() and with_body.sum() < without.sum()
    assert with_body.sum() > 0.5 * without.sum()
    walled = reachability_mask(frame.camera, frame.depth)           # the default: the wall beside the lens too
    assert (walled <= with_body).all() and walled.sum() > 0


def test_the_body_guard_stops_probes_that_would_press_the_tubes_into_tissue(val_world):
    """Without the guard the tubes of some mask-reachable probes press past the limit; with the visible surface as
    the tissue, the same probes stop first (safety_stop, naming the body), and contacts stay contacts."""
    scene, frame = val_world
    reach = reachability_mask(frame.camera, frame.depth, body=False)
    v, u = np.nonzero(reach)
    px = np.stack([u, v], 1)[np.random.default_rng(1).choice(len(u), 24, replace=False)]
    free = ArmTouch(scene, frame.camera, rng=np.random.default_rng(3), tissue=NO_BODY_CHECK)   # without the guard
    free(px)
    limit = load_arm_config().safety.max_body_penetration_m
    pressed = [r.max_body_penetration_m > limit for r in free.results]
    assert any(pressed)
    guarded = ArmTouch(scene, frame.camera, NEAREST, rng=np.random.default_rng(3))
    guarded.see(frame.depth, None)
    guarded(px)
    stops = [r for r in guarded.results if "tube body" in r.reason]
    assert stops and all(r.status == "safety_stop" and r.safety_stop == "body" for r in stops)
    worst_free = max(r.max_body_penetration_m for r in free.results)
    worst_guarded = max(r.max_body_penetration_m for r in guarded.results)
    assert worst_guarded < worst_free
    assert sum(r.status == "contact" for r in guarded.results) >= len(px) // 2
