"""Tests of the level-set core on small synthetic images (no ROS)."""

import math
import os
import sys
import threading
import time

import numpy as np
import pytest

from clothmocap_segmentation import levelset as ls
from clothmocap_segmentation import synthetic as syn


def _textured(h, w, mean, std, rng):
    return np.clip(rng.normal(mean, std, (h, w, 3)), 0, 255).astype(np.uint8)


def _disc(h, w, cy, cx, r):
    yy, xx = np.mgrid[:h, :w]
    return (yy - cy) ** 2 + (xx - cx) ** 2 < r ** 2


# -- pure building blocks -------------------------------------------------------------------

def test_signed_distance_sign_and_values():
    mask = np.zeros((40, 50), bool)
    mask[10:30, 15:35] = True
    phi = ls.signed_distance(mask)
    assert phi.dtype == np.float32 and phi.shape == mask.shape
    assert (phi[mask] > 0).all() and (phi[~mask] < 0).all()
    assert phi[20, 15] == pytest.approx(0.5)        # boundary pixel inside
    assert phi[20, 14] == pytest.approx(-0.5)       # boundary pixel outside
    assert phi[20, 5] == pytest.approx(-9.5, abs=0.1)
    assert phi[20, 25] == pytest.approx(9.5, abs=0.1)


@pytest.mark.parametrize('value, expected', [(0, -90.0), (1, 90.0)])
def test_signed_distance_without_boundary(value, expected):
    phi = ls.signed_distance(np.full((40, 50), value, np.uint8))
    assert np.all(phi == expected)


def test_heaviside_and_derivative():
    s = np.linspace(-6, 6, 1201, dtype=np.float32)
    h = ls.heaviside(s, 1.0)
    assert h[0] < 1e-6 and h[-1] > 1 - 1e-6 and h[600] == pytest.approx(0.5)
    assert np.all(np.diff(h) >= 0)
    numeric = np.gradient(h, s)
    assert np.allclose(numeric, ls.heaviside_derivative(s, 1.0), atol=1e-3)


@pytest.mark.parametrize('bins', [8, 16, 24])
def test_smoothing_matrix_is_scipys_gaussian_filter(bins):
    # Built without scipy (not imported by the segmentation processes), the same bits.
    from scipy.ndimage import gaussian_filter1d
    for sigma in (0.3, 0.75, 1.0, 1.5, 2.5):
        ref = gaussian_filter1d(np.eye(bins), sigma, axis=0, mode='constant', truncate=3.0)
        np.testing.assert_array_equal(ls._smoothing_matrix(bins, sigma), ref)


def test_region_histogram_is_a_density():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    idx = ls.colour_index(img, 8)
    assert idx.min() >= 0 and idx.max() < 8 ** 3
    dens = ls.region_histogram(idx, np.ones(idx.shape, np.float32), 8, 1.0)
    assert dens.shape == (512,)
    assert dens.sum() * (256 / 8) ** 3 == pytest.approx(1.0, rel=1e-5)
    assert not ls.region_histogram(idx, np.zeros(idx.shape, np.float32), 8, 1.0).any()


@pytest.mark.parametrize('bins, sigma', [(16, 1.0), (8, 0.6), (12, 2.5)])
def test_smoothed_density_is_the_gaussian_filter_of_the_histogram(bins, sigma):
    # K_sigma as three matrix products: scipy's 3-D Gaussian filter (zero padding, 3 sigma).
    from scipy.ndimage import gaussian_filter
    rng = np.random.default_rng(4)
    hist = rng.random(bins ** 3) * (rng.random(bins ** 3) < 0.3) * 50.0
    ref = gaussian_filter(hist.reshape(bins, bins, bins), sigma, mode='constant',
                          truncate=3.0).ravel()
    ref = ref / (ref.sum() * (256.0 / bins) ** 3)
    np.testing.assert_allclose(ls.smoothed_density(hist, bins, sigma), ref, rtol=1e-6,
                               atol=1e-12 * ref.max())


