"""Level-set silhouette extraction with a shape prior (paper section 2.1 and section 4).

A level-set function ``Phi`` splits the image domain ``Omega`` into the person ``Omega_1``
(``Phi > 0``) and the background ``Omega_2`` (``Phi < 0``). The contour is the zero level.
This module minimises the coupled energy of the paper::

    E(Phi, p1, p2) = - int_Omega [ H(Phi) log p1 + (1 - H(Phi)) log p2 - nu |grad H(Phi)| ] dx
                     + lambda int_Omega (Phi - Phi0)^2 dx

with ``H`` a regularised Heaviside (the error function), ``p1``/``p2`` the colour densities of
the two regions, ``nu`` the boundary smoothness weight and ``Phi0`` the signed distance function
of the model silhouette the tracker projects at its current estimate. Gradient descent on
``Phi`` gives the evolution equation implemented by :func:`evolve_step`::

    dPhi/dt = H'(Phi) [ log p1 - log p2 + nu div(grad Phi / |grad Phi|) ] + 2 lambda (Phi0 - Phi)

``p1`` and ``p2`` are re-estimated from the current partition in expectation-maximisation
fashion as Gaussian-smoothed colour histograms (:func:`region_histogram`). Because the cameras
are static, the background density ``p2`` is enriched with a per-pixel Gaussian background model
learnt from the sequence itself (:class:`BackgroundModel`)::

    p2(x) = w(x) N(I(x); g mu(x), sigma(x)^2) + (1 - w(x)) h2(I(x))

where ``h2`` is the smoothed histogram of the background in a band around the contour (a local
region density), ``g`` a per-frame exposure gain and ``w(x)`` the background weight where the
model is known (0 elsewhere). ``Phi`` is kept a signed distance function by periodic
re-initialisation and only a narrow band around the contour (and the prior's contour) is evolved.

The module is pure numpy/OpenCV (numba-compiled loops) and has no ROS dependency.
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, fields
import functools
import math
import os
import sys
import threading
import time

import cv2
import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - numba is a pinned dependency; numpy path still works
    numba = None

#: Density of the uniform distribution over the RGB cube [0, 256)^3, per unit colour volume.
UNIFORM_DENSITY = 1.0 / 256.0 ** 3


@dataclass
class LevelSetParams:
    """Parameters of the level-set segmentation; distances are in working-resolution pixels.

    Attributes
    ----------
    scale : float
        Working resolution relative to the input image (0.5 = half resolution).
    iterations : int
        Evolution steps per warm-started frame.
    first_iterations : int
        Evolution steps after a cold start (first frame, lost track).
    nu : float
        Boundary smoothness weight ``nu`` of the term ``nu |grad H(Phi)|``.
    prior_lambda : float
        Shape prior weight ``lambda`` of the term ``lambda (Phi - Phi0)^2``. Where the data term
        is saturated the contour can leave the prior's by ``H'(0) llr_clip / (2 lambda)``.
        The default suits a prior *predicted* from the previous frame (the node graph's first
        round): at 0.2 the contour cannot follow a moving leg and the track drifts, above
        ~0.1 likewise; the tracker's in-frame refinement uses 0.2 against the model at the
        current estimate (``bench/fig5_rounds.py``).
    prior_reach : float
        ``Phi0`` is clipped to ``+- prior_reach * band``: the pull of the prior is bounded, and
        pixels farther than that outside the prior update the background model.
    bins : int
        Histogram bins per colour channel (``bins**3`` cells).
    hist_sigma : float
        Standard deviation of the Gaussian kernel ``K_sigma`` smoothing the histograms, in bins.
    epsilon : float
        Width of the regularised Heaviside ``H(s) = (1 + erf(s / (sqrt(2) epsilon))) / 2``.
    band : float
        Half width of the narrow band (``|Phi| < band``) that is evolved.
    time_step : float
        Explicit Euler step of the evolution.
    llr_clip : float
        Clip of the data term ``log p1 - log p2``, bounding the front speed and how far a
        confident data term can move the contour from the prior (at 4 and ``prior_lambda``
        0.09: about 8.9 px; at 2: 4.4 px, too little for a knee flexing 9 degrees a frame).
    em_every : int
        Re-estimate ``p1`` and ``p2`` every this many evolution steps (EM alternation).
    reinit_every : int
        Re-initialise ``Phi`` to a signed distance function every this many steps.
    hist_blend : float
        Weight of the new histogram when blending with the previous frame's (1 = no memory).
    uniform_floor : float
        Mixing weight of the uniform density in ``p1`` and ``p2`` (outlier floor).
    background_weight : float
        Weight ``w`` of the per-pixel background model in ``p2`` where the model is known.
    unknown_llr_scale : float
        Factor on the data term ``log p1 - log p2`` where the background model is unknown
        (there the colour histograms alone decide, e.g. under a foot that has not moved
        yet), so that the shape prior weighs more there; 1 = off (the default).  At 0.4 in
        every segmentation (README): shorts_knee_pulling knee / hip 3.13 / 3.57 -> 2.77 /
        3.17 deg and the MakeHuman walk's knee 6.73 -> 6.48, but real_skirt_walking 2.89 /
        2.50 -> 4.01 / 2.74 and the real runs and walks a little worse.
    background_sigma_min : float
        Lower bound of the per-pixel background standard deviation, in intensity levels.
    background_rate : float
        Learning rate of the selective running update of the background model.
    background_margin : float
        Only pixels with ``Phi < -background_margin`` update the background model.
    change_threshold : float
        Squared Mahalanobis distance (3 dof) above which a pixel differs from the background,
        used for the automatic cold start and fault detection.
    init_rect : tuple of 4 float
        Cold-start rectangle ``(x0, y0, x1, y1)`` as fractions of the image when neither a prior
        nor a background model is available (the paper's initialisation).
    min_area : float
        Smallest silhouette (fraction of the image area) kept by the cold start; a result
        smaller than this is treated as a lost track.
    max_area : float
        Largest plausible silhouette (fraction of the image area); larger means a lost track.
    fault_fraction : float
        If more than this fraction of the known background differs from the model, the frame is
        treated as faulted: neither the background model nor the warm-start state is updated
        from it (:attr:`Segmenter.last_faulted`).
    empty_when_faulted : bool
        Return an empty silhouette for a faulted frame (a dark or corrupted image holds no
        evidence; a contour kept there would only copy the shape prior back to the tracker).
    track_reach : float
        Largest motion of the contour between frames considered by the warm start.
    data_init : bool
        Warm start from the pixel-wise decision of the data term (with the previous frame's
        densities) within ``track_reach`` of the previous contour instead of the previous
        contour itself; falls back to the previous contour if that decision is implausible.
    background_online : bool
        Learn the background model online from pixels labelled background even if it was not
        learnt beforehand (:meth:`Segmenter.learn_background`).
    background_every : int
        Update the background model every this many frames (rate scaled accordingly).
    shadow_min : float
        Darkening factors in ``[shadow_min, 1]`` of the background colour (same chromaticity)
        are explained by the background model (cast and contact shadows); 1 disables this.
    shadow_outside_prior : bool
        Explain shadows only outside the shape prior (by ``background_margin``), none without
        a prior: dark legwear on a grey floor has the floor's chromaticity too.
    background_modes : bool
        Learn the background online as the per-pixel most stable colour
        (:meth:`BackgroundModel.observe`) from every frame instead of a running average over
        the pixels labelled background.
    stable_frames : float
        A colour seen at a pixel in this many frames is background (static cameras).
    outside_frames : float
        A colour seen at a pixel this many times while the pixel was confidently outside the
        person (own result and prior) is background.
    match_sigma : float
        Colour tolerance (rms levels) for an observation to join a background mode.
    background_memory : float
        Frames over which a background colour mode that stopped showing fades (0 = never).
    deferred_update : bool
        Update the warm-start state and the background model from a frame on a worker thread
        after :meth:`Segmenter.segment` has returned its mask (about 40 % of the call); the
        next call waits for it, so the results are the same as without.  The caller's next
        work (publishing the silhouette, the tracker's registration) overlaps with it.
    update_niceness : int
        Niceness (Linux, 0-19) of the worker thread of ``deferred_update``: the update then
        yields the cores to the segmentations running beside it (the other cameras' nodes on
        the same machine) and runs while they wait (the tracker's registration); the results
        are the same.  0 = the caller's priority.  An unprivileged process cannot raise the
        priority again, so under CPU load from other programs a niced update finishes later
        and the next frame waits for it: set 0 on a machine shared with busy programs.
    """

    scale: float = 1.0
    iterations: int = 16
    first_iterations: int = 60
    nu: float = 0.5
    prior_lambda: float = 0.09
    prior_reach: float = 4.0
    bins: int = 16
    hist_sigma: float = 1.0
    epsilon: float = 1.0
    band: float = 6.0
    time_step: float = 1.0
    llr_clip: float = 4.0
    em_every: int = 4
    reinit_every: int = 4
    hist_blend: float = 0.5
    uniform_floor: float = 0.02
    background_weight: float = 0.9
    unknown_llr_scale: float = 1.0
    background_sigma_min: float = 3.0
    background_rate: float = 0.05
    background_margin: float = 3.0
    change_threshold: float = 25.0
    init_rect: tuple = field(default=(0.3, 0.15, 0.7, 0.95))
    min_area: float = 0.002
    max_area: float = 0.6
    fault_fraction: float = 0.5
    empty_when_faulted: bool = True
    track_reach: float = 24.0
    data_init: bool = True
    background_online: bool = True
    background_every: int = 2
    shadow_min: float = 1.0
    shadow_outside_prior: bool = True
    background_modes: bool = True
    stable_frames: float = 30.0
    outside_frames: float = 2.0
    match_sigma: float = 12.0
    background_memory: float = 0.0
    deferred_update: bool = True
    update_niceness: int = 10

    _RANGES = {
        'scale': (0.1, 1.0), 'iterations': (0, 1000), 'first_iterations': (0, 5000),
        'nu': (0.0, 2.0), 'prior_lambda': (0.0, 0.5), 'prior_reach': (1.0, 20.0),
        'bins': (2, 64),
        'hist_sigma': (0.0, 8.0), 'epsilon': (0.25, 8.0), 'band': (2.0, 64.0),
        'time_step': (0.01, 1.0), 'llr_clip': (0.1, 50.0), 'em_every': (1, 1000),
        'reinit_every': (1, 1000), 'hist_blend': (0.0, 1.0), 'uniform_floor': (1e-6, 0.5),
        'background_weight': (0.0, 1.0), 'background_sigma_min': (0.1, 64.0),
        'unknown_llr_scale': (0.0, 1.0),
        'background_rate': (0.0, 1.0), 'background_margin': (0.0, 64.0),
        'change_threshold': (0.1, 1000.0), 'min_area': (0.0, 0.5), 'max_area': (0.01, 1.0),
        'fault_fraction': (0.0, 1.0), 'track_reach': (1.0, 200.0), 'background_every': (1, 100),
        'shadow_min': (0.0, 1.0), 'stable_frames': (1.0, 1e6), 'outside_frames': (1.0, 1e6),
        'match_sigma': (1.0, 128.0), 'background_memory': (0.0, 1e6),
        'update_niceness': (0, 19),
    }

    def __post_init__(self):
        """Validate every field, raising ValueError that names the offending field."""
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == 'init_rect':
                rect = tuple(float(v) for v in value)
                if len(rect) != 4 or not (0.0 <= rect[0] < rect[2] <= 1.0
                                          and 0.0 <= rect[1] < rect[3] <= 1.0):
                    raise ValueError(
                        f'LevelSetParams.init_rect: need 0 <= x0 < x1 <= 1, 0 <= y0 < y1 <= 1, '
                        f'got {value!r}')
                self.init_rect = rect
                continue
            if isinstance(f.default, bool):
                if not isinstance(value, (bool, np.bool_)):
                    raise ValueError(f'LevelSetParams.{f.name}: need a bool, got {value!r}')
                setattr(self, f.name, bool(value))
                continue
            lo, hi = self._RANGES[f.name]
            if isinstance(f.default, int) and not isinstance(f.default, bool):
                if isinstance(value, bool) or int(value) != value:
                    raise ValueError(f'LevelSetParams.{f.name}: need an integer, got {value!r}')
                value = int(value)
            else:
                value = float(value)
            if not math.isfinite(value) or not lo <= value <= hi:
                raise ValueError(
                    f'LevelSetParams.{f.name}: need a value in [{lo}, {hi}], got {value!r}')
            setattr(self, f.name, value)
        if self.min_area >= self.max_area:
            raise ValueError('LevelSetParams.min_area: must be smaller than max_area')


# ---------------------------------------------------------------------------------------------
# Pure building blocks
# ---------------------------------------------------------------------------------------------

def validate_image(image, width, height):
    """Check an input image and return it as contiguous RGB.

    Parameters
    ----------
    image : (height, width, 3) uint8 RGB or (height, width) uint8 mono
        Float images are accepted if finite and within [0, 255].
    width, height : int
        Expected size.

    Returns
    -------
    rgb : (height, width, 3) uint8

    Raises
    ------
    ValueError
        On a wrong shape, size, dtype or non-finite / out-of-range values.
    """
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] != 3):
        raise ValueError(f'image: need shape ({height}, {width}, 3) or ({height}, {width}), '
                         f'got {arr.shape}')
    if arr.shape[0] != height or arr.shape[1] != width:
        raise ValueError(f'image: need size {width}x{height}, got {arr.shape[1]}x{arr.shape[0]}')
    if arr.dtype != np.uint8:
        if arr.dtype.kind not in 'fiu':
            raise ValueError(f'image: unsupported dtype {arr.dtype}')
        if arr.dtype.kind == 'f' and not np.isfinite(arr).all():
            raise ValueError('image: contains non-finite values (NaN or Inf)')
        if arr.size and (arr.min() < 0 or arr.max() > 255):
            raise ValueError(f'image: values must lie in [0, 255], got '
                             f'[{arr.min()}, {arr.max()}] ({arr.dtype})')
        arr = np.rint(arr).astype(np.uint8)
    if arr.ndim == 2:
        arr = cv2.cvtColor(np.ascontiguousarray(arr), cv2.COLOR_GRAY2RGB)
    return np.ascontiguousarray(arr)


def validate_mask(mask, width, height, name='prior_mask'):
    """Check a binary mask and return it as a bool array.

    Parameters
    ----------
    mask : (height, width) uint8 or bool
        Non-zero = person.

    Returns
    -------
    mask : (height, width) bool

    Raises
    ------
    ValueError
        On a wrong shape or dtype or non-finite values.
    """
    arr = np.asarray(mask)
    if arr.shape != (height, width):
        raise ValueError(f'{name}: need shape ({height}, {width}), got {arr.shape}')
    if arr.dtype.kind == 'f' and not np.isfinite(arr).all():
        raise ValueError(f'{name}: contains non-finite values')
    if arr.dtype.kind not in 'biuf':
        raise ValueError(f'{name}: unsupported dtype {arr.dtype}')
    return arr > 0


def signed_distance(mask):
    """Return the signed distance function of a region (the re-initialisation of ``Phi``).

    Parameters
    ----------
    mask : (h, w) bool or uint8
        The region ``Omega_1`` (non-zero).

    Returns
    -------
    phi : (h, w) float32
        Euclidean distance to the region boundary, positive inside, negative outside; the zero
        level lies half a pixel outside the boundary pixels. A region without a boundary (empty
        or full) gives ``-/+ (h + w)`` everywhere.
    """
    inside = (np.asarray(mask) > 0).astype(np.uint8)
    big = float(inside.shape[0] + inside.shape[1])
    n = int(np.count_nonzero(inside))
    if n == 0:
        return np.full(inside.shape, -big, np.float32)
    if n == inside.size:
        return np.full(inside.shape, big, np.float32)
    d_in = cv2.distanceTransform(inside, cv2.DIST_L2, cv2.DIST_MASK_5)
    d_out = cv2.distanceTransform(1 - inside, cv2.DIST_L2, cv2.DIST_MASK_5)
    if _sdf_combine is not None:
        out = np.empty(inside.shape, np.float32)
        _sdf_combine(inside, d_in, d_out, out)
        return out
    return np.where(inside > 0, d_in - 0.5, 0.5 - d_out).astype(np.float32)


def _sdf_combine_py(inside, d_in, d_out, out):
    """``out = d_in - 1/2`` inside, ``1/2 - d_out`` outside (float32, as signed_distance)."""
    half = np.float32(0.5)
    h, w = inside.shape
    for y in range(h):
        for x in range(w):
            out[y, x] = d_in[y, x] - half if inside[y, x] > 0 else half - d_out[y, x]


def reinitialize(phi, band):
    """Re-initialise ``Phi`` to a signed distance function, keeping the sub-pixel zero level.

    Pixels next to the zero level get ``Phi / |grad Phi|`` (their distance to the linearly
    interpolated interface); the others get the distance transform of the sign of ``Phi``.

    Parameters
    ----------
    phi : (h, w) float32
    band : float
        Result clipped to ``[-band, band]``.

    Returns
    -------
    phi : (h, w) float32
    """
    sdf = signed_distance(phi > 0)
    if _reinit_fused is not None:
        out = np.empty(sdf.shape, np.float32)
        _reinit_fused(np.ascontiguousarray(phi, np.float32), sdf, np.float32(band), out)
        return out
    p = cv2.copyMakeBorder(phi, 1, 1, 1, 1, cv2.BORDER_REPLICATE)
    gx = 0.5 * (p[1:-1, 2:] - p[1:-1, :-2])
    gy = 0.5 * (p[2:, 1:-1] - p[:-2, 1:-1])
    grad = np.sqrt(gx * gx + gy * gy)
    near = (np.abs(sdf) < 1.0) & (grad > 0.25)
    local = phi / np.maximum(grad, 0.25)
    out = np.where(near, np.clip(local, -1.0, 1.0), sdf)
    return np.clip(out, -band, band).astype(np.float32)


def _reinit_py(phi, sdf, band, out):
    """:func:`reinitialize` after the distance transform, one pass in float32 (the same
    operations as its numpy form: central differences with replicated borders)."""
    half, quarter, one = np.float32(0.5), np.float32(0.25), np.float32(1.0)
    h, w = phi.shape
    for y in range(h):
        ym, yp = max(y - 1, 0), min(y + 1, h - 1)
        for x in range(w):
            xm, xp = max(x - 1, 0), min(x + 1, w - 1)
            gx = half * (phi[y, xp] - phi[y, xm])
            gy = half * (phi[yp, x] - phi[ym, x])
            grad = np.sqrt(gx * gx + gy * gy)
            v = sdf[y, x]
            if abs(v) < one and grad > quarter:
                v = min(max(phi[y, x] / max(grad, quarter), -one), one)
            out[y, x] = min(max(v, -band), band)


def heaviside(phi, epsilon):
    """Return the regularised Heaviside ``H(Phi) = (1 + erf(Phi / (sqrt(2) epsilon))) / 2``.

    Parameters
    ----------
    phi : (...) float32
    epsilon : float

    Returns
    -------
    h : (...) float32 in [0, 1]
    """
    scale = 1.0 / (math.sqrt(2.0) * epsilon)
    if _heaviside_fused is not None:
        phi = np.ascontiguousarray(phi, np.float32)
        out = np.empty_like(phi)
        _heaviside_fused(phi.reshape(-1), scale, 6.0 * epsilon, out.reshape(-1))
        return out
    erf = np.vectorize(math.erf, otypes=[np.float64])     # (without numba only)
    return (0.5 * (1.0 + erf(phi * np.float32(scale)))).astype(np.float32)


def _heaviside_py(phi, scale, cut, out):
    """Loop of :func:`heaviside`; ``erf`` only where ``|Phi| < cut`` (6 epsilon: beyond it
    ``H`` is 0 or 1 in float32 anyway)."""
    for i in range(phi.size):
        v = phi[i]
        if v >= cut:
            out[i] = 1.0
        elif v <= -cut:
            out[i] = 0.0
        else:
            out[i] = 0.5 * (1.0 + math.erf(v * scale))


if numba is not None:
    _heaviside_fused = numba.njit(cache=True, nogil=True)(_heaviside_py)
else:  # pragma: no cover
    _heaviside_fused = None


if numba is not None:
    _sdf_combine = numba.njit(cache=True, nogil=True)(_sdf_combine_py)
    _reinit_fused = numba.njit(cache=True, nogil=True)(_reinit_py)
else:  # pragma: no cover
    _sdf_combine = _reinit_fused = None


def heaviside_derivative(phi, epsilon):
    """Return ``H'(Phi)``, the Gaussian ``exp(-Phi^2 / (2 epsilon^2)) / (sqrt(2 pi) epsilon)``.

    Parameters
    ----------
    phi : (...) float32
    epsilon : float

    Returns
    -------
    dh : (...) float32
    """
    return (np.exp(phi * phi * np.float32(-0.5 / epsilon ** 2))
            * np.float32(1.0 / (math.sqrt(2.0 * math.pi) * epsilon))).astype(np.float32)


def colour_index(image, bins):
    """Quantise colours into histogram cells.

    Parameters
    ----------
    image : (h, w, 3) uint8 RGB
    bins : int
        Bins per channel.

    Returns
    -------
    index : (h, w) int32 in [0, bins**3)
        ``r * bins^2 + g * bins + b`` of the quantised channels.
    """
    q = (np.arange(256) * bins // 256).astype(np.int32)
    lut = np.stack([q * bins * bins, q * bins, q], axis=1)
    return lut[image[..., 0], 0] + lut[image[..., 1], 1] + lut[image[..., 2], 2]


def _membership_counts_py(phi, index, scale, cut, fg, bg):
    """Loop of :func:`membership_counts`: ``H`` as in :func:`_heaviside_py`, and the float64
    sums in pixel order, as ``np.bincount`` adds its weights (the same numbers)."""
    for i in range(phi.size):
        v = phi[i]
        if v >= cut:
            h = np.float32(1.0)
        elif v <= -cut:
            h = np.float32(0.0)
        else:
            h = np.float32(0.5 * (1.0 + math.erf(v * scale)))
        k = index[i]
        fg[k] += np.float64(h)
        bg[k] += np.float64(np.float32(1.0) - h)


if numba is not None:
    _membership_counts_fused = numba.njit(cache=True, nogil=True)(_membership_counts_py)
else:  # pragma: no cover
    _membership_counts_fused = None


def membership_counts(phi, index, bins, epsilon):
    """Return the soft colour counts of both regions (the E step of the density estimate).

    ``sum_x H(Phi(x)) [I(x) in cell]`` for ``Omega_1`` and the same with ``1 - H(Phi)`` for
    ``Omega_2``: the unnormalized histograms that :func:`smoothed_density` turns into ``p_1``
    and ``p_2``.  One pass over the pixels (numba); without numba, :func:`heaviside` and
    :func:`colour_counts`, which give the same numbers.

    Parameters
    ----------
    phi : (h, w) float32
    index : (h, w) int32
        Colour cells from :func:`colour_index`.
    bins : int
    epsilon : float
        Width of the regularized Heaviside.

    Returns
    -------
    counts_fg, counts_bg : (bins**3,) float64
    """
    if _membership_counts_fused is None:
        h = heaviside(phi, epsilon)
        return colour_counts(index, h, bins), colour_counts(index, 1.0 - h, bins)
    fg = np.zeros(bins ** 3)
    bg = np.zeros(bins ** 3)
    _membership_counts_fused(np.ascontiguousarray(phi, np.float32).reshape(-1),
                             np.ascontiguousarray(index).reshape(-1),
                             1.0 / (math.sqrt(2.0) * epsilon), 6.0 * epsilon, fg, bg)
    return fg, bg


def colour_counts(index, weights, bins):
    """Return the weighted count of pixels per colour cell, ``(bins**3,)`` float64.

    ``index`` and ``weights`` of the same shape (cells from :func:`colour_index`, weights e.g.
    ``H(Phi)``), summed in pixel order as float64.
    """
    return np.bincount(np.ravel(index), weights=np.ravel(weights).astype(np.float64),
                       minlength=bins ** 3)


@functools.lru_cache(maxsize=8)
def _smoothing_matrix(bins, sigma):
    """Return ``G`` (bins, bins) float64: ``G @ x`` is ``x`` smoothed by ``K_sigma`` along axis 0,
    as ``scipy.ndimage.gaussian_filter1d(x, sigma, mode='constant', truncate=3.0)``.

    The kernel is scipy's (radius ``int(3 sigma + 0.5)``, ``exp(-x^2 / (2 sigma^2))``
    normalized to sum 1), built here so that the segmentation processes do not import scipy
    (0.33 s of a node's 0.86 s of imports); ``G`` equals scipy's filter of the identity bit
    for bit (``test_smoothing_matrix_is_scipys_gaussian_filter``).
    """
    radius = int(3.0 * float(sigma) + 0.5)
    x = np.arange(-radius, radius + 1)
    kernel = np.exp(-0.5 / (float(sigma) * float(sigma)) * x ** 2)
    kernel = kernel / kernel.sum()
    g = np.zeros((bins, bins))
    for k, wk in zip(x, kernel):
        g += wk * np.eye(bins, k=k)
    g.setflags(write=False)
    return g


def smoothed_density(hist, bins, sigma):
    """Turn a colour histogram into a density: ``K_sigma`` smoothing, then normalization.

    Parameters
    ----------
    hist : (bins**3,) float64
    bins : int
    sigma : float
        Standard deviation of the smoothing kernel in bins (0 = none).

    Returns
    -------
    density : (bins**3,) float32
        Per unit RGB volume; all zeros if ``hist`` sums to zero.
    """
    if sigma > 0:
        # K_sigma is separable: one (bins, bins) matrix per axis (gaussian_filter's kernel and
        # zero padding; 0.04 instead of 0.24 ms for 16^3 bins, equal to float rounding).
        g = _smoothing_matrix(int(bins), float(sigma))
        h = (g @ hist.reshape(bins, bins * bins)).reshape(bins, bins, bins)
        hist = (np.matmul(g, h) @ g.T).ravel()
    total = hist.sum()
    if total <= 0:
        return np.zeros(bins ** 3, np.float32)
    cell_volume = (256.0 / bins) ** 3
    return (hist / (total * cell_volume)).astype(np.float32)


def region_histogram(index, weights, bins, sigma):
    """Estimate a region's colour density as a Gaussian-smoothed histogram (the paper's ``p_i``).

    Parameters
    ----------
    index : (n,) or (h, w) int32
        Colour cells from :func:`colour_index`.
    weights : same shape as index, float32
        Soft membership of each pixel, e.g. ``H(Phi)`` for ``Omega_1`` and ``1 - H(Phi)`` for
        ``Omega_2`` (the E step).
    bins : int
    sigma : float
        Standard deviation of the smoothing kernel ``K_sigma`` in bins (0 = none).

    Returns
    -------
    density : (bins**3,) float32
        Density per unit RGB volume (integrates to 1 over [0, 256)^3); all zeros if the weights
        sum to zero.
    """
    return smoothed_density(colour_counts(index, weights, bins), bins, sigma)


def log_region_density(density, index, uniform_floor):
    """Look up ``log p(I(x))`` of a histogram density mixed with a uniform outlier floor.

    Parameters
    ----------
    density : (bins**3,) float32
    index : (h, w) int32
    uniform_floor : float
        Weight ``f`` of ``p = (1 - f) density + f / 256^3``.

    Returns
    -------
    log_p : (h, w) float32
    """
    return log_density_table(density, uniform_floor)[index]


def log_density_table(density, uniform_floor):
    """Return ``log p`` per colour cell, ``p = (1 - f) density + f / 256^3``.

    Returns
    -------
    log_p : (bins**3,) float32
    """
    mixed = ((1.0 - uniform_floor) * density + uniform_floor * UNIFORM_DENSITY)
    return np.log(mixed.astype(np.float32))


def _p2_py(index, hist_bg, c1, c2, value, w, with_bg, out):
    """``p2`` of the data term: ``c1 h2[I] + c2``, mixed ``(1 - w) p2 + w value`` (float32)."""
    one = np.float32(1.0)
    h, wd = index.shape
    for y in range(h):
        for x in range(wd):
            v = c1 * hist_bg[index[y, x]] + c2
            if with_bg:
                v = (one - w[y, x]) * v + w[y, x] * value[y, x]
            out[y, x] = v


def _llr_py(index, table, log_p2):
    """In place: ``log_p2 <- table[I] - log_p2`` (the data term ``log p1 - log p2``)."""
    h, w = index.shape
    for y in range(h):
        for x in range(w):
            log_p2[y, x] = table[index[y, x]] - log_p2[y, x]


if numba is not None:
    _p2_fused = numba.njit(cache=True, nogil=True)(_p2_py)
    _llr_fused = numba.njit(cache=True, nogil=True)(_llr_py)
else:  # pragma: no cover
    _p2_fused = _llr_fused = None


def curvature(phi):
    """Return the curvature ``div(grad Phi / |grad Phi|)`` by central differences.

    This is the first variation of the smoothness term ``nu |grad H(Phi)|`` (times
    ``H'(Phi)``).

    Parameters
    ----------
    phi : (h, w) float32

    Returns
    -------
    kappa : (h, w) float32
        Clipped to [-1, 1] (a pixel grid cannot resolve tighter bends).
    """
    p = cv2.copyMakeBorder(phi, 1, 1, 1, 1, cv2.BORDER_REPLICATE)
    c = p[1:-1, 1:-1]
    px = 0.5 * (p[1:-1, 2:] - p[1:-1, :-2])
    py = 0.5 * (p[2:, 1:-1] - p[:-2, 1:-1])
    pxx = p[1:-1, 2:] - 2.0 * c + p[1:-1, :-2]
    pyy = p[2:, 1:-1] - 2.0 * c + p[:-2, 1:-1]
    pxy = 0.25 * (p[2:, 2:] - p[2:, :-2] - p[:-2, 2:] + p[:-2, :-2])
    g2 = px * px + py * py
    kappa = (pxx * py * py - 2.0 * px * py * pxy + pyy * px * px) / (g2 * np.sqrt(g2) + 1e-6)
    return np.clip(kappa, -1.0, 1.0).astype(np.float32)


def evolve_step(phi, llr, phi0, params):
    """Advance ``Phi`` by one explicit gradient-descent step of the energy.

    Implements ``dPhi/dt = H'(Phi) [llr + nu kappa] + 2 lambda (Phi0 - Phi)`` with
    ``llr = log p1 - log p2`` (clipped), ``kappa`` from :func:`curvature`; the result is clipped
    to the narrow band ``[-band, band]``.

    Parameters
    ----------
    phi : (h, w) float32
    llr : (h, w) float32
        Data term ``log p1 - log p2``.
    phi0 : (h, w) float32 or None
        Signed distance function of the shape prior (``None`` = no prior term).
    params : LevelSetParams

    Returns
    -------
    phi : (h, w) float32
        New level-set function (a new array).
    """
    force = heaviside_derivative(phi, params.epsilon) * (
        np.clip(llr, -params.llr_clip, params.llr_clip) + params.nu * curvature(phi))
    if phi0 is not None and params.prior_lambda > 0:
        force += 2.0 * params.prior_lambda * (phi0 - phi)
    out = phi + params.time_step * force
    return np.clip(out, -params.band, params.band, out=out).astype(np.float32, copy=False)


def _evolve_fused_py(phi, llr, phi0, has_prior, dt, epsilon, nu, lam2, llr_clip, band, out):
    """Fused loop of :func:`evolve_step` (same equation; curvature only where ``H'`` matters)."""
    h, w = phi.shape
    c_h = 1.0 / (math.sqrt(2.0 * math.pi) * epsilon)
    c_e = -0.5 / (epsilon * epsilon)
    reach = 5.0 * epsilon
    for y in range(h):
        ym = max(y - 1, 0)
        yp = min(y + 1, h - 1)
        for x in range(w):
            p = phi[y, x]
            force = 0.0
            if abs(p) < reach:
                xm = max(x - 1, 0)
                xp = min(x + 1, w - 1)
                px = 0.5 * (phi[y, xp] - phi[y, xm])
                py = 0.5 * (phi[yp, x] - phi[ym, x])
                pxx = phi[y, xp] - 2.0 * p + phi[y, xm]
                pyy = phi[yp, x] - 2.0 * p + phi[ym, x]
                pxy = 0.25 * (phi[yp, xp] - phi[yp, xm] - phi[ym, xp] + phi[ym, xm])
                g2 = px * px + py * py
                kappa = (pxx * py * py - 2.0 * px * py * pxy + pyy * px * px) / (
                    g2 * math.sqrt(g2) + 1e-6)
                kappa = min(max(kappa, -1.0), 1.0)
                data = min(max(llr[y, x], -llr_clip), llr_clip)
                force = c_h * math.exp(c_e * p * p) * (data + nu * kappa)
            if has_prior:
                force += lam2 * (phi0[y, x] - p)
            v = p + dt * force
            out[y, x] = min(max(v, -band), band)


if numba is not None:
    _evolve_fused = numba.njit(cache=True, nogil=True, fastmath=True)(_evolve_fused_py)
else:  # pragma: no cover
    _evolve_fused = None


_WARM = []


def _channel_sum(a):
    """Return ``a.sum(axis=2)`` of an (h, w, 3) array, the same bits, 3-4x faster.

    numpy's reduction over a last axis of three runs its inner loop three elements at a time
    (0.47 ms on a strided 120 x 160 x 3 view, against 0.14 ms for the two additions); both
    add the channels in the order ``(c0 + c1) + c2``.
    """
    return a[..., 0] + a[..., 1] + a[..., 2]


def _warm_up():
    """Compile (or load from numba's cache) the fused kernel once per process."""
    if not _WARM and _evolve_fused is not None:
        z = np.zeros((4, 4), np.float32)
        _evolve_fused(z, z, z, True, 1.0, 1.0, 0.5, 0.1, 2.0, 6.0, np.empty_like(z))
        heaviside(z, 1.0)
        membership_counts(z, np.zeros((4, 4), np.int32), 2, 1.0)
        BackgroundModel(4, 4).observe(np.zeros((4, 4, 3), np.float32), np.ones((4, 4), bool))
        _WARM.append(True)


def warm_up():
    """Load every compiled kernel a segmentation uses, in this thread, starting no other.

    A small synthetic image (a disc on noise) segmented six times, with and without a
    prior, with the state updates inline (``deferred_update`` off).  For a process that
    forks the segmentation nodes afterwards (``clothmocap run``'s fork server,
    ``clothmocap_bringup.forkserver``): they then load nothing from numba's cache.
    """
    h, w = 64, 80
    image = np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)
    yy, xx = np.mgrid[:h, :w]
    disc = (yy - h // 2) ** 2 + (xx - w // 2) ** 2 < (h // 4) ** 2
    image[disc] = (200, 40, 40)
    prior = np.where(disc, np.uint8(255), np.uint8(0))
    seg = Segmenter(w, h, LevelSetParams(deferred_update=False))
    for k in range(6):
        seg.segment(image, prior if k % 2 else None)


def evolve_step_fast(phi, llr, phi0, params):
    """Return :func:`evolve_step` computed by a fused compiled loop (numba), if available.

    Equal to :func:`evolve_step` up to float rounding except that the data and smoothness
    terms are skipped where ``|Phi| >= 5 epsilon`` (``H'(Phi) < 4e-6``).

    Parameters
    ----------
    phi, llr : (h, w) float32
    phi0 : (h, w) float32 or None
    params : LevelSetParams

    Returns
    -------
    phi : (h, w) float32
    """
    if _evolve_fused is None:
        return evolve_step(phi, llr, phi0, params)
    out = np.empty_like(phi)
    has_prior = phi0 is not None and params.prior_lambda > 0
    _evolve_fused(phi, llr, phi if phi0 is None else phi0, has_prior, params.time_step,
                  params.epsilon, params.nu, 2.0 * params.prior_lambda, params.llr_clip,
                  params.band, out)
    return out


def resize_mask(mask, size):
    """Resize a bool mask by area averaging and return the majority (bool, shape (h, w)).

    Parameters
    ----------
    mask : (H, W) bool
    size : tuple (w, h)
    """
    if mask.shape[1] == size[0] and mask.shape[0] == size[1]:
        return mask.astype(bool)
    small = cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    return small > 0.5


def _observe_modes_py(image, inv_gain, outside, inside, colour, var, count, evidence, known,
                      mean, var_out, match2, rate_cap, sigma_min2, n_stable, n_outside,
                      outside_gain, decay, modes):
    """Fused per-pixel update of the stable-colour modes (see :meth:`BackgroundModel.observe`).

    For each pixel: the observation ``image * inv_gain`` joins the nearest mode within
    ``match2`` (running mean and variance with rate ``1 / min(count, rate_cap)``,
    ``count += 1``, ``evidence += outside``) or replaces the weakest mode; observations
    ``inside`` the person count 1e-3. The background is the mode of highest score
    ``count + outside_gain * evidence``; it is known once its evidence reaches ``n_outside`` or
    its count ``n_stable``.  The count and evidence of the modes the observation did not join
    are multiplied by ``decay`` (a colour that stopped showing, e.g. a person who stood there
    and left, fades out instead of staying background forever).

    All arithmetic is float32 (the constants below): mixed with float64 literals the compiled
    loop took 8.3-8.9 ms per 640x480 frame, in float32 5.6 ms (skirt_walking cam2); the
    nearest mode is found by comparing ``dd_k * den_best < dd_best * den_k`` instead of
    dividing.

    ``modes`` is a tuple of ``n_modes`` (the last axis of ``count``) zeros: its length is part
    of its numba type, so the loop is compiled for that mode count (a constant the compiler
    unrolls, each pixel's modes in registers): 5.5-5.8 -> 4.4-4.7 ms per 640x480 frame
    against the count read from the array's shape, the same bits.
    """
    one = np.float32(1.0)
    zero = np.float32(0.0)
    third = np.float32(3.0)
    nine = np.float32(9.0)
    faint = np.float32(1e-3)
    fresh_var = np.float32(4.0) * sigma_min2
    h, w = count.shape[0], count.shape[1]
    k_modes = len(modes)
    for y in range(h):
        for x in range(w):
            o0 = image[y, x, 0] * inv_gain
            o1 = image[y, x, 1] * inv_gain
            o2 = image[y, x, 2] * inv_gain
            best = -1
            best_dd = zero
            best_den = one
            for k in range(k_modes):
                if count[y, x, k] <= zero:
                    continue
                d0 = o0 - colour[y, x, k, 0]
                d1 = o1 - colour[y, x, k, 1]
                d2 = o2 - colour[y, x, k, 2]
                dd = (d0 * d0 + d1 * d1 + d2 * d2) / third
                den = max(match2, nine * var[y, x, k])
                # nearest within the match distance: dd / den < min(1, dd_best / den_best)
                if dd * best_den < best_dd * den or (best < 0 and dd < den):
                    best = k
                    best_dd = dd
                    best_den = den
            if decay < one:
                for k in range(k_modes):
                    if k != best:
                        count[y, x, k] *= decay
                        evidence[y, x, k] *= decay
            out = one if outside[y, x] else zero
            seen = faint if inside[y, x] else one
            if best >= 0:
                n = count[y, x, best] + seen
                r = one / min(max(n, one), rate_cap)
                d0 = o0 - colour[y, x, best, 0]
                d1 = o1 - colour[y, x, best, 1]
                d2 = o2 - colour[y, x, best, 2]
                colour[y, x, best, 0] += r * d0
                colour[y, x, best, 1] += r * d1
                colour[y, x, best, 2] += r * d2
                dd = (d0 * d0 + d1 * d1 + d2 * d2) / third
                var[y, x, best] = max(var[y, x, best] + r * (dd - var[y, x, best]), sigma_min2)
                count[y, x, best] = n
                evidence[y, x, best] += out
            else:
                weakest = 0
                weakest_score = count[y, x, 0] + outside_gain * evidence[y, x, 0]
                for k in range(1, k_modes):
                    score = count[y, x, k] + outside_gain * evidence[y, x, k]
                    if score < weakest_score:
                        weakest_score = score
                        weakest = k
                colour[y, x, weakest, 0] = o0
                colour[y, x, weakest, 1] = o1
                colour[y, x, weakest, 2] = o2
                var[y, x, weakest] = fresh_var
                count[y, x, weakest] = seen
                evidence[y, x, weakest] = out
            top = 0
            top_score = count[y, x, 0] + outside_gain * evidence[y, x, 0]
            for k in range(1, k_modes):
                score = count[y, x, k] + outside_gain * evidence[y, x, k]
                if score > top_score:
                    top_score = score
                    top = k
            known[y, x] = (evidence[y, x, top] >= n_outside or count[y, x, top] >= n_stable)
            mean[y, x, 0] = colour[y, x, top, 0]
            mean[y, x, 1] = colour[y, x, top, 1]
            mean[y, x, 2] = colour[y, x, top, 2]
            var_out[y, x] = var[y, x, top]


if numba is not None:
    _observe_modes = numba.njit(cache=True, nogil=True, fastmath=True)(_observe_modes_py)
else:  # pragma: no cover
    _observe_modes = _observe_modes_py


# ---------------------------------------------------------------------------------------------
# Background model
# ---------------------------------------------------------------------------------------------

class BackgroundModel:
    """Per-pixel Gaussian colour model of the static background of one camera.

    Each pixel has a mean colour ``mu(x)`` (3 channels), a variance ``sigma(x)^2`` shared by the
    channels and a flag telling whether the model is known there. It contributes the term
    ``N(I(x); g mu(x), sigma(x)^2)`` of ``p2``. A per-frame exposure gain ``g`` absorbs global
    brightness changes.

    Parameters
    ----------
    width, height : int
        Working resolution.
    sigma_min : float
        Lower bound of ``sigma``.
    shadow_min : float
        A pixel darker than the model by a factor in ``[shadow_min, 1]`` with the same
        chromaticity also counts as background (cast shadows); 1 disables this.
    n_modes : int
        Colour modes kept per pixel by the online model (:meth:`observe`).
    match_sigma : float
        An observation joins a mode if its rms colour difference is below
        ``max(match_sigma, 3 sigma_mode)`` levels.
    n_stable : float
        A mode seen this many times is background even if never seen outside the person
        (long-term temporal statistics: the cameras are static).
    n_outside : float
        A mode seen this many times at pixels labelled confidently outside the person is
        background.
    outside_gain : float
        Extra score of an observation outside the person when choosing the background mode.
    memory : float
        Frames over which a mode that is no longer observed fades (count and evidence decay
        by ``exp(-1 / memory)`` per frame); 0 = never.
    """

    def __init__(self, width, height, sigma_min=3.0, shadow_min=1.0, n_modes=3,
                 match_sigma=12.0, n_stable=40.0, n_outside=2.0, outside_gain=4.0,
                 memory=0.0):
        self.decay = math.exp(-1.0 / memory) if memory > 0 else 1.0
        self.shadow_min = float(shadow_min)
        self.width = int(width)
        self.height = int(height)
        self.sigma_min = float(sigma_min)
        self.match_sigma = float(match_sigma)
        self.n_stable = float(n_stable)
        self.n_outside = float(n_outside)
        self.outside_gain = float(outside_gain)
        self.mean = np.zeros((self.height, self.width, 3), np.float32)
        self.var = np.full((self.height, self.width), self.sigma_min ** 2 * 4, np.float32)
        self.known = np.zeros((self.height, self.width), bool)
        shape = (self.height, self.width, int(n_modes))
        self.mode_colour = np.zeros(shape + (3,), np.float32)
        self.mode_var = np.full(shape, self.sigma_min ** 2 * 4, np.float32)
        self.mode_count = np.zeros(shape, np.float32)
        self.mode_evidence = np.zeros(shape, np.float32)

    def observe(self, image, outside, gain=1.0, inside=None):
        """Update the online stable-colour model with one frame (every pixel).

        Each pixel keeps ``n_modes`` colour modes with a count of the frames that showed
        them and the evidence of how many of those frames labelled it confidently outside
        the person. The background colour is the mode with the highest score
        ``count + outside_gain * evidence`` (a running mode, not a median: a colour that recurs
        is background even if the person covers the pixel most of the time); the model is
        known where that mode was seen ``n_outside`` times outside the person or ``n_stable``
        times in all.

        Parameters
        ----------
        image : (h, w, 3) float32
        outside : (h, w) bool
            Pixels confidently outside the person in this frame.
        gain : float
            Exposure gain of this frame; the observation is divided by it.
        inside : (h, w) bool or None
            Pixels known to show the person (e.g. inside the shape prior): their observations
            count 1e-3 (they track the colour but can hardly become background).
        """
        if inside is None:
            inside = np.zeros(outside.shape, bool)
        _observe_modes(np.ascontiguousarray(image, np.float32), np.float32(1.0 / gain),
                       np.ascontiguousarray(outside, np.bool_),
                       np.ascontiguousarray(inside, np.bool_), self.mode_colour,
                       self.mode_var, self.mode_count, self.mode_evidence, self.known,
                       self.mean, self.var, np.float32(self.match_sigma ** 2),
                       np.float32(30.0), np.float32(self.sigma_min ** 2),
                       np.float32(self.n_stable), np.float32(self.n_outside),
                       np.float32(self.outside_gain), np.float32(self.decay),
                       (0,) * self.mode_count.shape[2])

    @property
    def any_known(self):
        """Return True if the model is known at some pixel."""
        return bool(self.known.any())

    def learn(self, frames):
        """Learn the model as the temporal median of a frame stack (a background plate).

        The median ignores the person wherever it covers a pixel in less than half the frames;
        the spread is the median absolute deviation scaled to a standard deviation.

        Parameters
        ----------
        frames : (n, h, w, 3) uint8 at working resolution, n >= 1
        """
        stack = np.asarray(frames)
        if stack.ndim != 4 or stack.shape[1:] != (self.height, self.width, 3):
            raise ValueError(f'background frames: need shape (n, {self.height}, {self.width}, 3),'
                             f' got {stack.shape}')
        med = np.median(stack, axis=0).astype(np.float32)
        if stack.shape[0] >= 3:
            mad = np.median(np.abs(stack.astype(np.float32) - med), axis=0).mean(axis=2)
            sigma = np.maximum(1.4826 * mad, self.sigma_min)
        else:
            sigma = np.full(med.shape[:2], 2.0 * self.sigma_min, np.float32)
        self.mean = med
        self.var = (sigma * sigma).astype(np.float32)
        self.known = np.ones((self.height, self.width), bool)
        self.mode_count[:] = 0.0
        self.mode_evidence[:] = 0.0
        self.mode_colour[:, :, 0] = med
        self.mode_var[:, :, 0] = self.var
        self.mode_count[:, :, 0] = max(self.n_stable, float(stack.shape[0]))
        self.mode_evidence[:, :, 0] = max(self.n_outside, float(stack.shape[0]))

    def gain(self, image, background, step=1, stride=4):
        """Estimate the exposure gain ``g`` with ``I ~ g mu`` over background pixels.

        Parameters
        ----------
        image : (h, w, 3) float32
            The working image, or its grid ``[::step, ::step]``.
        background : (h, w) bool
            Pixels believed to show the background (and where the model is known), on the
            same grid as ``image``.
        step : int
            The grid's stride.
        stride : int
            The estimate uses every ``stride``-th pixel of the working image (a multiple of
            ``step``), whatever the grid.

        Returns
        -------
        g : float, 1.0 if there is too little evidence
        """
        if step < 1 or stride % step:
            raise ValueError(f'BackgroundModel.gain: step {step} must be >= 1 and divide the '
                             f'stride {stride}')
        s = stride // step
        sel = background[::s, ::s] & self.known[::stride, ::stride]
        if np.count_nonzero(sel) < 50:
            return 1.0
        lum_i = _channel_sum(image[::s, ::s])[sel]
        lum_m = _channel_sum(self.mean[::stride, ::stride])[sel]
        ok = lum_m > 30.0
        if np.count_nonzero(ok) < 50:
            return 1.0
        return float(np.clip(np.median(lum_i[ok] / lum_m[ok]), 0.2, 5.0))

    def _window(self, roi, step):
        if roi is None:
            return slice(None, None, step), slice(None, None, step)
        return slice(roi[0], roi[1], step), slice(roi[2], roi[3], step)

    def mahalanobis2(self, image, gain, roi=None, step=1, shadow=None):
        """Return the squared distance ``|I - g mu|^2 / sigma^2`` (inf where unknown).

        Parameters
        ----------
        image : (h, w, 3) float32
            The window ``[y0:y1:step, x0:x1:step]`` of the working image.
        gain : float
        roi : tuple (y0, y1, x0, x1) or None (whole image)
        step : int
            Sub-sampling stride of the window.
        shadow : (h, w) bool or bool, optional
            Where the shadow explanation applies (default: everywhere; False: nowhere, and
            it is not computed).

        Returns
        -------
        d2 : (h, w) float32
        """
        ys, xs = self._window(roi, step)
        mu = np.float32(gain) * self.mean[ys, xs]
        diff = image - mu
        diff *= diff
        var = np.float32(gain * gain) * self.var[ys, xs]
        d2 = (diff[..., 0] + diff[..., 1] + diff[..., 2]) / var
        if self.shadow_min < 1.0 and shadow is not False:
            # Cast shadow: I = alpha * g mu with alpha in [shadow_min, 1] is background too.
            dot = _channel_sum(image * mu)
            mm = _channel_sum(mu * mu) + np.float32(1e-3)
            alpha = np.clip(dot / mm, self.shadow_min, 1.0)[..., None]
            sdiff = image - alpha * mu
            sdiff *= sdiff
            d2s = (sdiff[..., 0] + sdiff[..., 1] + sdiff[..., 2]) / var
            if shadow is None:
                np.minimum(d2, d2s, out=d2)
            else:
                np.minimum(d2, d2s, out=d2, where=shadow)
        d2[~self.known[ys, xs]] = np.inf
        return d2

    def density(self, d2, gain, roi=None, step=1):
        """Return the per-pixel Gaussian density ``N(I; g mu, g^2 sigma^2)`` (0 where unknown).

        Parameters
        ----------
        d2 : (h, w) float32
            From :meth:`mahalanobis2` on the same window.
        gain : float
        roi : tuple (y0, y1, x0, x1) or None
        step : int
            Sub-sampling stride of the window, as given to :meth:`mahalanobis2`.

        Returns
        -------
        density : (h, w) float32
            Per unit RGB volume.
        """
        ys, xs = self._window(roi, step)
        var = np.float32(gain * gain) * self.var[ys, xs]
        norm = (np.float32(2.0 * np.pi) * var) ** np.float32(-1.5)
        return (norm * np.exp(np.float32(-0.5) * np.minimum(d2, np.float32(200.0)))).astype(
            np.float32)

    def update(self, image, background, rate, gain=1.0):
        """Selectively update the model at background pixels (a running Gaussian average).

        Unknown pixels labelled background take the observed colour.

        Parameters
        ----------
        image : (h, w, 3) float32
        background : (h, w) bool
        rate : float
        gain : float
            Exposure gain of this frame; the observation is divided by it.
        """
        obs = image * np.float32(1.0 / gain)
        new = background & ~self.known
        if new.any():
            self.mean[new] = obs[new]
            self.var[new] = (2.0 * self.sigma_min) ** 2
            self.known |= new
        if rate > 0:
            upd = (background & ~new).view(np.uint8)
            diff = obs - self.mean
            diff *= diff
            d2 = (diff[..., 0] + diff[..., 1] + diff[..., 2]) * np.float32(1.0 / 3.0)
            cv2.accumulateWeighted(obs, self.mean, rate, upd)
            cv2.accumulateWeighted(d2, self.var, rate, upd)
            np.maximum(self.var, np.float32(self.sigma_min ** 2), out=self.var)


# ---------------------------------------------------------------------------------------------
# Stateful segmenter
# ---------------------------------------------------------------------------------------------

def lower_thread_priority(niceness):
    """Add ``niceness`` to the calling thread's nice value (Linux; elsewhere nothing).

    Linux schedules threads individually and ``setpriority(PRIO_PROCESS, tid, ...)`` changes
    only the thread ``tid``; on other systems the call would renice the whole process, so it is
    not made.  Failure (e.g. a seccomp sandbox) is ignored: the priority is only a preference.

    Returns
    -------
    bool
        Whether the nice value was changed.
    """
    if niceness <= 0 or not sys.platform.startswith('linux'):
        return False
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(os.getpriority(os.PRIO_PROCESS, tid)
                                                 + int(niceness), 19))
    except OSError:
        return False
    return True


class Segmenter:
    """Segment the person in successive frames of one static camera.

    Keeps the warm-start state between frames: the previous ``Phi``, the region histograms and
    the background model.  With ``params.deferred_update`` a frame's update of that state runs
    on a worker thread after :meth:`segment` has returned; every method that reads or replaces
    the state waits for it first (:meth:`wait`), so read the attributes after :meth:`wait`.

    Parameters
    ----------
    width, height : int
        Input image size in pixels.
    params : LevelSetParams or None

    Attributes
    ----------
    hold_updates : bool
        With ``params.deferred_update``: keep a frame's update until :meth:`release_update`
        starts it (or a method that needs the state runs it here), instead of starting it as
        :meth:`segment` returns.  A caller that segments several cameras one after the other
        in one process (the tracker's refinement workers) releases the updates once its
        segmentations are done, so that they do not compete with those for the GIL and the
        cores; the results are the same.
    """

    def __init__(self, width, height, params=None):
        if int(width) < 8 or int(height) < 8:
            raise ValueError(f'Segmenter: image size {width}x{height} is too small')
        self.width = int(width)
        self.height = int(height)
        self.params = params if params is not None else LevelSetParams()
        p = self.params
        self.work_size = (max(8, int(round(self.width * p.scale))),
                          max(8, int(round(self.height * p.scale))))
        self.background = self._new_background()
        _warm_up()
        #: Timing of the last call in milliseconds (dict of stage -> ms).
        self.last_timing = {}
        #: True if the last frame was judged faulted (state not updated from it).
        self.last_faulted = False
        self._faulted_run = 0
        #: Time of the last state update (:meth:`_update_state`) in milliseconds.
        self.last_update_ms = 0.0
        self._pending = None
        self._held = None
        self.hold_updates = False
        self._executor = None
        self._executor_niceness = None
        self.reset()

    def wait(self):
        """Wait until the state update of the last frame is done (see ``deferred_update``).

        Raises whatever the update raised.
        """
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()
        held, self._held = self._held, None
        if held is not None:
            self._update_state(*held)

    def release_update(self):
        """Start the held update of the last frame on the worker thread (see ``hold_updates``).

        Returns whether there was one.
        """
        held, self._held = self._held, None
        if held is None:
            return False
        self._submit_update(held)
        return True

    def _submit_update(self, update):
        """Run ``_update_state(*update)`` on the (niced) worker thread."""
        p = update[-1]
        if self._executor is not None and self._executor_niceness != p.update_niceness:
            self._executor.shutdown(wait=True)      # idle: wait() ran before
            self._executor = None
        if self._executor is None:
            self._executor = ThreadPoolExecutor(1, thread_name_prefix='levelset-update',
                                                initializer=lower_thread_priority,
                                                initargs=(p.update_niceness,))
            self._executor_niceness = p.update_niceness
        self._pending = self._executor.submit(self._update_state, *update)

    def reset(self):
        """Forget the warm-start state (``Phi`` and histograms); keep the background model."""
        self.wait()
        self.phi = None
        self.hist_fg = None
        self.hist_bg = None
        self.frames = 0

    def reset_background(self):
        """Forget the background model."""
        self.wait()
        self.background = self._new_background()

    def _new_background(self):
        p = self.params
        return BackgroundModel(*self.work_size, sigma_min=p.background_sigma_min,
                               shadow_min=p.shadow_min, match_sigma=p.match_sigma,
                               memory=p.background_memory,
                               n_stable=p.stable_frames, n_outside=p.outside_frames)

    # -- background ------------------------------------------------------------------------

    def _to_work(self, rgb):
        if self.work_size == (self.width, self.height):
            return rgb
        return cv2.resize(rgb, self.work_size, interpolation=cv2.INTER_AREA)

    def learn_background(self, frames):
        """Learn the background model from frames of this camera (e.g. sampled over the sequence).

        Parameters
        ----------
        frames : iterable of (height, width, 3) uint8 RGB or (height, width) uint8
        """
        work = [self._to_work(validate_image(f, self.width, self.height)) for f in frames]
        if not work:
            raise ValueError('learn_background: no frames')
        self.wait()
        self.background.learn(np.stack(work))

    # -- segmentation ----------------------------------------------------------------------

    def _cold_start(self, work_f, phi0):
        """Return the initial ``Phi`` (working resolution) without a usable previous result.

        From the prior if there is one, else from change detection against the background
        model, else from the rectangle ``init_rect`` (the paper's initialisation).
        """
        p = self.params
        w, h = self.work_size
        if phi0 is not None:
            return phi0.copy()
        if self.background.any_known:
            gain = self.background.gain(work_f, np.ones((h, w), bool))
            # No prior: no shadow explanation either (see ``shadow_outside_prior``).
            d2 = self.background.mahalanobis2(
                work_f, gain, shadow=False if p.shadow_outside_prior else None)
            change = (d2 > p.change_threshold).astype(np.uint8)
            change = cv2.morphologyEx(change, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
            change = cv2.morphologyEx(change, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
            n, labels, stats, _ = cv2.connectedComponentsWithStats(change, connectivity=8)
            keep = np.zeros(n, bool)
            keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= p.min_area * w * h
            if keep.any():
                return signed_distance(keep[labels])
        x0, y0, x1, y1 = p.init_rect
        rect = np.zeros((h, w), bool)
        rect[int(y0 * h):max(int(y1 * h), int(y0 * h) + 1),
             int(x0 * w):max(int(x1 * w), int(x0 * w) + 1)] = True
        return signed_distance(rect)

    def _roi(self, region):
        """Return the bounding box (y0, y1, x0, x1) of a bool region plus the band, or None."""
        rows = np.flatnonzero(region.any(axis=1))
        if rows.size == 0:
            return None
        cols = np.flatnonzero(region.any(axis=0))
        m = int(math.ceil(self.params.band)) + 2
        h, w = region.shape
        return (max(rows[0] - m, 0), min(rows[-1] + 1 + m, h),
                max(cols[0] - m, 0), min(cols[-1] + 1 + m, w))

    def _state_sdf(self, inside, reach):
        """Return the signed distance of ``inside`` clipped to ``+-reach``, computed in its box."""
        region = self._roi(inside)
        out = np.full(inside.shape, -reach, np.float32)
        if region is None:
            return out
        m = int(math.ceil(reach))
        h, w = inside.shape
        y0, y1 = max(region[0] - m, 0), min(region[1] + m, h)
        x0, x1 = max(region[2] - m, 0), min(region[3] + m, w)
        crop = inside[y0:y1, x0:x1]
        if crop.all():
            return np.clip(signed_distance(inside), -reach, reach)
        out[y0:y1, x0:x1] = np.clip(signed_distance(crop), -reach, reach)
        return out

    def _data_term(self, index_r, bg_dens, hist_fg, hist_bg):
        """Return ``log p1 - log p2`` per pixel for given region histograms.

        ``p1 = (1 - f) h1 + f U`` and ``p2 = w N_bg + (1 - w) ((1 - f) h2 + f U)`` with the
        uniform floor ``f`` and the background model weight ``w`` (0 where it is unknown);
        where ``w`` is 0 the result is multiplied by ``unknown_llr_scale``.

        Returns
        -------
        llr : (h, w) float32
        """
        f = self.params.uniform_floor
        if _p2_fused is not None:
            # The same float32 operations in two loops around numpy's log (the same bits).
            c1, c2 = np.float32(1.0 - f), np.float32(f * UNIFORM_DENSITY)
            index_r = np.ascontiguousarray(index_r)
            p2 = np.empty(index_r.shape, np.float32)
            if bg_dens is None:
                _p2_fused(index_r, hist_bg, c1, c2, p2, p2, False, p2)
            else:
                value, w = bg_dens
                _p2_fused(index_r, hist_bg, c1, c2, np.ascontiguousarray(value, np.float32),
                          np.ascontiguousarray(w, np.float32), True, p2)
            np.log(p2, out=p2)
            _llr_fused(index_r, log_density_table(hist_fg, f), p2)
            return self._scale_unknown(p2, bg_dens)
        log_p1 = log_region_density(hist_fg, index_r, f)
        p2 = (1.0 - f) * hist_bg[index_r] + np.float32(f * UNIFORM_DENSITY)
        if bg_dens is not None:
            value, w = bg_dens
            p2 = (1.0 - w) * p2 + w * value
        return self._scale_unknown((log_p1 - np.log(p2)).astype(np.float32), bg_dens)

    def _scale_unknown(self, llr, bg_dens):
        """Apply ``unknown_llr_scale`` to ``llr`` where the background model is unknown."""
        k = self.params.unknown_llr_scale
        if k == 1.0:
            return llr
        k = np.float32(k)
        if bg_dens is None:
            llr *= k
        else:
            llr[bg_dens[1] <= 0] *= k
        return llr

    def data_term(self, image, step=2):
        """Return the data term ``log p1 - log p2`` of a whole frame, clipped to ``llr_clip``.

        The per-pixel evidence of the energy's region terms with the densities this segmenter
        has learnt so far (the last frame's histograms and the background model, its cast
        shadow counted as background everywhere; the exposure gain from every 2 ``step``-th
        known background pixel, the person's included, where :meth:`segment` takes only those
        far from the person: a median, barely moved by them), independent of any shape prior:
        a caller can score a model silhouette by the sum of this over the pixels it covers
        (the region energy, up to a constant), which the prior cannot confirm.

        Parameters
        ----------
        image : (height, width, 3) uint8 RGB or (height, width) uint8 mono
        step : int
            Sub-sampling stride on the working image.

        Returns
        -------
        llr : (ceil(h / step), ceil(w / step)) float32 or None
            On the working image's grid ``[::step, ::step]``; None before the first frame.

        Raises
        ------
        ValueError
            If the image is malformed.
        """
        rgb = validate_image(image, self.width, self.height)
        self.wait()
        if self.hist_fg is None or self.hist_bg is None:
            return None
        p = self.params
        work = np.ascontiguousarray(self._to_work(rgb)[::step, ::step])
        index = colour_index(work, p.bins)
        bg = self.background
        bg_dens = None
        if bg.any_known and p.background_weight > 0:
            work_f = work.astype(np.float32)
            gain = bg.gain(work_f, bg.known[::step, ::step], step, stride=2 * step)
            bg_dens = self._background_density(work_f, gain, step=step)
        llr = self._data_term(index, bg_dens, self.hist_fg, self.hist_bg)
        return np.clip(llr, -p.llr_clip, p.llr_clip, out=llr)

    def _background_density(self, image, gain, roi=None, step=1, shadow=None):
        """Return ``(N_bg, w)`` of :meth:`_data_term` on a window of the working image.

        ``image`` is the window ``[y0:y1:step, x0:x1:step]`` (``roi`` None: the whole image);
        ``shadow`` as in :meth:`BackgroundModel.mahalanobis2`.  ``w`` is
        ``background_weight`` where the background is known, 0 elsewhere.
        """
        bg = self.background
        d2 = bg.mahalanobis2(image, gain, roi, step, shadow=shadow)
        ys, xs = bg._window(roi, step)
        return (bg.density(d2, gain, roi, step),
                np.float32(self.params.background_weight) * bg.known[ys, xs])

    def _estimate(self, phi_r, index_r, hist_fg, hist_bg, fresh):
        """Re-estimate ``p1`` and ``p2`` from the current partition (the EM step).

        The histograms are weighted by ``H(Phi)`` and ``1 - H(Phi)`` over the region of
        interest (a band around the contour, hence local densities) and blended with the
        previous estimates by ``hist_blend`` unless ``fresh``.

        Returns
        -------
        hist_fg, hist_bg : (bins**3,) float32
        """
        p = self.params
        counts_fg, counts_bg = membership_counts(phi_r, index_r, p.bins, p.epsilon)
        new_fg = smoothed_density(counts_fg, p.bins, p.hist_sigma)
        new_bg = smoothed_density(counts_bg, p.bins, p.hist_sigma)
        if not fresh and hist_fg is not None and new_fg.any():
            new_fg = p.hist_blend * new_fg + (1.0 - p.hist_blend) * hist_fg
        if not fresh and hist_bg is not None and new_bg.any():
            new_bg = p.hist_blend * new_bg + (1.0 - p.hist_blend) * hist_bg
        return new_fg, new_bg

    def segment(self, image, prior_mask=None):
        """Segment one frame.

        Parameters
        ----------
        image : (height, width, 3) uint8 RGB or (height, width) uint8 mono
        prior_mask : (height, width) uint8 or bool, or None
            Model silhouette projected by the tracker for this frame (non-zero = person);
            its signed distance function is ``Phi0``.

        Returns
        -------
        mask : (height, width) uint8
            255 = person (incl. garment), 0 = background.

        Raises
        ------
        ValueError
            If the image or the prior is malformed (shape, dtype, non-finite values).
        """
        t_start = time.perf_counter()
        p = self.params
        rgb = validate_image(image, self.width, self.height)
        prior = None if prior_mask is None else validate_mask(prior_mask, self.width,
                                                              self.height)
        self.wait()
        w, h = self.work_size
        work = self._to_work(rgb)
        work_f = work.astype(np.float32)
        reach = p.prior_reach * p.band
        phi0 = None
        if prior is not None:
            phi0 = self._state_sdf(resize_mask(prior, self.work_size), reach)
            if not (phi0 > 0).any():
                phi0 = None   # the model projects outside the image: no usable prior
        bg = self.background
        t_prep = time.perf_counter()

        cold = self.phi is None or self.hist_fg is None
        if cold:
            phi_prev = self._cold_start(work_f, phi0)
        else:
            phi_prev = self.phi
        iterations = p.first_iterations if cold else p.iterations

        # Region of interest: the contour may move by track_reach from the previous one.
        region = phi_prev > -(p.track_reach if not cold else p.band)
        if phi0 is not None:
            region |= phi0 > -p.band
        roi = self._roi(region)

        # Exposure gain and fault check on the known background far from the person.
        gain = 1.0
        faulted = False
        use_bg = bg.any_known and p.background_weight > 0
        if use_bg:
            far_bg = ~region & bg.known
            gain = bg.gain(work_f, far_bg)
            sel = far_bg[::4, ::4]
            if np.count_nonzero(sel) >= 50:
                d2_sub = bg.mahalanobis2(work_f[::4, ::4], gain, step=4)
                changed = np.count_nonzero((d2_sub > p.change_threshold) & sel)
                faulted = changed / np.count_nonzero(sel) > p.fault_fraction
            if faulted:
                use_bg = False

        phi_out = np.full((h, w), -p.band, np.float32)
        hist_fg, hist_bg = self.hist_fg, self.hist_bg
        if roi is not None:
            y0, y1, x0, x1 = roi
            index_r = colour_index(work[y0:y1, x0:x1], p.bins)
            phi0_r = None if phi0 is None else phi0[y0:y1, x0:x1]
            bg_dens = None
            if use_bg:
                shadow = None
                if p.shadow_outside_prior and p.shadow_min < 1.0:
                    # Dark clothes on a grey floor look like its shadow: only where the
                    # model is not (a contact shadow beside the feet) is a shadow background.
                    shadow = (False if phi0 is None
                              else phi0[y0:y1, x0:x1] < -p.background_margin)
                bg_dens = self._background_density(work_f[y0:y1, x0:x1], gain, roi,
                                                   shadow=shadow)
            phi_r = np.clip(phi_prev[y0:y1, x0:x1], -p.band, p.band)
            if cold:
                hist_fg, hist_bg = self._estimate(phi_r, index_r, None, None, True)
            if p.data_init:
                # Start from the pixel-wise decision of the data term (the previous frame's
                # densities when warm, those of the initial partition when cold), restricted
                # to where the person can be; keep the previous contour if it is implausible.
                llr = self._data_term(index_r, bg_dens, hist_fg, hist_bg)
                init = ((llr > 0) & region[y0:y1, x0:x1]).astype(np.uint8)
                init = cv2.morphologyEx(init, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
                area = np.count_nonzero(init) / float(w * h)
                if p.min_area <= area <= p.max_area:
                    phi_r = np.clip(signed_distance(init), -p.band, p.band)
            for it in range(iterations):
                if it % p.em_every == 0:
                    hist_fg, hist_bg = self._estimate(phi_r, index_r, hist_fg, hist_bg, False)
                    llr = self._data_term(index_r, bg_dens, hist_fg, hist_bg)
                phi_r = evolve_step_fast(phi_r, llr, phi0_r, p)
                if (it + 1) % p.reinit_every == 0 and it + 1 < iterations:
                    phi_r = reinitialize(phi_r, p.band)
            phi_out[y0:y1, x0:x1] = phi_r
        t_evolve = time.perf_counter()

        # Output at full resolution: bilinear upsampling keeps the sub-pixel zero level.
        if self.work_size != (self.width, self.height):
            phi_full = cv2.resize(phi_out, (self.width, self.height),
                                  interpolation=cv2.INTER_LINEAR)
        else:
            phi_full = phi_out
        mask = np.where(phi_full > 0, np.uint8(255), np.uint8(0))
        if faulted and p.empty_when_faulted:
            # The image does not show the known scene (dark, torn, garbage): whatever the
            # contour did there is the prior's shape, not evidence.  No silhouette.
            mask[:] = 0

        self.last_faulted = faulted
        update = (phi_out, work_f, phi0, gain, faulted, hist_fg, hist_bg, p)
        if p.deferred_update and self.hold_updates:
            self._held = update
        elif p.deferred_update:
            self._submit_update(update)
        else:
            self._update_state(*update)
        t_end = time.perf_counter()
        self.last_timing = {'prepare': 1e3 * (t_prep - t_start),
                            'evolve': 1e3 * (t_evolve - t_prep),
                            'finish': 1e3 * (t_end - t_evolve),
                            'total': 1e3 * (t_end - t_start)}
        return mask

    def _update_state(self, phi_out, work_f, phi0, gain, faulted, hist_fg, hist_bg, p):
        """Learn from a segmented frame: the warm-start state and the background model.

        Parameters
        ----------
        phi_out : (h, w) float32
            The frame's level set at working resolution.
        work_f : (h, w, 3) float32
            The frame at working resolution.
        phi0 : (h, w) float32 or None
            The clipped signed distance of the shape prior.
        gain : float
        faulted : bool
            The frame did not show the known scene: nothing is learnt from it.
        hist_fg, hist_bg : (bins**3,) float32
        p : LevelSetParams
            The parameters the frame was segmented with.
        """
        t0 = time.perf_counter()
        h, w = phi_out.shape
        reach = p.prior_reach * p.band
        bg = self.background
        inside = phi_out > 0
        area = np.count_nonzero(inside) / float(w * h)
        lost = not (p.min_area <= area <= p.max_area)
        if not faulted:
            if lost:
                self.phi = self.hist_fg = self.hist_bg = None
                outside = np.zeros((h, w), bool)
            else:
                self.phi = self._state_sdf(inside, reach)
                self.hist_fg, self.hist_bg = hist_fg, hist_bg
                outside = self.phi < -p.background_margin
            inside_prior = None
            if phi0 is not None:
                outside &= phi0 < -p.background_margin
                outside |= phi0 <= -reach
                inside_prior = phi0 > -p.background_margin
            if p.background_modes and p.background_online:
                bg.observe(work_f, outside, gain, inside_prior)
            elif not lost:
                every = p.background_every
                if (p.background_rate > 0 and (bg.any_known or p.background_online)
                        and (self.frames % every == 0 or not bg.any_known)):
                    bg.update(work_f, outside, min(1.0, p.background_rate * every), gain)
        self._faulted_run = self._faulted_run + 1 if faulted else 0
        if self._faulted_run > 2:
            # The person has moved on since the last good frame: start the next one afresh
            # (from the prior if there is one) instead of from a stale contour.
            self.phi = None
        self.frames += 1
        self.last_update_ms = 1e3 * (time.perf_counter() - t0)
