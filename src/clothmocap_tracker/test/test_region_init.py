"""Tests of the region-based standing-start initialization on synthetic camera images."""

import math

import numpy as np
import pytest

from clothmocap_core import kinematics as kin
from clothmocap_core.raster import rasterize
from clothmocap_tracker import region_init as ri
from clothmocap_tracker.synthetic_scene import make_rig, make_subject

# Colours of the synthetic subject: top, skin (thighs and shanks), shoes, garment.
TOP = (90, 110, 200)
SKIN = (205, 160, 130)
SHOE = (45, 40, 40)
GARMENT = (190, 30, 45)


@pytest.fixture(scope='module')
def scene():
    subject = make_subject('skirt')
    rig = make_rig(4)
    params = ri.RegionInitParams()
    model = ri.RegionModel(subject, params)
    return rig, subject, params, model


def _background(rng, h, w):
    """Return a cluttered background: floor/wall split, texture, coloured boxes, noise."""
    img = np.empty((h, w, 3))
    split = int(h * rng.uniform(0.35, 0.5))
    yy, xx = np.mgrid[0:h, 0:w]
    img[:split] = (200, 205, 200)
    img[split:] = (120, 120, 125)
    img += 25 * np.sin(xx[..., None] / 7.0 + yy[..., None] / 11.0)  # tiles / texture
    for _ in range(8):  # clutter, one box in the skirt's red
        x0, y0 = rng.integers(0, w - 60), rng.integers(0, h - 60)
        bw, bh = rng.integers(20, 60, size=2)
        img[y0:y0 + bh, x0:x0 + bw] = rng.integers(0, 256, size=3)
    x0, y0 = rng.integers(0, w - 40), rng.integers(0, split)
    img[y0:y0 + 30, x0:x0 + 30] = GARMENT
    return img


def render_images(rig, subject, model, M_root, seed=0, noise=8.0):
    """Render the model in a few flat-shaded colours over a cluttered background.

    Returns
    -------
    dict
        Camera name -> (h, w, 3) uint8 RGB.
    """
    rng = np.random.default_rng(seed)
    V = (model.vertices + model.centre) @ M_root[:3, :3].T + M_root[:3, 3]
    F = model.faces
    nb = len(subject.faces)
    seg = subject.segment[subject.faces[:, 0]]
    colour = np.empty((len(F), 3))
    colour[:nb] = SKIN
    colour[:nb][seg == kin.PELVIS] = TOP
    colour[:nb][np.isin(seg, (kin.LEFT_FOOT, kin.RIGHT_FOOT))] = SHOE
    colour[nb:] = GARMENT
    tri = V[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    shade = 0.65 + 0.35 * np.abs(n @ np.array([0.3, 0.2, 0.93]))
    out = {}
    for cam in rig.cameras:
        img = _background(rng, cam.height, cam.width)
        uv, depth = cam.project(V)
        _, _, ids = rasterize(uv, depth, F, cam.width, cam.height, zbuffer=True)
        hit = ids >= 0
        img[hit] = colour[ids[hit]] * shade[ids[hit], None]
        img += rng.normal(0.0, noise, img.shape)
        out[cam.name] = np.clip(img, 0, 255).astype(np.uint8)
    return out


def _errors(subject, M, M_gt):
    pel = np.asarray(subject.joints['pelvis'])[None]
    e = np.linalg.norm(kin.transform_points(M, pel)[0] - kin.transform_points(M_gt, pel)[0])
    dh = math.atan2(M[1, 0], M[0, 0]) - math.atan2(M_gt[1, 0], M_gt[0, 0])
    return e, abs(math.degrees((dh + math.pi) % (2 * math.pi) - math.pi))


@pytest.mark.parametrize('x, y, heading', [(0.35, -0.2, 0.7), (-0.3, 0.25, 0.7 + math.pi)])
def test_initializes_from_cluttered_images(scene, x, y, heading):
    rig, subject, params, model = scene
    M_gt = model.root(x, y, heading)
    images = render_images(rig, subject, model, M_gt, seed=int(10 * x + 100))
    res = ri.initialize_from_images(rig, subject, images, params, model=model)
    pos, head = _errors(subject, res.M_root, M_gt)
    assert pos < 0.05, (pos, res.info)
    assert head < 15.0, (head, res.info)
    assert res.heading_margin > 0
    assert res.M_root.shape == (4, 4) and np.allclose(res.theta, 0)
    assert res.n_candidates > 100 and res.time > 0
    # The soles stay on the floor.
    assert abs(subject.pose(res.M_root, res.theta)[:, 2].min()) < 1e-9


def test_several_frames_and_mono_camera(scene):
    rig, subject, params, model = scene
    M_gt = model.root(0.1, 0.3, -1.2)
    frames = [render_images(rig, subject, model, M_gt, seed=s, noise=20.0) for s in (1, 1, 1)]
    for f in frames:  # cam3 is a mono camera
        f['cam3'] = f['cam3'].mean(axis=2).astype(np.uint8)
    frames[1]['cam2'] = None  # a missing image in one frame
    for combine in ('median', 'sum'):
        p = ri.RegionInitParams(combine=combine)
        res = ri.initialize_from_images(rig, subject, frames, p, model=model)
        pos, head = _errors(subject, res.M_root, M_gt)
        assert pos < 0.05 and head < 15.0, (combine, pos, head)


def test_bad_images_are_named(scene):
    rig, subject, params, model = scene
    with pytest.raises(ValueError, match="images\\['cam1'\\].*size"):
        ri.initialize_from_images(rig, subject, {'cam1': np.zeros((10, 10, 3), np.uint8)},
                                  params, model=model)
    with pytest.raises(ValueError, match='no image'):
        ri.initialize_from_images(rig, subject, {'camX': np.zeros((10, 10), np.uint8)},
                                  params, model=model)
    with pytest.raises(ValueError, match='uint8'):
        ri.initialize_from_images(rig, subject, {'cam0': np.zeros((480, 640), np.float32)},
                                  params, model=model)


def test_model_silhouettes_and_decimation(scene):
    rig, subject, params, model = scene
    M = model.root(0.0, 0.0, 0.3)
    sil = ri.model_silhouettes(rig, subject, M, scale=0.25, model=model)
    assert set(sil) == set(rig.names)
    full = sil['cam0'] > 0
    assert full.shape == (120, 160) and full.sum() > 200
    # The decimated model used in the refinement covers nearly the same pixels.
    V, F = model.fine
    Vw = (V) @ M[:3, :3].T + (M[:3, 3] + M[:3, :3] @ model.centre)
    cam = rig.cameras[0]
    uv, depth = cam.project(Vw)
    dec = rasterize((uv + 0.5) * 0.25 - 0.5, depth, F, 160, 120) > 0
    iou = (full & dec).sum() / (full | dec).sum()
    assert iou > 0.9, iou
    # The pose parametrization round-trips.
    assert np.allclose(model.pose_of(M), (0.0, 0.0, 0.3))