@pytest.mark.parametrize('epsilon', [1.0, 0.7])
def test_membership_counts_are_the_bincount_of_h_and_one_minus_h(epsilon):
    # The compiled one-pass E step must give exactly the numbers of heaviside + np.bincount,
    # so that the densities (and every mask after them) do not change.
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, (50, 70, 3), dtype=np.uint8)
    idx = ls.colour_index(img, 16)
    phi = (rng.normal(size=(50, 70)) * 5).astype(np.float32)   # inside and beyond 6 epsilon
    phi[0, :5] = [0.0, 6 * epsilon, -6 * epsilon, 50.0, -50.0]
    fg, bg = ls.membership_counts(phi, idx, 16, epsilon)
    h = ls.heaviside(phi, epsilon)
    ref_fg = np.bincount(idx.ravel(), weights=h.ravel().astype(np.float64), minlength=4096)
    ref_bg = np.bincount(idx.ravel(), weights=(1.0 - h).ravel().astype(np.float64),
                         minlength=4096)
    assert np.array_equal(fg, ref_fg) and np.array_equal(bg, ref_bg)
    np.testing.assert_array_equal(ls.smoothed_density(fg, 16, 1.0),
                                  ls.region_histogram(idx, h, 16, 1.0))
    # a window (non-contiguous view) of the same arrays
    fg_w, _ = ls.membership_counts(phi[5:40, 3:60], idx[5:40, 3:60], 16, epsilon)
    ref_w = np.bincount(idx[5:40, 3:60].ravel(),
                        weights=h[5:40, 3:60].ravel().astype(np.float64), minlength=4096)
    assert np.array_equal(fg_w, ref_w)


def test_curvature_of_a_circle():
    yy, xx = np.mgrid[:101, :101]
    phi = (20.0 - np.hypot(yy - 50, xx - 50)).astype(np.float32)
    kappa = ls.curvature(phi)
    ring = np.abs(phi) < 1.0
    # The region is inside (Phi > 0), so div(grad Phi / |grad Phi|) = -1 / r on the contour.
    assert np.median(kappa[ring]) == pytest.approx(-1 / 20, abs=0.01)


def test_evolve_step_with_prior_only_converges_to_the_prior():
    params = ls.LevelSetParams(nu=0.0, prior_lambda=0.2, band=10.0)
    phi0 = np.clip(ls.signed_distance(_disc(60, 60, 30, 30, 12)), -10, 10)
    phi = np.clip(ls.signed_distance(_disc(60, 60, 30, 34, 12)), -10, 10)
    zero = np.zeros_like(phi)
    for _ in range(100):
        phi = ls.evolve_step(phi, zero, phi0, params)
    assert syn.iou(phi > 0, phi0 > 0) > 0.98


def test_reinitialize_keeps_subpixel_zero_level():
    x = np.arange(40, dtype=np.float32)
    phi = np.tile(10.3 - x, (20, 1)) * 2.0        # slope 2, zero at x = 10.3
    out = ls.reinitialize(phi, 8.0)
    assert out[5, 10] == pytest.approx(0.3, abs=0.02)
    assert out[5, 11] == pytest.approx(-0.7, abs=0.02)


# -- the segmenter ---------------------------------------------------------------------------

def _disc_image(h, w, cx, rng):
    """A bright textured disc of radius 30 at (60, cx) on a dark textured background."""
    img = _textured(h, w, 80, 20, rng)
    disc = _disc(h, w, 60, cx, 30)
    img[disc] = _textured(h, w, 190, 20, rng)[disc]
    return img, disc


def _disc_segmenter(h, w):
    return ls.Segmenter(w, h, ls.LevelSetParams(scale=1.0, init_rect=(0.1, 0.1, 0.9, 0.9)))


def test_disc_on_textured_background_is_found():
    rng = np.random.default_rng(0)
    h, w = 120, 160
    img, disc = _disc_image(h, w, 70, rng)
    seg = _disc_segmenter(h, w)
    mask = seg.segment(img)
    assert mask.dtype == np.uint8 and mask.shape == (h, w)
    assert set(np.unique(mask)) <= {0, 255}
    assert syn.iou(mask, disc) > 0.95


