"""The per-frame tracking loop of the paper's Fig. 5.

For each frame: silhouettes (given, from the segmentation) -> registration of legs and cloth
(segmentation and wind constant) -> cloth draping -> optimisation of the wind parameters by
sampling (segmentation and pose constant) -> repeated until steady.  Each frame starts from the
previous one with a damped constant-velocity prediction; joint limits are respected.

Robustness: cameras whose silhouette disagrees with the prediction while the others agree are
dropped, each camera's pairs are down-weighted by a Cauchy weight of its median pair distance,
garment pairs by their own distance (the kinematic skirt only approximates the real one), and
a frame whose fit stays poor (median IoU or contour residual) is re-solved from other starting
poses (last pose, visual hull, each with the heading turned by 180 degrees); the better fit is
kept with the outcome ``REINITIALIZED`` and its reason.  Box-like silhouettes never place the
standing start.
"""

import copy
import dataclasses
from dataclasses import dataclass, field
import math
import time

import cv2
import numpy as np

from clothmocap_core import kinematics as kin

from . import init as initmod
from . import pose as posemod
from .correspondences import camera_step, concat, image_contour, model_residual_px
from .correspondences import warm_up as _warm_up_registration
from .projection import project_model, working_model

OUTCOME_OK = 0
OUTCOME_DOUBTFUL = 1
OUTCOME_REINITIALIZED = 2
OUTCOME_FAILED = 3
OUTCOME_DEFECT = 4


