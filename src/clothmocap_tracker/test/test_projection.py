"""The fused projection and contour kernels against the plain numpy/OpenCV definitions."""

import numpy as np
import pytest

from clothmocap_core import kinematics as kin
from clothmocap_core.raster import rasterize
from clothmocap_tracker import synthetic_scene as ss
from clothmocap_tracker.correspondences import camera_correspondences, image_contour
from clothmocap_tracker.projection import (contour_pixels, project_model, project_working,
                                           to_working)


@pytest.fixture(scope='module')
def scene():
    rig = ss.make_rig(width=320, height=240, focal=310.0,
                      distortion=(-0.2, 0.05, 1e-3, -2e-3, 0.01))
    subject = ss.make_subject()
    th = np.zeros(kin.N_JOINTS)
    th[0], th[3], th[5], th[8] = 0.5, 0.7, -0.3, 0.2
    M = ss.root_pose(0.1, 0.05, 0.4)
    V = kin.transform_points(subject.transforms(M, th), subject.vertices, subject.segment)
    return rig, subject, V


@pytest.mark.parametrize('scale', [1.0, 0.5, 0.25])
def test_project_working_matches_camera_project(scene, scale):
    rig, _, V = scene
    for cam in rig.cameras:
        uv, depth = project_working(cam, V, scale)
        uv0, depth0 = cam.project(V)
        assert np.allclose(uv, to_working(uv0, scale), rtol=0, atol=1e-9)
        assert np.allclose(depth, depth0, rtol=0, atol=1e-12)


def test_model_contour_is_the_mask_contour_lifted_to_the_surface(scene):
    rig, subject, V = scene
    for cam in rig.cameras:
        view = project_model(cam, V, subject.faces, subject.segment, scale=0.5)
        uv, depth = project_working(cam, V, 0.5)
        mask, _, tri = rasterize(uv, depth, subject.faces, 160, 120, zbuffer=True)
        assert np.array_equal(view.mask, mask)
        _, xy = contour_pixels(mask)
        xy = xy[tri[xy[:, 1], xy[:, 0]] >= 0]
        assert len(xy) > 50 and np.array_equal(view.contour, xy)
        # Each lifted point lies on its pixel's front-most triangle and projects back onto it.
        back = to_working(cam.project(view.points)[0], 0.5)
        assert np.abs(back - view.contour).max() < 0.02
        f = tri[xy[:, 1], xy[:, 0]]
        assert np.all((view.segment[:, None] == subject.segment[subject.faces[f]]).any(1))


def test_correspondences_pair_within_range_and_weights_sum_to_one(scene):
    rig, subject, V = scene
    cam = rig.cameras[1]
    view = project_model(cam, V, subject.faces, subject.segment, scale=0.5)
    truth = project_model(cam, V + [0.03, 0.0, 0.0], subject.faces, subject.segment, 1.0,
                          with_contour=False).mask
    cont = image_contour(cam, truth, 0.5)
    corr = camera_correspondences(view, cont, 3, both_directions=True, max_px=10.0)
    one = camera_correspondences(view, cont, 3, both_directions=False, max_px=10.0)
    assert 0 < len(one) < len(corr)
    assert np.all(corr.pixel_distance <= 10.0) and np.all(corr.camera == 3)
    assert corr.weight[:len(one)].sum() == pytest.approx(1.0)
    assert corr.weight[len(one):].sum() == pytest.approx(1.0)
    # The model -> image pairs come first, in model contour order, with their image lines.
    d, i = cont.tree.query(view.contour)
    keep = (d <= 10.0) & (np.sum(view.normal * cont.normal[i], axis=1) >= 0.3)
    assert np.array_equal(one.points, view.points[keep])
    assert np.array_equal(one.n, cont.n[i[keep]]) and np.array_equal(one.m, cont.m[i[keep]])