def test_prior_pulls_the_contour_where_colours_are_ambiguous():
    rng = np.random.default_rng(3)
    h, w = 120, 160
    img = _textured(h, w, 90, 12, rng)
    disc = _disc(h, w, 60, 80, 32)
    left = disc & (np.mgrid[:h, :w][1] < 80)
    img[left] = _textured(h, w, 200, 12, rng)[left]  # the right half looks like background
    params = ls.LevelSetParams(scale=1.0, init_rect=(0.2, 0.1, 0.8, 0.9), prior_lambda=0.1)
    without = ls.Segmenter(w, h, params).segment(img)
    prior = disc.astype(np.uint8) * 255
    with_prior = ls.Segmenter(w, h, params).segment(img, prior)
    iou_without, iou_with = syn.iou(without, disc), syn.iou(with_prior, disc)
    assert iou_without < 0.7
    assert iou_with > 0.9 and iou_with > iou_without + 0.2


@pytest.mark.parametrize('value', [0, 128, 255])
def test_constant_image_gives_empty_or_full_mask(value):
    seg = ls.Segmenter(64, 48)
    for _ in range(3):
        mask = seg.segment(np.full((48, 64, 3), value, np.uint8))
        frac = np.count_nonzero(mask) / mask.size
        assert mask.shape == (48, 64) and (frac < 0.01 or frac > 0.99 or
                                           set(np.unique(mask)) <= {0, 255})


def test_constant_image_with_background_model_is_empty():
    seg = ls.Segmenter(64, 48)
    frame = np.full((48, 64, 3), 100, np.uint8)
    seg.learn_background([frame] * 3)
    assert not seg.segment(frame).any()


@pytest.mark.parametrize('image, message', [
    (np.zeros((48, 63, 3), np.uint8), 'size'),
    (np.zeros((48, 64, 4), np.uint8), 'shape'),
    (np.full((48, 64, 3), np.nan, np.float32), 'non-finite'),
    (np.full((48, 64, 3), 300.0, np.float32), '[0, 255]'),
    (np.zeros((48, 64, 3), np.complex64), 'dtype'),
])
def test_bad_input_is_rejected(image, message):
    seg = ls.Segmenter(64, 48)
    with pytest.raises(ValueError, match='image') as err:
        seg.segment(image)
    assert message in str(err.value)


def test_bad_prior_is_rejected():
    seg = ls.Segmenter(64, 48)
    with pytest.raises(ValueError, match='prior_mask'):
        seg.segment(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 60), np.uint8))


def test_mono_image_is_accepted():
    seg = ls.Segmenter(64, 48)
    assert seg.segment(np.zeros((48, 64), np.uint8)).shape == (48, 64)


@pytest.mark.parametrize('field, value', [('nu', -1.0), ('bins', 1), ('iterations', 2.5),
                                          ('scale', math.nan), ('init_rect', (0.5, 0, 0.4, 1))])
def test_params_are_validated(field, value):
    with pytest.raises(ValueError, match=field):
        ls.LevelSetParams(**{field: value})


def test_synthetic_walk_with_background_plate_and_a_black_frame():
    frames, masks, priors = syn.sequence(n_frames=60, standing=4, seed=2)
    seg = ls.Segmenter(640, 480)
    seg.learn_background(frames[::2])
    ious = []
    for i, frame in enumerate(frames):
        if i == 12:   # a faulted (black) frame must not corrupt the warm-start state
            seg.segment(np.zeros_like(frame))
            assert seg.last_faulted
            # ... nor echo the shape prior back as if it were a silhouette.
            assert not seg.segment(np.zeros_like(frame), priors[i]).any()
        ious.append(syn.iou(seg.segment(frame), masks[i]))
    assert min(ious) > 0.9 and np.mean(ious) > 0.94