@dataclass
class TrackerParams:
    """Parameters of the tracker (distances in full-resolution pixels unless stated).

    Attributes
    ----------
    scale : float
        Working resolution of registration relative to the camera images.
    max_faces : int
        Triangle budget of the decimated working model of the subject mesh.
    iterations : int
        Registration iterations per pass (fresh correspondences each).
    first_iterations : int
        Registration iterations after (re-)initialization.
    passes : int
        Registration -> draping -> wind passes per frame when a garment is modelled.
    tolerance : float
        Convergence: largest joint / root rotation update, rad.
    translation_tolerance : float
        Convergence: largest root translation update, m.
    max_match_px : float
        Correspondences farther apart are dropped.
    both_directions : bool
        Use image -> model correspondences too.
    prediction_damping : float
        Constant-velocity prediction factor (0 = none, 1 = full velocity).
    use_cloth : bool
        Model the garment (False: ablation, the body alone is fitted to the silhouette).
    wind_samples : int
        Wind candidates tried per pass (0 disables the wind search).
    wind_forces : tuple of float
        Wind forces sampled, rad.
    wind_scale : float
        Resolution of the silhouette mismatch images of the wind search.
    drape_iterations : int or None
        Draping iterations per frame (None: the draping module's default).
    warm_drape : bool
        Continue the draping from the previous state (faster, but keeps hysteresis); by
        default every pass drapes cold from the waistband.
    camera_outlier_iou : float
        A camera whose silhouette overlaps the predicted model by less than this, while the
        median camera overlaps by more than ``2 x`` this, is dropped for the frame.
    doubt_residual_px : float
        Mean contour residual above which a frame is flagged doubtful.
    lost_iou : float
        Median IoU (model vs silhouette after registration) below which the frame is
        considered lost: other starting poses are tried (:meth:`Tracker._recover`) and the
        best kept, with the outcome ``REINITIALIZED``.
    lost_residual_px : float
        Median contour residual above which the frame is considered lost, likewise.
    recover_from_hull : bool
        Among the recovery hypotheses, place the root afresh over the visual hull.
    floor_weight : float
        Weight of the floor constraint on foot points below z = 0, relative to one camera.
    tilt_weight : float
        Weight of a soft prior on the *change* of pelvis tilt: the root's z axis is pulled
        toward the last frame's (m^2/rad^2, like ``upright_weight``; 0 = off).  It damps the
        drift of the pelvis-tilt / hip-flexion null space when the torso is poorly segmented
        (``shorts_knee_pulling``: knee RMS 9.13 -> 3.79 deg at 3e-3), but it lags real tilt
        changes (``skirt_walking`` 3.50 -> 4.39, ``skirt_knee_bending`` hip 1.89 -> 2.23), so
        it is off by default (``predicted_tilt_weight`` follows a steady tilt better).
    predicted_tilt_weight : float
        Weight of a soft prior pulling the root's z axis toward the *predicted* one (the
        damped constant-velocity prediction of this frame; m^2/rad^2, 0 = off).  The joint
        angles are pulled toward their prediction (``solve.prior_weight``) but the root is
        not, so where the silhouettes leave pelvis tilt open (a white top against a light
        wall) the solve shares a lifted thigh's motion out as pelvis tilt plus both hips:
        ``shorts_knee_pulling`` drifted to 15 deg of tilt before its first pull.  Unlike
        ``tilt_weight`` it follows a tilt that changes steadily (the squats of knee bending).
        At 5e-3 shorts_knee_pulling's knee / hip RMS are 4.10 / 4.81 -> 2.98 / 3.19 deg, but
        the real squats' hip 2.98 -> 3.89 deg (README): off by default.
    upright_weight : float
        Weight of a soft prior keeping the pelvis upright (its z axis along the world's),
        m^2/rad^2 like ``solve.prior_weight``.  Pelvis tilt shows only in the torso and the
        waistband, which a garment or a background of the same colour can hide; without an
        anchor the shape prior then confirms whatever tilt the last frame had.
    cloth_weight : float
        Weight of the correspondences on garment points relative to body points.
    cloth_sigma_px : float
        If > 0, garment pairs are further weighted by ``1 / (1 + (d / sigma)^2)`` of their
        image distance ``d`` (full-resolution px): where the kinematic garment does not match
        the real one its contour does not pull the body.
    hip_rotation_neutral : float
        Weight of the prior pulling hip rotation toward 0 (m^2/rad^2, like
        ``solve.prior_weight``).  Turning both thighs the same way about the vertical while
        the pelvis turns back leaves the legs where they are: only the torso's outline tells
        the pelvis heading from the two hip rotations.  Without the prior while the knees
        were bent (the old fade, ``hip_rotation_knee_deg`` 8) the heading drifted by up to
        27 deg on a real run (``bags/real/real_shorts_running``: hip RMS 9.99 deg, 3.76 with
        the constant 3e-4).  1e-3 holds it tighter (skirt_walking hip 3.85 deg) but biases
        real rotations (the leg crossings' 20 deg: shorts_leg_crossing hip 4.69 deg).
    hip_rotation_knee_deg : float
        If > 0, the prior fades with knee flexion as ``exp(-(knee / this)^2)`` (a bent knee
        swings the shank sideways with one hip's rotation); 0 keeps it constant.
    knee_extension_weight : float
        Weight of a one-sided prior pulling a knee toward 0 while it is hyperextended
        (flexion below 0; m^2/rad^2 like ``solve.prior_weight``; 0 = off); a bent knee is not
        affected.  Standing straight, a knee's flexion barely shows in the silhouettes, and in
        the knee-pulling standing starts both knees drifted to their -5 deg limit within a
        few frames.  At 1e-3 (the default) ``shorts_knee_pulling``'s knee / hip RMS are
        3.13 / 3.57 -> 2.72 / 3.41 deg, ``skirt_knee_pulling``'s 3.49 / 4.50 -> 3.12 / 4.34,
        and no sequence of the suite loses more than 0.12 deg (README).
    ankle_neutral : float
        Weight of a prior pulling an ankle toward 0 (m^2/rad^2 like ``solve.prior_weight``;
        0 = off), scaled by the square of the fraction of that foot's model contour with no
        image contour within ``foot_sigma_px`` (at least 1 px; all cameras; a foot with no
        contour in any view counts as unseen), measured where the last registration ended
        (:attr:`Tracker.feet_unseen`): it holds only a foot the silhouettes lose.  White
        shoes on a light floor drop out of the segmentation (the MakeHuman walk: the ankles
        ran to their limits, 17-20 deg RMS, and took the knees and hips with them); a
        constant prior holds them but biases every real ankle (at 1e-3 the real 60 fps run's
        knee 2.26 -> 4.13 deg).  Gated at each iteration instead of by the last result, it
        also pulled feet that were only misplaced early in a registration (skirt_walking's
        hip 4.35 -> 5.03 deg).  At 3e-2 (the default) MakeHuman's knee / hip RMS are 6.38 /
        5.41 -> 5.04 / 5.19 deg and no sequence of the suite loses more than 0.09 deg
        (README, "The unseen feet").
    still_weight : float
        Strength of the stillness prior (0 = off): when :attr:`Tracker.stillness` (set per
        frame from the images by the in-frame loop, 0..1) is above 0, every registration of
        the frame is pulled toward the last tracked frame's estimate, each joint angle and
        root axis with ``still_weight * stillness`` times the evidence's own curvature of
        that parameter (the diagonal of the normal equations): the images did not change, so
        neither did the pose.  The contract's standing start is such a phase; the MakeHuman
        walk's track left its correct start there (pelvis pitch and yaw drifting by 12 and
        29 deg, both hips flexing 12-18 deg, in the first 15 frames while the subject stood
        still), along the null modes the skirt hides.  At 1 (the default) MakeHuman's knee /
        hip RMS are 5.04 / 5.19 -> 4.55 / 4.55 deg, the real overground skirt walk's 2.82 /
        2.35 -> 1.96 / 2.24, skirt_knee_pulling's knee 3.11 -> 2.94, and no sequence of the
        suite loses more than 0.09 deg (README, "The still subject").  At 4
        skirt_knee_pulling lost its first pull.
    foot_sigma_px : float
        If > 0, pairs on the feet are weighted by ``1 / (1 + (d / sigma)^2)`` of their image
        distance ``d`` (full-resolution px; 0 = off).  Contact shadows make the silhouette's
        feet larger than the person's (a blob behind the planted heel) and a shoe the
        colour of the floor makes them smaller; at full weight such a foot contour bends the
        knee (the MakeHuman walk's stance knee came out straight by 5-10 deg).  At 6 the
        suite's knee RMS: MakeHuman 8.28 -> 6.49 deg, shorts_knee_pulling 8.81 -> 4.10; below
        it the feet no longer hold a standing pose (README, "The feet").
    camera_sigma_px : float
        Scale of the per-camera Cauchy weight on the median correspondence distance, px
        (0 disables it).
    init_prior_weight : float
        Prior weight pulling the joints toward the rest pose while initializing.
    init_max_box_fill : float
        Silhouettes filling more of their bounding box than this are not used to initialize
        (a standing person fills about half of it); with fewer than two left the
        initialization waits for the next frame.
    init_from_images : bool
        When camera images are passed to :meth:`Tracker.track` before the track has started,
        initialize from them by region-based pose estimation (:mod:`.region_init`) instead of
        from the first silhouettes, which are poor before any shape prior exists.
    limits_deg : dict
        Joint kind -> (lower, upper) degrees (defaults: anatomical).
    draping : draping.DrapingParams or None
        Parameters of the kinematic draping (None: its defaults with ``hem_flare = 1``, the
        skirt's hem hanging out to its measured circumference).
    solve : pose.SolveParams
    init : init.InitParams
    """

    scale: float = 0.5
    max_faces: int = 4000
    iterations: int = 8
    first_iterations: int = 30
    passes: int = 2
    tolerance: float = 2e-3
    translation_tolerance: float = 5e-4
    max_match_px: float = 30.0
    both_directions: bool = True
    prediction_damping: float = 0.7
    use_cloth: bool = True
    wind_samples: int = 8
    wind_forces: tuple = (0.1, 0.2, 0.35)
    wind_scale: float = 0.25
    drape_iterations: int = None
    warm_drape: bool = False
    camera_outlier_iou: float = 0.3
    doubt_residual_px: float = 6.0
    lost_iou: float = 0.5
    lost_residual_px: float = 8.0
    recover_from_hull: bool = True
    floor_weight: float = 0.5
    upright_weight: float = 0.0
    tilt_weight: float = 0.0
    predicted_tilt_weight: float = 0.0
    cloth_weight: float = 0.25
    cloth_sigma_px: float = 1.5
    hip_rotation_neutral: float = 3e-4
    hip_rotation_knee_deg: float = 0.0
    knee_extension_weight: float = 1e-3
    ankle_neutral: float = 3e-2
    still_weight: float = 1.0
    foot_sigma_px: float = 6.0
    camera_sigma_px: float = 6.0
    init_prior_weight: float = 0.02
    init_max_box_fill: float = 0.8
    init_from_images: bool = True
    limits_deg: dict = field(default_factory=dict)
    draping: object = None
    solve: posemod.SolveParams = field(default_factory=posemod.SolveParams)
    init: initmod.InitParams = field(default_factory=initmod.InitParams)


