"""The fused projection and contour kernels against the plain numpy/OpenCV definitions."""

import cv2
import numpy as np
import pytest

from clothmocap_core import kinematics as kin
from clothmocap_core.raster import model_window, rasterize, rasterize_window
from clothmocap_tracker import synthetic_scene as ss
from clothmocap_tracker.correspondences import (ContourGrid, camera_correspondences,
                                                camera_step, image_contour)
from clothmocap_tracker.projection import (contour_normals, contour_pixels, project_model,
                                           project_working, to_working)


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


def _reference_contour(cam, V, faces):
    """Return the full-image z-buffer mask, triangles and model contour pixels (scale 0.5)."""
    uv, depth = project_working(cam, V, 0.5)
    mask, _, tri = rasterize(uv, depth, faces, 160, 120, zbuffer=True)
    _, xy = contour_pixels(mask)
    return mask, tri, xy[tri[xy[:, 1], xy[:, 0]] >= 0]


def test_model_contour_is_the_mask_contour_lifted_to_the_surface(scene):
    rig, subject, V = scene
    for cam in rig.cameras:
        view = project_model(cam, V, subject.faces, subject.segment, scale=0.5)
        mask, tri, xy = _reference_contour(cam, V, subject.faces)
        assert np.array_equal(view.mask, mask)
        assert len(xy) > 50 and np.array_equal(view.contour, xy)
        # Each lifted point lies on its pixel's front-most triangle and projects back onto it.
        back = to_working(cam.project(view.points)[0], 0.5)
        assert np.abs(back - view.contour).max() < 0.02
        f = tri[xy[:, 1], xy[:, 0]]
        assert np.all((view.segment[:, None] == subject.segment[subject.faces[f]]).any(1))


def test_window_rasterization_is_the_full_image_one_cropped():
    rng = np.random.default_rng(3)
    uv = rng.uniform(-40.0, 200.0, (300, 2))
    depth = rng.uniform(-0.5, 3.0, 300)          # some triangles behind the camera
    uv[7] = np.nan                                 # and one vertex that projects nowhere
    faces = rng.integers(0, 300, (120, 3))
    mask, zbuf, ids = rasterize(uv, depth, faces, 160, 120, zbuffer=True)
    window = model_window(uv, depth, 160, 120)
    x_lo, y_lo, x_hi, y_hi = window
    ys, xs = np.nonzero(mask)
    assert xs.min() >= x_lo and xs.max() < x_hi and ys.min() >= y_lo and ys.max() < y_hi
    for win in (window, (20, 10, 90, 70)):          # also a window that cuts triangles
        x_lo, y_lo, x_hi, y_hi = win
        m, z, i = rasterize_window(uv, depth, faces, win)
        assert np.array_equal(m, mask[y_lo:y_hi, x_lo:x_hi])
        assert np.array_equal(z, zbuf[y_lo:y_hi, x_lo:x_hi])
        assert np.array_equal(i, ids[y_lo:y_hi, x_lo:x_hi])
    assert model_window(uv, -np.ones(300), 160, 120) is None
    assert model_window(uv + 1000.0, depth, 160, 120) is None


def test_model_contour_at_the_image_border(scene):
    # Only the window of the model is rasterized: a model cut by the image border keeps its
    # border pixels as contour, as in the full-image definition.
    rig, subject, V = scene
    cam = rig.cameras[0]
    right = cam.R[0]                      # the camera's x axis in the world
    borders = set()
    for shift in (2.0 * right, -2.0 * right, [0.0, 0.0, 1.5], [0.0, 0.0, -1.5]):
        Vs = V + shift
        view = project_model(cam, Vs, subject.faces, subject.segment, scale=0.5)
        mask, _, xy = _reference_contour(cam, Vs, subject.faces)
        assert np.array_equal(view.mask, mask)
        assert len(xy) > 20 and np.array_equal(view.contour, xy)
        for name, edge in (('left', mask[:, 0]), ('right', mask[:, -1]), ('top', mask[0]),
                           ('bottom', mask[-1])):
            if edge.any():
                borders.add(name)
    assert borders == {'left', 'right', 'top', 'bottom'}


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
    # (brute force: the nearest image contour pixel, of equidistant ones the one whose
    # normal agrees best, then the first)
    dist = np.linalg.norm(view.contour[:, None, :] - cont.xy[None, :, :], axis=2)
    d = dist.min(axis=1)
    cos = view.normal @ cont.normal.T
    i = np.argmax(np.where(dist == d[:, None], cos, -np.inf), axis=1)
    keep = (d <= 10.0) & (np.sum(view.normal * cont.normal[i], axis=1) >= 0.3)
    assert np.array_equal(one.points, view.points[keep])
    assert np.array_equal(one.n, cont.n[i[keep]]) and np.array_equal(one.m, cont.m[i[keep]])


