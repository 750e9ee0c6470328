"""Synthetic test scenes: a walking lower body (legs and skirt) over a cluttered static background.

Used by the tests and for development before real sequences exist. The scene has a textured
cluttered background with a floor, a person whose garment and skin colours also occur in the
clutter, a per-camera exposure with slight flicker and sensor noise. Pure numpy/OpenCV.
"""

import math

import cv2
import numpy as np


def cluttered_background(width, height, rng):
    """Render a static cluttered background with a textured floor.

    Parameters
    ----------
    width, height : int
    rng : numpy.random.Generator

    Returns
    -------
    image : (height, width, 3) uint8 RGB
    """
    img = np.zeros((height, width, 3), np.float32)
    img[:] = rng.uniform(60, 200, 3)
    horizon = int(0.55 * height)
    for _ in range(60):
        colour = rng.uniform(20, 235, 3)
        x, y = rng.integers(0, width), rng.integers(0, horizon)
        if rng.random() < 0.5:
            w, h = rng.integers(10, width // 4), rng.integers(10, horizon // 2)
            cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), colour.tolist(), -1)
        else:
            axes = (int(rng.integers(5, 60)), int(rng.integers(5, 60)))
            cv2.ellipse(img, (int(x), int(y)), axes, float(rng.uniform(0, 180)), 0, 360,
                        colour.tolist(), -1)
    # Floor: perspective boards with grain.
    floor = np.zeros((height - horizon, width, 3), np.float32)
    base = rng.uniform(90, 170, 3)
    yy, xx = np.mgrid[0:height - horizon, 0:width].astype(np.float32)
    boards = np.floor((xx - width / 2) / (20 + yy) * 6.0)
    floor[:] = base
    floor += (np.sin(boards * 2.3)[..., None] * 18.0)
    floor += rng.normal(0, 6, floor.shape).astype(np.float32)
    img[horizon:] = cv2.GaussianBlur(floor, (3, 3), 0)
    # Fine texture everywhere.
    tex = cv2.GaussianBlur(rng.normal(0, 14, (height, width, 3)).astype(np.float32), (0, 0), 1.5)
    img += tex
    return np.clip(img, 0, 255).astype(np.uint8)


def _limb(img, mask, p0, p1, w0, w1, colour, shade):
    d = np.subtract(p1, p0).astype(float)
    n = np.array([-d[1], d[0]]) / max(np.hypot(*d), 1e-9)
    quad = np.array([p0 + n * w0 / 2, p1 + n * w1 / 2, p1 - n * w1 / 2, p0 - n * w0 / 2])
    quad = np.rint(quad * 16).astype(np.int32)
    cv2.fillConvexPoly(mask, quad, 1, cv2.LINE_8, 4)
    cv2.fillConvexPoly(img, quad, (np.asarray(colour) * shade).tolist(), cv2.LINE_8, 4)