@dataclass
class FrameResult:
    """The tracker's output for one frame.

    Attributes
    ----------
    stamp_ns : int
    frame_index : int
    M_root : (4, 4) float64
        Root pose (model -> world).
    theta : (N_JOINTS,) float64
        Joint angles, rad, contract order.
    cloth : ClothState or None
        The draped garment (world frame).
    wind : Wind or None
    iterations : int
    cameras : list of str
        Cameras used.
    residual_px : list of float
        Mean contour residual per used camera, px.
    converged : bool
    outcome : int
        One of the ``OUTCOME_*`` constants.
    reason : str
    dropped : list of str
        Cameras present but dropped as outliers.
    timings : dict
        Stage -> seconds.
    """

    stamp_ns: int
    frame_index: int
    M_root: np.ndarray
    theta: np.ndarray
    cloth: object = None
    wind: object = None
    iterations: int = 0
    cameras: list = field(default_factory=list)
    residual_px: list = field(default_factory=list)
    converged: bool = False
    outcome: int = OUTCOME_OK
    reason: str = ''
    dropped: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)


def _box_fill(mask):
    """Return the fraction of its bounding box a binary mask fills (0 for an empty mask)."""
    m = (np.asarray(mask) > 0).astype(np.uint8)
    x, y, w, h = cv2.boundingRect(m)
    return float(np.count_nonzero(m)) / (w * h) if w and h else 0.0


def _load_cloth():
    try:
        from . import body, draping, wind
    except ImportError:
        return None
    return body, draping, wind