def test_synthetic_walk_with_prior_and_online_background():
    frames, masks, priors = syn.sequence(n_frames=12, standing=4, seed=4)
    seg = ls.Segmenter(640, 480)
    ious = [syn.iou(seg.segment(f, p), m) for f, m, p in zip(frames, masks, priors)]
    assert min(ious) > 0.9
    seg.reset()
    assert seg.phi is None and seg.background.any_known


def test_deferred_state_update_gives_the_same_masks():
    """The update after a frame runs on a worker thread; the next frame waits for it."""
    frames, masks, priors = syn.sequence(n_frames=14, standing=4, seed=5)
    frames[9] = np.zeros_like(frames[9])          # a faulted frame: no update from it
    now = ls.Segmenter(640, 480, ls.LevelSetParams(deferred_update=False))
    later = ls.Segmenter(640, 480)
    assert later.params.deferred_update
    observe = later.background.observe

    def slow_observe(*args):      # a slow update would be overtaken by an unsynchronised call
        time.sleep(0.05)
        observe(*args)

    later.background.observe = slow_observe
    for i, (f, p) in enumerate(zip(frames, priors)):
        prior = p if i % 3 else None
        a, b = now.segment(f, prior), later.segment(f, prior)
        assert np.array_equal(a, b), f'frame {i}'
        assert now.last_faulted == later.last_faulted == (i == 9)
    later.wait()
    assert np.array_equal(now.phi, later.phi)
    assert np.array_equal(now.background.mode_count, later.background.mode_count)
    assert np.array_equal(now.background.mean, later.background.mean)
    assert later.background.known.any() and later.frames == now.frames == len(frames)


def test_held_updates_give_the_same_masks_and_start_only_when_released():
    """``hold_updates``: the update waits for release_update() (or the next call runs it)."""
    frames, _, priors = syn.sequence(n_frames=10, standing=3, seed=7)
    now = ls.Segmenter(640, 480, ls.LevelSetParams(deferred_update=False))
    held = ls.Segmenter(640, 480)
    held.hold_updates = True
    for i, (f, p) in enumerate(zip(frames, priors)):
        a, b = now.segment(f, p), held.segment(f, p)
        assert np.array_equal(a, b), f'frame {i}'
        assert held._pending is None and held._held is not None     # not started
        if i % 2:       # released: runs on the worker thread; else the next call runs it
            assert held.release_update() and held._pending is not None
            assert not held.release_update()
    held.wait()
    assert held._held is None and held._pending is None
    assert np.array_equal(now.phi, held.phi)
    assert np.array_equal(now.background.mean, held.background.mean)
    assert held.frames == now.frames == len(frames)


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='per-thread nice is Linux')
def test_deferred_update_thread_runs_at_the_given_niceness():
    """Only the update's worker thread is niced (the segmentation itself keeps its priority)."""
    def nice():
        return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    base = nice()
    frames, _, priors = syn.sequence(n_frames=3, standing=2, seed=2)
    for niceness in (0, 7):
        seg = ls.Segmenter(640, 480, ls.LevelSetParams(update_niceness=niceness))
        seg.segment(frames[0], priors[0])
        seg.wait()
        assert seg._executor.submit(nice).result() == min(base + niceness, 19)
        seg.params = ls.LevelSetParams(update_niceness=3)    # a new value: a new thread
        seg.segment(frames[1], priors[1])
        assert seg._executor.submit(nice).result() == min(base + 3, 19)
    assert nice() == base
    with pytest.raises(ValueError, match='update_niceness'):
        ls.LevelSetParams(update_niceness=20)


# -- the online background model ------------------------------------------------------------