def render_person(background, t, rng=None, x_range=(0.2, 0.8), skirt=True, scale=1.0,
                  colours=None, model_error=0.0):
    """Render the lower body at phase ``t`` in [0, 1] walking across the image.

    Parameters
    ----------
    background : (h, w, 3) uint8
    t : float
        Phase of the walk (hip moves across ``x_range`` of the image width).
    rng : numpy.random.Generator or None
        If given, the garment texture gets random stripes.
    skirt : bool
        Skirt (True) or shorts.
    colours : dict or None
        ``{'skin': rgb, 'garment': rgb}``.
    model_error : float
        Pixels of systematic deviation (wider garment, offset) to emulate a model silhouette.

    Returns
    -------
    image : (h, w, 3) float32 RGB (before exposure and noise)
    mask : (h, w) uint8 {0, 1}
    """
    h, w = background.shape[:2]
    colours = colours or {'skin': (205, 160, 130), 'garment': (170, 40, 50)}
    img = background.astype(np.float32).copy()
    mask = np.zeros((h, w), np.uint8)
    hip_x = w * (x_range[0] + (x_range[1] - x_range[0]) * t) + model_error
    hip_y = 0.30 * h + model_error * 0.5
    leg = 0.58 * h * scale
    swing = 0.35 * math.sin(2 * math.pi * 2 * t)
    for side, phase in ((-1, 0.0), (1, math.pi)):
        a = swing * math.cos(phase)
        hip = np.array([hip_x + side * 14 * scale, hip_y])
        knee = hip + 0.5 * leg * np.array([math.sin(a), math.cos(a)])
        bend = max(0.0, -a) * 0.8
        ankle = knee + 0.5 * leg * np.array([math.sin(a - bend), math.cos(a - bend)])
        foot = ankle + np.array([16 * scale, 2])
        shade = 0.8 + 0.2 * (side > 0)
        _limb(img, mask, hip, knee, 30 * scale, 22 * scale, colours['skin'], shade)
        _limb(img, mask, knee, ankle, 22 * scale, 14 * scale, colours['skin'], shade)
        _limb(img, mask, ankle, foot, 12 * scale, 10 * scale, (60, 50, 45), 1.0)
    garment_len = (0.22 if skirt else 0.12) * h * scale
    top = 46 * scale + model_error
    bottom = (110 if skirt else 66) * scale + 2 * model_error
    poly = np.array([[hip_x - top / 2, hip_y - 25 * scale],
                     [hip_x + top / 2, hip_y - 25 * scale],
                     [hip_x + bottom / 2 + 8 * swing * scale, hip_y + garment_len],
                     [hip_x - bottom / 2 + 8 * swing * scale, hip_y + garment_len]])
    poly = np.rint(poly * 16).astype(np.int32)
    gmask = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(gmask, poly, 1, cv2.LINE_8, 4)
    garment = np.empty_like(img)
    garment[:] = colours['garment']
    if rng is not None:
        yy = np.arange(h, dtype=np.float32)[:, None]
        garment *= (0.85 + 0.15 * np.sin(yy / 5.0))[..., None]
    img[gmask > 0] = garment[gmask > 0]
    mask |= gmask
    return img, mask


def camera_frame(scene, rng, gain=1.0, noise=3.0):
    """Apply exposure gain, slight blur and sensor noise; return (h, w, 3) uint8 RGB."""
    img = cv2.GaussianBlur(scene, (0, 0), 0.7) * gain
    img += rng.normal(0, noise, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def sequence(n_frames=60, width=640, height=480, seed=0, skirt=True, gain=1.0, standing=10):
    """Generate a synthetic sequence of one camera.

    Parameters
    ----------
    n_frames : int
    width, height : int
    seed : int
    skirt : bool
    gain : float
        Camera exposure.
    standing : int
        Number of initial frames with the subject standing still.

    Returns
    -------
    frames : list of (h, w, 3) uint8 RGB
    masks : list of (h, w) uint8 {0, 255}, ground truth
    priors : list of (h, w) uint8 {0, 255}, an imperfect model silhouette
    """
    rng = np.random.default_rng(seed)
    bg = cluttered_background(width, height, rng)
    frames, masks, priors = [], [], []
    for i in range(n_frames):
        t = 0.0 if i < standing else (i - standing) / max(n_frames - standing - 1, 1)
        scene, mask = render_person(bg, t, rng, skirt=skirt)
        _, prior = render_person(bg, t, None, skirt=skirt, model_error=1.5)
        flicker = gain * (1.0 + 0.02 * math.sin(i * 1.7))
        frames.append(camera_frame(scene, rng, flicker))
        masks.append(mask * np.uint8(255))
        priors.append(prior * np.uint8(255))
    return frames, masks, priors


def iou(a, b):
    """Return the intersection over union of two masks (1.0 if both are empty)."""
    a = np.asarray(a) > 0
    b = np.asarray(b) > 0
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union