class Tracker:
    """Silhouette-based pose tracker of a clothed lower body.

    Parameters
    ----------
    rig : clothmocap_core.rig.Rig
    subject : clothmocap_core.subject.Subject
    params : TrackerParams
    """

    def __init__(self, rig, subject, params=None):
        self.rig = rig
        self.params = dataclasses.replace(params or TrackerParams())
        self.full_subject = subject
        # The working model: a decimated copy of the subject mesh (same joints and twists).
        self.subject = working_model(subject, self.params.max_faces)
        self.lower, self.upper = kin.joint_limits(self.params.limits_deg)
        names = kin.JOINT_NAMES
        self._hip_rot = np.array([names.index(f'{s}_hip_rotation') for s in ('left', 'right')])
        self._knee = np.array([names.index(f'{s}_knee_flexion') for s in ('left', 'right')])
        self._ankle = np.array([names.index(f'{s}_ankle_flexion') for s in ('left', 'right')])
        # Vertices of the feet (the floor keeps them from sinking into shadows).
        self.segment_index = [np.nonzero(self.subject.segment == s)[0]
                              for s in range(len(kin.SEGMENTS))]
        feet = np.isin(self.subject.segment, (kin.LEFT_FOOT, kin.RIGHT_FOOT))
        self.sole_index = np.nonzero(feet)[0]
        self.garment = None
        self.body_surface = None
        self.wind_api = None
        _warm_up_registration()     # numba compiles while starting, not on the first frame
        if self.params.use_cloth and subject.garment.type != 'none':
            mods = _load_cloth()
            if mods is None:
                raise RuntimeError('garment modelling needs clothmocap_tracker.draping, .body '
                                   'and .wind')
            body, draping, wind = mods
            self.body_surface = body.BodySurface(self.subject)
            dp = self.params.draping
            if dp is None:
                # The studio's garments hang flared to their measured hem circumference.
                dp = draping.DrapingParams(hem_flare=1.0)
            self.garment = draping.KinematicGarment(self.subject, dp)
            self.wind_api = wind
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, initial=None):
        """Forget the track; ``initial = (M_root, theta)`` overrides automatic initialization."""
        self.frame_index = 0
        #: (2,) per foot (left, right): the fraction of its model contour the images lacked
        #: where the last registration ended (:meth:`_feet_unseen`; gates ``ankle_neutral``).
        self.feet_unseen = np.zeros(2)
        #: 0..1: how still the images of this frame are against the last frame's (set by the
        #: in-frame loop before it tracks a frame; gates ``still_weight``).
        self.stillness = 0.0
        self.defects = 0
        self.history = []          # [(M_root, theta)] of the last frames
        self.cloth = None
        self.wind = None
        self.initial = None
        if initial is not None:
            M, th = initial
            self.initial = (np.asarray(M, dtype=np.float64).copy(),
                            np.clip(np.asarray(th, dtype=np.float64), self.lower, self.upper))
        self.last = None

    #: Attributes advanced by :meth:`track` (one frame, one update).
    STATE = ('history', 'cloth', 'wind', 'frame_index', 'last', 'defects')

    def state(self):
        """Return a snapshot of the track (for :meth:`restore`: a trial :meth:`track`)."""
        return {a: copy.copy(getattr(self, a)) for a in self.STATE}

    def restore(self, state):
        """Return to a snapshot taken by :meth:`state`."""
        for a in self.STATE:
            setattr(self, a, state[a])

    @property
    def initialized(self):
        """Return True once a pose is being tracked."""
        return bool(self.history)

    # ------------------------------------------------------------------ model
    def _transforms(self, M_root, theta):
        return posemod.world_joint_axes(M_root, theta, self.subject.twists)[2]

    def posed_model(self, M_root, theta, cloth, T=None):
        """
        Return the body plus garment posed at ``(M_root, theta)``.

        Parameters
        ----------
        M_root : (4, 4) float64
        theta : (N_JOINTS,) float64
        cloth : ClothState or None
            The draped garment (world frame), or None for the body alone.
        T : (S, 4, 4) float64, optional
            The segments' world transforms, if already computed.

        Returns
        -------
        V : (n, 3) float64
        F : (m, 3) int
        S : (n,) int
            Vertex segment (garment vertices: ``CLOTH`` + the segment they hang from).
        """
        if T is None:
            T = self._transforms(M_root, theta)
        V = np.empty_like(self.subject.vertices)
        for s, idx in enumerate(self.segment_index):
            V[idx] = self.subject.vertices[idx] @ T[s, :3, :3].T + T[s, :3, 3]
        F, S = self.subject.faces, self.subject.segment
        if cloth is not None and len(cloth.vertices):
            F = np.concatenate([F, np.asarray(cloth.faces) + len(V)])
            S = np.concatenate([S, np.asarray(cloth.segment) + posemod.CLOTH])
            V = np.concatenate([V, cloth.vertices])
        return V, F, S

    def _carry(self, cloth, T_old, T_new):
        if cloth is None:
            return None
        return self.garment.carry(cloth, T_old, T_new)

    def _register(self, M, th, cloth, contours, n_iter, theta_prior, record=None, solve=None,
                  root_prior=None):
        """Iterate correspondences + linearized solve; return the new estimate.

        ``theta_prior`` and ``root_prior`` (4, 4) are the frame's prediction the joint priors
        and ``predicted_tilt_weight`` pull toward (None: no such prior).

        Returns
        -------
        M, th, cloth, iterations, converged, views (last)
        """
        p = self.params
        converged = False
        it = 0
        views = {}
        fitted = None               # the views of the last iteration that solved
        for it in range(1, n_iter + 1):
            w_axes, q_axes, T = posemod.world_joint_axes(M, th, self.subject.twists)
            V, F, S = self.posed_model(M, th, cloth, T)
            parts = []
            views = {}
            for ci, (cam, cont) in contours.items():
                # Projection to pairs in one compiled call (the GIL is released once).
                view, part = camera_step(cam, V, F, S, p.scale, cont, ci, p.both_directions,
                                         p.max_match_px * p.scale)
                views[ci] = view
                if len(part) and (p.cloth_weight != 1.0 or p.cloth_sigma_px > 0):
                    wc = np.full(len(part), p.cloth_weight)
                    if p.cloth_sigma_px > 0:
                        # The kinematic garment is only an approximation of the real one:
                        # a cloth pair counts fully where the model matches the image.
                        d = part.pixel_distance / (p.scale * p.cloth_sigma_px)
                        wc = wc / (1.0 + d * d)
                    part.weight = np.where(part.segment >= posemod.CLOTH,
                                           part.weight * wc, part.weight)
                if len(part) and p.foot_sigma_px > 0:
                    # A foot's image contour is the least reliable one (a contact shadow
                    # widens it, a shoe the colour of the floor narrows it): a foot pair
                    # counts fully only where model and image agree.
                    feet = (part.segment == kin.LEFT_FOOT) | (part.segment == kin.RIGHT_FOOT)
                    d = part.pixel_distance / (p.scale * p.foot_sigma_px)
                    part.weight = np.where(feet, part.weight / (1.0 + d * d), part.weight)
                if len(part) and p.camera_sigma_px > 0:
                    # A camera that disagrees with the model everywhere (bad segmentation)
                    # counts less: Cauchy weight of its median pair distance.
                    med = float(posemod.median(part.pixel_distance)) / p.scale
                    part.weight *= 1.0 / (1.0 + (med / p.camera_sigma_px) ** 2)
                parts.append(part)
            corr = concat(parts)
            if len(corr) < 12:
                break
            fitted = views
            c = posemod.root_center(self.subject, M)
            H, g, cost = posemod.normal_equations(corr, M, th, self.subject.twists, c,
                                                  solve or p.solve, axes=(w_axes, q_axes))
            if p.floor_weight > 0:
                Vs = V[self.sole_index]
                Hf, gf, _ = posemod.floor_terms(Vs, self.subject.segment[self.sole_index], M,
                                                th, self.subject.twists, c, 0.0,
                                                p.floor_weight * len(contours),
                                                axes=(w_axes, q_axes))
                H += Hf
                g += gf
            if p.upright_weight > 0:
                Hu, gu = posemod.upright_terms(M, p.upright_weight)
                H += Hu
                g += gu
            if p.predicted_tilt_weight > 0 and root_prior is not None:
                # Toward the predicted pelvis axis (not while initializing or recovering).
                Hu, gu = posemod.upright_terms(M, p.predicted_tilt_weight, root_prior[:3, 2])
                H += Hu
                g += gu
            if p.tilt_weight > 0 and self.history:
                # Toward the last tracked frame's pelvis axis (none while initializing).
                Hu, gu = posemod.upright_terms(M, p.tilt_weight, self.history[-1][0][:3, 2])
                H += Hu
                g += gu
            if p.still_weight > 0 and self.stillness > 0 and self.history:
                Hs, gs = self._still_terms(H, M, th, c)
                H += Hs
                g += gs
            dx = posemod.solve_step(H, g, th, self.lower, self.upper, theta_prior,
                                    self._with_neutral(solve or p.solve, th))
            M, th = posemod.apply_step(M, th, dx, c)
            th = np.clip(th, self.lower, self.upper)
            if cloth is not None:
                cloth = self._carry(cloth, T, self._transforms(M, th))
            if record is not None:
                record.append(cost)
            step = max(np.abs(dx[:3]).max(), np.abs(dx[6:]).max(),
                       np.abs(dx[3:6]).max() * p.tolerance / p.translation_tolerance)
            if step < p.tolerance:
                converged = True
                break
        if p.ankle_neutral > 0 and fitted is not None:
            # Measured where this registration ended, the gate of the next one: at its
            # start a foot is often only misplaced, which the gate cannot tell from lost.
            self.feet_unseen = self._feet_unseen(fitted, contours)
        return M, th, cloth, it, converged, views

    def _feet_unseen(self, views, contours):
        """Return per foot (left, right) the fraction of its model contour the images lack.

        A model contour pixel of a foot counts as seen when an image contour pixel lies within
        ``foot_sigma_px`` (full resolution) of it; a foot with no model contour pixel in any
        view (hidden) is unseen (1.0).

        Returns
        -------
        (2,) float64 in [0, 1]
        """
        p = self.params
        near = p.scale * max(p.foot_sigma_px, 1.0)
        seen = np.zeros(2)
        total = np.zeros(2)
        for ci, (cam, cont) in contours.items():
            view = views.get(ci)
            if view is None or cont.grid is None or not len(view.contour):
                continue
            for k, seg in enumerate((kin.LEFT_FOOT, kin.RIGHT_FOOT)):
                on = view.segment == seg
                n = np.count_nonzero(on)
                if n:
                    d, _ = cont.grid.query(view.contour[on], max_distance=near)
                    seen[k] += np.count_nonzero(d <= near)
                    total[k] += n
        return 1.0 - seen / np.maximum(total, 1.0)

    def _still_terms(self, H, M, th, c):
        """Return ``(H, g)`` terms of the stillness prior toward the last tracked frame.

        Each parameter's weight is ``still_weight * stillness`` times its diagonal entry of
        the normal equations ``H`` built so far (silhouette pairs, floor and tilt terms: a
        prior as strong as that many times the evidence held on it, whatever the number of
        pairs or cameras).  The root's
        target increment is the rotation ``R_last R^T`` (world frame, about the centre ``c``)
        and the move of ``c`` to the last frame's centre.

        Parameters
        ----------
        H : (N_PARAMS, N_PARAMS) float64
        M : (4, 4) float64
            Current root pose.
        th : (N_JOINTS,) float64
        c : (3,) float64
            Centre of the root's rotation (``pose.root_center``).
        """
        M0, th0 = self.history[-1]
        w = self.params.still_weight * self.stillness * np.diag(H)
        target = np.concatenate([
            kin.log_rotation(M0[:3, :3] @ M[:3, :3].T),
            posemod.root_center(self.subject, M0) - c,
            th0 - th])
        return np.diag(w), w * target

    def _with_neutral(self, solve, th):
        """Return ``solve`` with the priors toward 0 for the current joint angles.

        Hip rotation: weight ``hip_rotation_neutral``, faded as
        ``exp(-(knee / hip_rotation_knee_deg)^2)`` if that scale is > 0; a knee below 0:
        ``knee_extension_weight``; an ankle: ``ankle_neutral`` times the square of its foot's
        :attr:`feet_unseen` (see :class:`TrackerParams`).
        """
        p = self.params
        if (p.hip_rotation_neutral <= 0 and p.knee_extension_weight <= 0
                and p.ankle_neutral <= 0):
            return solve
        gate = np.ones(2)
        if p.hip_rotation_knee_deg > 0:
            gate = np.exp(-(th[self._knee] / math.radians(p.hip_rotation_knee_deg)) ** 2)
        nw = np.zeros(kin.N_JOINTS)
        nw[self._hip_rot] = p.hip_rotation_neutral * gate
        nw[self._ankle] = p.ankle_neutral * self.feet_unseen ** 2
        if p.knee_extension_weight > 0:
            nw[self._knee] = np.where(th[self._knee] < 0.0, p.knee_extension_weight, 0.0)
        return dataclasses.replace(solve, neutral_weight=nw)

    def _iou(self, view, cont):
        a = view.mask > 0
        b = cont.mask > 0
        u = np.count_nonzero(a | b)
        return np.count_nonzero(a & b) / u if u else 0.0

    def _wind_images(self, M, th, contours):
        """Return per camera (image silhouette, body mask) at the wind scale."""
        scale = self.params.wind_scale
        V, F, S = self.posed_model(M, th, None)
        out = {}
        for ci, (cam, cont) in contours.items():
            body = project_model(cam, V, F, S, scale, with_contour=False).mask > 0
            h, w = body.shape
            image = cv2.resize(cont.mask, (w, h), interpolation=cv2.INTER_AREA) >= 128
            out[ci] = (cam, image, body)
        return out

    def _mismatch(self, images, cloth):
        """Return the silhouette mismatch (XOR pixel count summed over cameras)."""
        scale = self.params.wind_scale
        total = 0
        for ci, (cam, image, body) in images.items():
            model = body
            if cloth is not None and len(cloth.vertices):
                model = body | (project_model(cam, cloth.vertices, cloth.faces, cloth.segment,
                                              scale, with_contour=False).mask > 0)
            total += np.count_nonzero(model ^ image)
        return total

    def _drape(self, M, th, cloth, contours, with_wind=True):
        """Drape the garment at the pose and choose the wind by sampling; return cloth, wind."""
        p = self.params
        T = self._transforms(M, th)
        self.body_surface.update(T)
        wind = self.wind
        # Cold drape per pass by default: deterministic, no hysteresis from earlier frames.
        previous = cloth if p.warm_drape else None
        cloth = self.garment.drape(T, self.body_surface, previous=previous, wind=None,
                                   iterations=p.drape_iterations)
        if p.wind_samples <= 0 or not with_wind:
            if wind is not None and wind.force > 0:
                cloth = self.wind_api.apply_wind(cloth, wind, self.body_surface)
            return cloth, wind
        images = self._wind_images(M, th, contours)
        best = (self._mismatch(images, cloth), cloth, None)
        candidates = list(self.wind_api.wind_samples(n_directions=p.wind_samples,
                                                     forces=tuple(p.wind_forces), calm=False))
        if wind is not None and wind.force > 0:
            candidates = [wind] + candidates
        for cand in candidates:
            state = self.wind_api.apply_wind(cloth, cand, self.body_surface)
            score = self._mismatch(images, state)
            if score < best[0]:
                best = (score, state, cand)
        return best[1], best[2]

    # ------------------------------------------------------------------ frames
    def _prediction(self):
        M, th = self.history[-1]
        if len(self.history) < 2 or self.params.prediction_damping <= 0:
            return M.copy(), th.copy()
        M0, th0 = self.history[-2]
        a = self.params.prediction_damping
        thp = np.clip(th + a * (th - th0), self.lower, self.upper)
        r = kin.log_rotation(M[:3, :3] @ M0[:3, :3].T) * a
        pel = np.asarray(self.subject.joints['pelvis'])
        c = M[:3, :3] @ pel + M[:3, 3]
        c0 = M0[:3, :3] @ pel + M0[:3, 3]
        R = kin.rodrigues(r, 1.0) @ M[:3, :3]
        cp = c + a * (c - c0)
        return kin.pose_from_rt(R, cp - R @ pel), thp

    def _validate(self, silhouettes):
        """Return ({camera index: mask}, [defect reasons])."""
        good, bad = {}, []
        for ci, cam in enumerate(self.rig.cameras):
            mask = silhouettes.get(cam.name)
            if mask is None:
                continue
            mask = np.asarray(mask)
            if mask.shape != (cam.height, cam.width):
                bad.append(f'{cam.name}: silhouette {mask.shape[1]}x{mask.shape[0]}, expected '
                           f'{cam.width}x{cam.height}')
                continue
            if not np.any(mask):
                bad.append(f'{cam.name}: empty silhouette')
                continue
            good[ci] = mask
        return good, bad

    def track(self, silhouettes, stamp_ns=0, images=None, params=None, start=None):
        """Track one frame.

        Parameters
        ----------
        silhouettes : dict
            Camera name -> (h, w) uint8 mask (nonzero = person) or None (camera missing).
        stamp_ns : int
        images : dict, optional
            Camera name -> (h, w, 3) RGB or (h, w) mono uint8 image of this frame.  Used only
            to start the track (``init_from_images``): the standing-start pose is then found
            from the images and this frame's silhouettes are not needed.
        params : TrackerParams, optional
            Used for this call instead of :attr:`params` (a cheaper trial registration).
        start : tuple (M_root (4, 4), theta (N_JOINTS,)), optional
            Register from this pose instead of the motion prediction (and pull the joints
            toward it); ignored before the track has started.

        Returns
        -------
        FrameResult
            Always with a finite pose (the best estimate); doubt or failure in ``outcome``.
        """
        if params is None:
            return self._track(silhouettes, stamp_ns, images, start)
        saved, self.params = self.params, params
        try:
            return self._track(silhouettes, stamp_ns, images, start)
        finally:
            self.params = saved

    def _track(self, silhouettes, stamp_ns, images, start=None):
        """:meth:`track` with :attr:`params`."""
        t0 = time.perf_counter()
        p = self.params
        timings = {}
        masks, bad = self._validate(silhouettes)
        reasons = list(bad)
        index = self.frame_index
        self.frame_index += 1
        if (images and p.init_from_images and not self.initialized and self.initial is None
                and any(v is not None for v in images.values())):
            res = self._initialize_from_images(images, stamp_ns, index, t0, reasons)
            if res is not None:
                return res
        contours = {ci: (self.rig.cameras[ci], image_contour(self.rig.cameras[ci], m, p.scale))
                    for ci, m in masks.items()}
        timings['contours'] = time.perf_counter() - t0
        if not contours:
            return self._no_track(stamp_ns, index, t0, 'no usable camera silhouette'
                                  + (': ' + '; '.join(reasons) if reasons else ''))
        outcome = OUTCOME_OK
        cloth = self.cloth
        total_iter = 0
        was_tracking = self.initialized
        if not self.initialized:
            # A person's silhouette never fills its bounding box: a box-like mask (e.g. a
            # segmentation still at its initial rectangle) must not place the standing start.
            boxy = [ci for ci, (cam, cont) in contours.items()
                    if _box_fill(cont.mask) > p.init_max_box_fill]
            if len(contours) - len(boxy) < 2:
                return self._no_track(stamp_ns, index, t0, 'initialization deferred: '
                                      f'{len(boxy)} of {len(contours)} silhouettes fill '
                                      'their bounding box (not a person)')
            for ci in boxy:
                reasons.append(f'{self.rig.cameras[ci].name}: box-like silhouette, not used '
                               'for initialization')
                contours.pop(ci)
                masks.pop(ci)
            t1 = time.perf_counter()
            M, th, cloth, ok = self._initialize({self.rig.cameras[ci].name: m
                                                 for ci, m in masks.items()}, contours)
            timings['init'] = time.perf_counter() - t1
            if not ok:
                return self._no_track(stamp_ns, index, t0, 'initialization failed: no visual '
                                      'hull from the silhouettes')
            theta_prior = root_prior = None
            total_iter += p.first_iterations
            reasons.append('initialized from the standing start' if self.initial is None
                           else 'initialized from the given pose')
            outcome = OUTCOME_REINITIALIZED if index > 0 else OUTCOME_OK
        else:
            if start is None:
                M, th = self._prediction()
            else:
                M = np.array(start[0], dtype=np.float64)
                th = np.clip(np.asarray(start[1], dtype=np.float64), self.lower, self.upper)
            theta_prior = th.copy()
            root_prior = M.copy()
            if cloth is not None:
                cloth = self._carry(cloth, self._transforms(*self.history[-1]),
                                    self._transforms(M, th))
        # Drop cameras whose silhouette disagrees with the prediction while the others agree.
        dropped = []
        if len(contours) >= 3:
            V, F, S = self.posed_model(M, th, cloth)
            ious = {ci: self._iou(project_model(cam, V, F, S, p.scale, with_contour=False),
                                  cont) for ci, (cam, cont) in contours.items()}
            med = float(posemod.median(list(ious.values())))
            if med > 2 * p.camera_outlier_iou:
                for ci, v in ious.items():
                    if v < p.camera_outlier_iou and len(contours) - len(dropped) > 2:
                        dropped.append(ci)
            elif med < p.lost_iou and self.initialized:
                reasons.append(f'prediction far off (median IoU {med:.2f})')
        for ci in dropped:
            reasons.append(f'{self.rig.cameras[ci].name}: silhouette outlier, dropped')
            contours.pop(ci)
        t1 = time.perf_counter()
        fit = self._solve_frame(M, th, cloth, contours, theta_prior, timings,
                                root_prior=root_prior)
        if was_tracking:
            quality = self._quality(fit, contours)
            if quality[0] < p.lost_iou or quality[1] > p.lost_residual_px:
                t2 = time.perf_counter()
                better = self._recover(fit, quality, contours, timings)
                timings['recover'] = time.perf_counter() - t2
                if better is not None:
                    fit, label, quality2 = better
                    outcome = OUTCOME_REINITIALIZED
                    reasons.append(f'track lost (median IoU {quality[0]:.2f}, residual '
                                   f'{quality[1]:.1f} px): re-initialized from {label} '
                                   f'(IoU {quality2[0]:.2f}, residual {quality2[1]:.1f} px)')
                else:
                    outcome = OUTCOME_DOUBTFUL
                    reasons.append(f'track doubtful (median IoU {quality[0]:.2f}, residual '
                                   f'{quality[1]:.1f} px): no better hypothesis')
        M, th, cloth, total, converged, views = fit
        if cloth is not None:
            self.wind = cloth.wind
        total_iter += total
        timings['register'] = (time.perf_counter() - t1 - timings.get('drape', 0.0)
                               - timings.get('recover', 0.0))
        residual = [model_residual_px(views[ci], contours[ci][1], p.scale)
                    if ci in views else float('nan') for ci in contours]
        finite = [r for r in residual if math.isfinite(r)]
        if not converged and outcome == OUTCOME_OK:
            outcome = OUTCOME_DOUBTFUL
            reasons.append('not converged')
        if finite and np.mean(finite) > p.doubt_residual_px and outcome == OUTCOME_OK:
            outcome = OUTCOME_DOUBTFUL
            reasons.append(f'mean contour residual {np.mean(finite):.1f} px')
        if (dropped or bad) and outcome == OUTCOME_OK:
            outcome = OUTCOME_DOUBTFUL
        if not (np.all(np.isfinite(M)) and np.all(np.isfinite(th))):
            return self._no_track(stamp_ns, index, t0, 'pose estimate not finite')
        if outcome == OUTCOME_REINITIALIZED:
            self.history = []          # no velocity across a re-initialization
        self.history = (self.history + [(M.copy(), th.copy())])[-3:]
        self.cloth = cloth
        timings['total'] = time.perf_counter() - t0
        res = FrameResult(stamp_ns=stamp_ns, frame_index=index, M_root=M, theta=th, cloth=cloth,
                          wind=self.wind, iterations=total_iter,
                          cameras=[self.rig.cameras[ci].name for ci in contours],
                          residual_px=residual, converged=converged, outcome=outcome,
                          reason='; '.join(reasons) if outcome != OUTCOME_OK or reasons else '',
                          dropped=[self.rig.cameras[ci].name for ci in dropped],
                          timings=timings)
        self.last = res
        return res

    def _solve_frame(self, M, th, cloth, contours, theta_prior, timings, n_iter=None,
                     root_prior=None):
        """Run the Fig. 5 passes (registration -> draping -> wind) from one starting pose.

        Returns
        -------
        M, th, cloth, iterations, converged, views
        """
        p = self.params
        n_iter = p.iterations if n_iter is None else n_iter
        total = 0
        converged = False
        views = {}
        n_pass = p.passes if self.garment is not None else 1
        for k in range(n_pass):
            M, th, cloth, it, converged, views = self._register(
                M, th, cloth, contours, n_iter, theta_prior, root_prior=root_prior)
            total += it
            if self.garment is not None:
                t2 = time.perf_counter()
                cloth, self.wind = self._drape(M, th, cloth, contours,
                                               with_wind=(k == n_pass - 1))
                timings['drape'] = timings.get('drape', 0.0) + time.perf_counter() - t2
        if self.garment is not None:
            # Final residuals with the draped cloth (one more correspondence pass).
            M, th, cloth, it, _, views = self._register(M, th, cloth, contours, 1, theta_prior,
                                                        root_prior=root_prior)
            total += it
        return M, th, cloth, total, converged, views

    def _quality(self, fit, contours):
        """Return ``(median IoU, median contour residual px)`` of a fit over the cameras."""
        views = fit[5]
        ious, res = [], []
        for ci, (cam, cont) in contours.items():
            if ci not in views:
                continue
            ious.append(self._iou(views[ci], cont))
            r = model_residual_px(views[ci], cont, self.params.scale)
            if math.isfinite(r):
                res.append(r)
        if not ious:
            return 0.0, float('inf')
        return (float(posemod.median(ious)),
                float(posemod.median(res)) if res else float('inf'))

    def _recover(self, fit, quality, contours, timings):
        """Try other starting poses after a lost frame; return the best fit if it is better.

        Hypotheses: the last tracked pose without the velocity prediction and the root placed
        afresh over the visual hull (with the last joint angles), each also with the heading
        turned by 180 degrees (a lower body is nearly front/back symmetric).  They are ranked
        like the initialization's headings: silhouette IoU plus the fraction of the projected
        feet inside the silhouettes.

        Returns
        -------
        (fit, label, quality) or None
        """
        p = self.params
        M0, th0 = self.history[-1]
        pel = np.asarray(self.subject.joints['pelvis'])
        masks = {self.rig.cameras[ci].name: cont.mask for ci, (cam, cont) in contours.items()}
        bases = [('the last pose', M0.copy())]
        if p.recover_from_hull:
            hull = initmod.visual_hull(self.rig, masks, self.subject, p.init)
            if len(hull):
                Mh = M0.copy()
                Mh[:2, 3] += np.median(hull[:, :2], axis=0) - (M0[:3, :3] @ pel + M0[:3, 3])[:2]
                bases.append(('the visual hull', Mh))
        starts = []
        for label, M in bases:
            starts.append((label, M))
            c = M[:3, :3] @ pel + M[:3, 3]
            flip = np.eye(4)
            flip[:3, :3] = kin.rodrigues((0.0, 0.0, 1.0), math.pi)
            flip[:3, 3] = c - flip[:3, :3] @ c
            starts.append((label + ' turned by 180 deg', flip @ M))
        # Front and back look alike in silhouettes: the feet decide, as at initialization.
        scorer = initmod.SilhouetteScorer(self.rig, self.subject, masks, p.init.scale)

        def score(f):
            iou, feet = scorer.score(f[0], f[1])
            return iou + p.init.feet_weight * feet

        best = (score(fit), fit, None, quality)
        for label, M in starts:
            cloth = self._initial_cloth(M, th0, contours)
            cand = self._solve_frame(M, th0.copy(), cloth, contours, None, timings,
                                     n_iter=p.first_iterations)
            sc = score(cand)
            if sc > best[0] + 1e-3:
                best = (sc, cand, label, self._quality(cand, contours))
        if best[2] is None:
            return None
        return best[1], best[2], best[3]

    def _initialize(self, masks_by_name, contours):
        p = self.params
        if self.initial is not None:
            M, th = self.initial
            cloth = self._initial_cloth(M, th, contours)
            M, th, cloth, _, _, _ = self._register(M.copy(), th.copy(), cloth, contours,
                                                   p.first_iterations, None)
            return M, th, cloth, True

        # The standing start is the rest pose: a strong prior keeps the joints near zero while
        # the root is registered (bad first silhouettes cannot bend the legs).
        solve = dataclasses.replace(p.solve, prior_weight=p.init_prior_weight)

        def refine(M, th):
            cloth = self._initial_cloth(M, th, contours)
            M, th, _, _, _, _ = self._register(M, th, cloth, contours, p.first_iterations,
                                               np.zeros(kin.N_JOINTS), solve=solve)
            return M, th

        M, th, info = initmod.initialize(self.rig, self.subject, masks_by_name, refine, p.init)
        self.init_info = info
        if M is None:
            return None, None, None, False
        cloth = self._initial_cloth(M, th, contours)
        return M, th, cloth, True

    def _initial_cloth(self, M, th, contours):
        if self.garment is None:
            return None
        T = self._transforms(M, th)
        self.body_surface.update(T)
        # A cold drape (from the horizontal start, the full iteration count): a warm start
        # from the horizontal state would leave the strings sticking out.
        return self.garment.drape(T, self.body_surface, previous=None, wind=None)

    def _initialize_from_images(self, images, stamp_ns, index, t0, reasons):
        """Start the track from the camera images (region-based, paper section 4 energy).

        The standing-start pose maximizing the two-region energy of the projected model is
        taken as this frame's estimate; the next frame registers from it against silhouettes
        that the segmentation has by then extracted with this pose's shape prior.
        Returns None (fall back to the silhouettes) when no pose is found.
        """
        from . import region_init
        try:
            if getattr(self, '_region_model', None) is None:
                self._region_model = region_init.RegionModel(self.full_subject)
            found = region_init.initialize_from_images(self.rig, self.full_subject, images,
                                                       model=self._region_model)
        except ValueError as e:
            reasons.append(f'image initialization failed: {e}')
            return None
        M, th = found.initial
        th = np.clip(th, self.lower, self.upper)
        if not (np.all(np.isfinite(M)) and np.all(np.isfinite(th))):
            return None
        cloth = self._initial_cloth(M, th, {})
        self.history = [(M.copy(), th.copy())]
        self.cloth = cloth
        reason = '; '.join(reasons + [
            f'initialized from the camera images (region-based, heading margin '
            f'{found.heading_margin:.0f})'])
        used = [c.name for c in self.rig.cameras if images.get(c.name) is not None]
        res = FrameResult(stamp_ns=stamp_ns, frame_index=index, M_root=M.copy(),
                          theta=th.copy(), cloth=cloth, wind=self.wind, converged=True,
                          outcome=OUTCOME_REINITIALIZED if index > 0 else OUTCOME_OK,
                          reason=reason, cameras=used, residual_px=[math.nan] * len(used),
                          timings={'init': found.time, 'total': time.perf_counter() - t0})
        self.last = res
        return res

    def _no_track(self, stamp_ns, index, t0, reason):
        """Return a FrameResult holding the best previous estimate (or the rest pose)."""
        if self.history:
            M, th = self.history[-1]
            outcome = OUTCOME_FAILED
        else:
            M = initmod.rest_root(self.subject, 0.0, 0.0, 0.0)
            th = np.zeros(kin.N_JOINTS)
            outcome = OUTCOME_FAILED
        if reason.startswith('no usable') or 'silhouette' in reason:
            self.defects += 1
            outcome = OUTCOME_DEFECT
        res = FrameResult(stamp_ns=stamp_ns, frame_index=index, M_root=M.copy(),
                          theta=th.copy(), cloth=self.cloth, wind=self.wind, outcome=outcome,
                          reason=reason, timings={'total': time.perf_counter() - t0})
        self.last = res
        return res

    def predict_priors(self, scale=1.0):
        """Return the model silhouette predicted for the next frame per camera.

        Returns
        -------
        dict
            Camera name -> (h, w) uint8 (255 inside), full resolution unless ``scale``; empty
            before the first tracked frame.
        """
        if not self.history:
            return {}
        M, th = self._prediction()
        cloth = self.cloth
        if cloth is not None:
            cloth = self._carry(cloth, self._transforms(*self.history[-1]),
                                self._transforms(M, th))
        V, F, S = self.posed_model(M, th, cloth)
        out = {}
        for cam in self.rig.cameras:
            out[cam.name] = project_model(cam, V, F, S, scale, with_contour=False).mask
        return out