def test_contour_grid_finds_the_nearest_pixel_exactly():
    rng = np.random.default_rng(5)
    for _ in range(40):
        xy = rng.integers(0, rng.integers(1, 200), (int(rng.integers(1, 300)), 2))
        q = rng.uniform(-40.0, 240.0, (150, 2))
        q[::2] = np.round(q[::2])                       # integer queries: many ties
        cell = int(rng.integers(1, 16))
        d, i = ContourGrid(xy, cell).query(q)
        brute = np.linalg.norm(q[:, None, :] - xy[None, :, :], axis=2)
        assert np.allclose(d, brute.min(axis=1), rtol=0, atol=1e-9)
        # of equal distances the lowest index
        assert np.array_equal(i, np.argmin(brute, axis=1))
        dm, im = ContourGrid(xy, cell).query(q, max_distance=15.0)
        near = brute.min(axis=1) <= 15.0
        assert np.array_equal(im[near], i[near]) and np.all(im[~near] == -1)
        assert np.all(np.isinf(dm[~near]))


def test_equidistant_contour_pixels_go_to_the_one_facing_the_same_way():
    from clothmocap_tracker.correspondences import _grid_query
    xy = np.array([[10, 5], [10, 7], [30, 30]])          # (10, 6) is 1 px from both
    grid = ContourGrid(xy)
    cn = np.array([[0.0, -1.0], [0.0, 1.0], [1.0, 0.0]])
    q = np.array([[10.0, 6.0], [10.0, 6.0]])
    qn = np.array([[0.0, 1.0], [0.0, -1.0]])
    d, i = _grid_query(q, grid.xy, grid.meta, grid.start, grid.order, np.inf, qn, cn)
    assert np.allclose(d, 1.0) and list(i) == [1, 0]
    assert list(grid.query(q)[1]) == [0, 0]              # without normals: the lowest index


def test_contour_normals_are_the_opencv_gradient_of_the_blurred_mask():
    mask = np.zeros((60, 80), np.uint8)
    cv2.ellipse(mask, (35, 28), (20, 12), 25.0, 0.0, 360.0, 255, -1)
    mask[:, :6] = 255                                   # touching the image border
    _, xy = contour_pixels(mask)
    blur = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 1.5)
    g = -np.stack([cv2.Sobel(blur, cv2.CV_32F, 1, 0, ksize=3)[xy[:, 1], xy[:, 0]],
                   cv2.Sobel(blur, cv2.CV_32F, 0, 1, ksize=3)[xy[:, 1], xy[:, 0]]], axis=1)
    norm = np.linalg.norm(g, axis=1, keepdims=True)
    ref = np.where(norm > 1e-9, g / np.maximum(norm, 1e-9), 0.0)     # a corner: no normal
    assert np.abs(contour_normals(mask, xy) - ref).max() < 1e-4
    # outward: a step along the normal leaves a convex silhouette
    mask[:, :6] = 0
    _, xy = contour_pixels(mask)
    out = np.round(xy + 2.0 * contour_normals(mask, xy)).astype(int)
    assert np.all(mask[out[:, 1], out[:, 0]] == 0)


def test_camera_step_is_projection_then_correspondences(scene):
    rig, subject, V = scene
    for ci, cam in enumerate(rig.cameras):
        truth = project_model(cam, V + [0.02, -0.01, 0.0], subject.faces, subject.segment, 1.0,
                              with_contour=False).mask
        cont = image_contour(cam, truth, 0.5)
        view, pairs = camera_step(cam, V, subject.faces, subject.segment, 0.5, cont, ci,
                                  True, 12.0)
        ref_view = project_model(cam, V, subject.faces, subject.segment, scale=0.5)
        ref = camera_correspondences(ref_view, cont, ci, True, 12.0)
        assert np.array_equal(view.mask, ref_view.mask)
        assert np.array_equal(view.contour, ref_view.contour)
        assert np.array_equal(view.normal, ref_view.normal)
        assert len(pairs) > 20
        for name in ('points', 'segment', 'n', 'm', 'a', 'weight', 'camera', 'pixel_distance'):
            assert np.array_equal(getattr(pairs, name), getattr(ref, name)), name