def _covered_sequence(n_frames, cover, seed):
    """Return frames of a static textured background that a moving, textured person covers.

    The person covers the left half of the image in a fraction ``cover`` of the frames, with
    new random colours each frame (a moving person never shows one pixel the same colour).
    """
    rng = np.random.default_rng(seed)
    h, w = 24, 32
    background = _textured(h, w, 100, 30, rng)
    covered = np.zeros((n_frames, h, w), bool)
    covered[rng.permutation(n_frames)[:int(round(cover * n_frames))], :, :w // 2] = True
    frames = []
    for k in range(n_frames):
        frame = background.copy()
        person = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        frame[covered[k]] = person[covered[k]]
        frames.append(frame)
    return background, covered, frames


def test_online_background_learns_a_background_covered_70_percent_of_the_time():
    background, covered, frames = _covered_sequence(60, 0.7, seed=5)
    model = ls.BackgroundModel(32, 24, n_stable=12)
    nothing = np.zeros((24, 32), bool)
    for frame in frames:
        model.observe(frame.astype(np.float32), nothing)
    left = np.zeros((24, 32), bool)
    left[:, :16] = True
    assert model.known.all()
    err = np.abs(model.mean - background.astype(np.float32)).max(axis=2)
    assert np.percentile(err[left], 95) < 6.0
    # The temporal median (a background plate) fails where the person covers > 50 %.
    median = np.median(np.stack(frames).astype(np.float32), axis=0)
    median_err = np.abs(median - background).max(axis=2)
    assert np.mean(median_err[left]) > 12.0 > 4 * np.mean(err[left])


def test_online_background_from_outside_evidence_and_never_inside_the_prior():
    rng = np.random.default_rng(6)
    frame = _textured(24, 32, 120, 25, rng).astype(np.float32)
    model = ls.BackgroundModel(32, 24, n_stable=5, n_outside=2)
    outside = np.zeros((24, 32), bool)
    outside[:, 20:] = True
    inside = np.zeros((24, 32), bool)
    inside[:, :8] = True
    model.observe(frame, outside, inside=inside)
    assert not model.known.any()
    model.observe(frame, outside, inside=inside)
    assert model.known[:, 20:].all() and not model.known[:, :20].any()
    for _ in range(10):   # stable for long: background, except where the prior holds the person
        model.observe(frame, np.zeros_like(outside), inside=inside)
    assert model.known[:, 8:].all() and not model.known[:, :8].any()
    assert np.allclose(model.mean[:, 8:], frame[:, 8:], atol=1e-3)


@pytest.mark.parametrize('n_modes', [1, 2, 3, 5])
def test_modes_kernel_compiled_per_mode_count_follows_its_python_form(n_modes, monkeypatch):
    # The kernel is specialised for the mode count (the length of a tuple argument): every
    # count must still do what the interpreted loop does.
    rng = np.random.default_rng(n_modes)
    colours = rng.uniform(20, 230, (4, 3))
    frames = [colours[rng.integers(0, 4, (10, 12))] + rng.normal(0, 2, (10, 12, 3))
              for _ in range(25)]
    outs = [rng.random((10, 12)) < 0.5 for _ in frames]
    ins = [rng.random((10, 12)) < 0.2 for _ in frames]
    models = []
    for compiled in (True, False):
        if not compiled:    # the interpreted loop, with the count from the arrays' shape
            monkeypatch.setattr(ls, '_observe_modes', lambda *a: ls._observe_modes_py(
                *a[:-1], (0,) * a[6].shape[2]))
        model = ls.BackgroundModel(12, 10, n_modes=n_modes, n_stable=6, memory=20.0)
        for frame, out, inside in zip(frames, outs, ins):
            model.observe(frame.astype(np.float32), out, gain=1.1, inside=inside)
        models.append(model)
    a, b = models
    assert a.known.any() and np.array_equal(a.known, b.known)
    for name in ('mean', 'var', 'mode_colour', 'mode_var', 'mode_count', 'mode_evidence'):
        assert np.allclose(getattr(a, name), getattr(b, name), rtol=1e-4, atol=1e-3), name


def test_shadow_is_background_but_a_new_colour_is_not():
    rng = np.random.default_rng(7)
    plate = _textured(24, 32, 150, 20, rng)
    model = ls.BackgroundModel(32, 24, shadow_min=0.5)
    model.learn(np.stack([plate] * 3))
    shadow = plate.astype(np.float32) * 0.7                     # same chromaticity, darker
    person = shadow.copy()
    person[..., 0] = np.clip(person[..., 0] + 60, 0, 255)       # a different colour
    assert np.median(model.mahalanobis2(shadow, 1.0)) < 1.0
    assert np.median(model.mahalanobis2(person, 1.0)) > 25.0
    strict = ls.BackgroundModel(32, 24)                          # shadow_min = 1: no tolerance
    strict.learn(np.stack([plate] * 3))
    assert np.median(strict.mahalanobis2(shadow, 1.0)) > 25.0


def test_shadow_explained_only_where_allowed():
    rng = np.random.default_rng(8)
    plate = _textured(24, 32, 150, 20, rng)
    model = ls.BackgroundModel(32, 24, shadow_min=0.5)
    model.learn(np.stack([plate] * 3))
    dark = plate.astype(np.float32) * 0.7
    allowed = np.zeros((24, 32), bool)
    allowed[:, :16] = True
    d2 = model.mahalanobis2(dark, 1.0, shadow=allowed)
    assert np.median(d2[:, :16]) < 1.0 and np.median(d2[:, 16:]) > 25.0


def test_contact_shadow_is_background_but_dark_legwear_in_the_prior_is_not():
    """Grey floor, a leg in dark grey tights (the floor's chromaticity) and its shadow."""
    rng = np.random.default_rng(9)
    h, w = 96, 128
    floor = _textured(h, w, 160, 10, rng)
    yy, xx = np.mgrid[:h, :w]
    leg = (abs(xx - 50) < 9) & (yy > 15) & (yy < 80)
    shadow = (abs(xx - 68) < 9) & (yy > 60) & (yy < 80)      # cast beside the foot
    img = floor.astype(np.float32)
    img[leg] *= 0.6
    img[shadow] *= 0.6
    img = img.astype(np.uint8)
    prior = leg.astype(np.uint8) * 255
    params = ls.LevelSetParams(scale=1.0, prior_lambda=0.09, background_online=False,
                               shadow_min=0.5)
    masks = {}
    for label, kw in (('outside prior', {}), ('everywhere', {'shadow_outside_prior': False}),
                      ('off', {'shadow_min': 1.0})):
        seg = ls.Segmenter(w, h, ls.LevelSetParams(**{**params.__dict__, **kw}))
        seg.learn_background([floor] * 3)
        for _ in range(3):
            masks[label] = seg.segment(img, prior) > 0
    m = masks['outside prior']
    assert syn.iou(m, leg) > 0.9, syn.iou(m, leg)
    far = shadow & (xx > 59 + 4)                # beyond background_margin of the prior
    assert m[far].mean() < 0.05
    assert masks['off'][far].mean() > 0.2    # without the shadow model: partly foreground
    assert syn.iou(masks['everywhere'], leg) < 0.7    # tights explained as the floor's shadow


def test_compiled_reinitialization_equals_the_numpy_form_bit_for_bit(monkeypatch):
    rng = np.random.default_rng(11)
    cases = []
    for _ in range(30):
        h, w = (int(v) for v in rng.integers(3, 90, 2))
        phi = (rng.normal(0.0, 3.0, (h, w)).cumsum(axis=0).cumsum(axis=1)
               * rng.uniform(0.05, 1.0)).astype(np.float32)
        cases.append(phi)
    fused = [(ls.signed_distance(p > 0), ls.reinitialize(p, 6.0)) for p in cases]
    monkeypatch.setattr(ls, '_sdf_combine', None)
    monkeypatch.setattr(ls, '_reinit_fused', None)
    for p, (sdf, re) in zip(cases, fused):
        assert np.array_equal(ls.signed_distance(p > 0).view(np.uint32), sdf.view(np.uint32))
        assert np.array_equal(ls.reinitialize(p, 6.0).view(np.uint32), re.view(np.uint32))


def test_compiled_data_term_equals_the_numpy_form_bit_for_bit(monkeypatch):
    rng = np.random.default_rng(12)
    seg = ls.Segmenter(40, 30, ls.LevelSetParams())
    bins = seg.params.bins
    index = rng.integers(0, bins ** 3, (30, 40)).astype(np.int32)
    h1 = rng.random(bins ** 3).astype(np.float32) * 1e-5
    h2 = rng.random(bins ** 3).astype(np.float32) * 1e-5
    known = rng.random((30, 40)) < 0.7
    bg = (rng.random((30, 40)).astype(np.float32) * 1e-4, np.float32(0.9) * known)
    fused = [seg._data_term(index, b, h1, h2) for b in (None, bg)]
    monkeypatch.setattr(ls, '_p2_fused', None)
    for b, f in zip((None, bg), fused):
        ref = seg._data_term(index, b, h1, h2)
        assert ref.dtype == f.dtype == np.float32
        assert np.array_equal(ref.view(np.uint32), f.view(np.uint32))


def test_data_term_of_a_whole_frame_marks_the_person_without_a_prior():
    rng = np.random.default_rng(0)
    h, w = 120, 160
    img, _ = _disc_image(h, w, 70, rng)
    seg = _disc_segmenter(h, w)
    assert seg.data_term(img) is None           # nothing learnt yet
    seg.segment(img)
    # The disc moved: the data term follows the colours, not the last contour.
    moved, disc2 = _disc_image(h, w, 100, rng)
    for step in (1, 2, 4):
        llr = seg.data_term(moved, step)
        assert llr.shape == (-(-h // step), -(-w // step)) and llr.dtype == np.float32
        inside = disc2[::step, ::step]
        assert (llr[inside] > 0).mean() > 0.95 and (llr[~inside] < 0).mean() > 0.95
        assert np.abs(llr).max() <= seg.params.llr_clip
    with pytest.raises(ValueError):
        seg.data_term(np.zeros((h, w + 1, 3), np.uint8))


def test_exposure_gain_on_a_subsampled_grid_equals_the_full_one():
    frames, masks, _ = syn.sequence(n_frames=8, standing=4, seed=2)
    seg = ls.Segmenter(640, 480)
    seg.learn_background(frames)
    bg = seg.background
    image = (frames[3].astype(np.float32) * 1.3).clip(0, 255)
    outside = masks[3] == 0
    g1 = bg.gain(image, outside)
    assert abs(g1 - 1.3) < 0.1
    for step in (2, 4):
        assert bg.gain(image[::step, ::step], outside[::step, ::step], step) == g1
    # A coarser stride samples fewer pixels: nearly the same estimate.
    assert abs(bg.gain(image[::4, ::4], outside[::4, ::4], 4, stride=8) - g1) < 0.02
    with pytest.raises(ValueError):
        bg.gain(image[::3, ::3], outside[::3, ::3], 3)


def test_unknown_llr_scale_weakens_the_data_term_only_where_the_background_is_unknown():
    h, w = 60, 80
    rng = np.random.default_rng(3)
    index = rng.integers(0, 16 ** 3, (h, w)).astype(np.int32)
    hist_fg = rng.random(16 ** 3).astype(np.float32) / 16 ** 3 * 4
    hist_bg = rng.random(16 ** 3).astype(np.float32) / 16 ** 3 * 4
    known = np.zeros((h, w), bool)
    known[:, w // 2:] = True
    bg_dens = (rng.random((h, w)).astype(np.float32) * 1e-5,
               np.float32(0.9) * known.astype(np.float32))
    off = ls.Segmenter(w, h, ls.LevelSetParams(unknown_llr_scale=1.0))
    on = ls.Segmenter(w, h, ls.LevelSetParams(unknown_llr_scale=0.4))
    for dens in (bg_dens, None):
        a = off._data_term(index, dens, hist_fg, hist_bg)
        b = on._data_term(index, dens, hist_fg, hist_bg)
        weak = ~known if dens is not None else np.ones((h, w), bool)
        np.testing.assert_allclose(b[weak], np.float32(0.4) * a[weak], rtol=1e-6)
        np.testing.assert_array_equal(b[~weak], a[~weak])
