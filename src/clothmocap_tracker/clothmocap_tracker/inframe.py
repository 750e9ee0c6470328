"""The paper's Fig. 5 loop within one frame: segmentation <-> registration until steady.

Fig. 5 of the paper iterates, per frame, silhouette extraction (pose constant), registration of
legs and cloth (segmentation constant), draping and wind.  The node graph segments each frame
once, against the shape prior the tracker *predicted* from the previous frame; once the subject
moves, that segmentation follows the lagging prediction and the track drifts (measured with
``bench/fig5_rounds.py``: first 40 frames of shorts_walking, knee RMS 25.5 deg with one round,
1.9 deg with three).  :class:`InFrameLoop` adds the missing rounds: after a registration it
rasterizes the model at the *current* estimate, segments the same images again with that shape
prior and registers again from the state the tracker had before the frame.

Pure module (no rclpy); the tracker node and the benchmarks share it.
"""

import collections
import dataclasses
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from clothmocap_core import kinematics as kin

from .projection import project_model


class InFrameLoop:
    """Refine each frame by re-segmenting with the model at the current estimate.

    Parameters
    ----------
    tracker : clothmocap_tracker.tracker.Tracker
    rounds : int
        Extra segmentation + registration rounds per frame (0: the plain single pass).
    prior_lambda : float
        Shape prior weight of the refinement segmentations; the prior is then the model at the
        current estimate, so it can be trusted more than the prediction of the first round.
    seg_params : clothmocap_segmentation.levelset.LevelSetParams or None
        The other parameters of the refinement segmentations (None: the defaults).
    workers : int
        Threads that rasterize the priors and segment the cameras of a round side by side
        (1: one after the other).  The level set's compiled kernels, OpenCV and the
        rasterizer release the GIL, so on a multi-core machine the cameras run in parallel;
        the results do not depend on this number.
    trial_passes : int or None
        Registration -> draping passes (``TrackerParams.passes``) of each round's trial
        registration, whose estimate only places the shape prior of the round's segmentations
        (the wind is chosen in its last pass as usual); None or 0: the tracker's own.  The
        final registration of the frame always runs the tracker's ``passes``.  1 (the default
        since session 11) makes the tracker about 11 % faster (``bench/ab_speed.py``) with
        the suite's accuracy unchanged within its spread (README).  With ``steady_deg`` > 0
        a trial registration may become the frame's result, so the trials then run the
        tracker's own passes whatever this says.
    steady_deg, steady_mm : float
        "Until steady" (Fig. 5): when a round's registration moves no joint angle and no
        axis of the root by more than ``steady_deg`` and the root by at most ``steady_mm``
        from the previous round's, its silhouettes already agree with the model, and that
        registration is the frame's result (the remaining rounds are skipped); the trial
        registrations are then full ones (the tracker's passes and wind search).  0 = always
        every round.
    trial_wind : bool
        Whether the trial registrations search the wind too (``TrackerParams.wind_samples``
        candidates each).  False (the default): they drape with the wind the tracker already
        has (the previous frame's) and only the frame's final registration searches it, which
        makes the tracker 2-5 % faster (``bench/ab_speed.py``) with the suite's accuracy
        unchanged (README).  With ``steady_deg`` > 0 a trial registration may become the
        frame's result, so the trials then search the wind whatever this says.
    """

    #: Default of ``trial_wind`` (and of the tracker node's ``refine_trial_wind``).
    TRIAL_WIND = False
    #: Default of ``trial_passes`` (and of the tracker node's ``refine_trial_passes``).
    TRIAL_PASSES = 1

    def __init__(self, tracker, rounds=2, prior_lambda=0.2, seg_params=None, workers=2,
                 trial_passes=TRIAL_PASSES, steady_deg=0.0, steady_mm=10.0,
                 trial_wind=TRIAL_WIND):
        self.tracker = tracker
        self.seg_params = seg_params
        self.rounds = int(rounds)
        self.prior_lambda = float(prior_lambda)
        self.workers = max(1, int(workers))
        self.trial_passes = max(1, int(trial_passes)) if trial_passes else None
        self.steady_deg = float(steady_deg)
        self.steady_mm = float(steady_mm)
        self.trial_wind = bool(trial_wind)
        #: Rounds registered for each of the last 1000 frames (the last one included), for
        #: diagnostics (bounded: a live tracker runs for days).
        self.rounds_done = collections.deque(maxlen=1000)
        self.segmenters = {}
        self._pool = None

    def _map(self, fn, items):
        """Return ``[fn(*item) for item in items]``, on the worker threads if there are any."""
        if self.workers <= 1 or len(items) <= 1:
            return [fn(*item) for item in items]
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.workers, thread_name_prefix='inframe')
        return list(self._pool.map(lambda item: fn(*item), items))

    def close(self):
        """Stop the worker threads (they are started again if needed)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _segmenter(self, cam):
        seg = self.segmenters.get(cam.name)
        if seg is None:
            from clothmocap_segmentation.levelset import LevelSetParams, Segmenter
            params = dataclasses.replace(self.seg_params or LevelSetParams(),
                                         prior_lambda=self.prior_lambda)
            seg = self.segmenters[cam.name] = Segmenter(cam.width, cam.height, params)
        return seg

    def current_priors(self, result):
        """Return the model silhouette at ``result``'s estimate per camera, (h, w) uint8."""
        tr = self.tracker
        V, F, S = tr.posed_model(result.M_root, result.theta, result.cloth)
        cams = tr.rig.cameras
        masks = self._map(lambda c: project_model(c, V, F, S, 1.0, with_contour=False).mask,
                          [(c,) for c in cams])
        return {c.name: m for c, m in zip(cams, masks)}

    def _segment(self, cam, image, prior):
        try:
            return self._segmenter(cam).segment(image, prior)
        except ValueError:
            return None

    def track(self, silhouettes, stamp_ns, images=None):
        """Track one frame with ``rounds`` refinement rounds.

        Parameters
        ----------
        silhouettes : dict
            Camera name -> (h, w) uint8 mask from the first segmentation (or None).
        stamp_ns : int
        images : dict, optional
            Camera name -> (h, w, 3) RGB or (h, w) mono uint8 image of this frame.  Without
            images (or before the track has started) this is a plain :meth:`Tracker.track`.

        Returns
        -------
        FrameResult
            Of the last round; ``silhouettes`` of the last round in ``refined``.
        """
        tr = self.tracker
        if not tr.initialized or self.rounds <= 0 or not images:
            return tr.track(silhouettes, stamp_ns, images=None if tr.initialized else images)
        masks = dict(silhouettes)
        trial = self.trial_params()
        prev = None
        for r in range(self.rounds):
            state = tr.state()
            res = tr.track(masks, stamp_ns, params=trial)
            if trial is None and prev is not None and self._steady(prev, res):
                self.rounds_done.append(r + 1)
                res.refined = masks
                return res          # the tracker keeps this registration's state
            prev = res
            priors = self.current_priors(res)
            tr.restore(state)
            # A camera missing, rejected or faulted (empty mask) is not segmented again.
            jobs = [(cam, images[cam.name], priors[cam.name]) for cam in tr.rig.cameras
                    if images.get(cam.name) is not None and masks.get(cam.name) is not None
                    and masks[cam.name].any()]
            for (cam, *_), mask in zip(jobs, self._map(self._segment, jobs)):
                masks[cam.name] = mask
        res = tr.track(masks, stamp_ns)
        self.rounds_done.append(self.rounds + 1)
        res.refined = masks
        return res

    def trial_params(self):
        """Return the TrackerParams of the trial registrations, or None if the tracker's own."""
        if self.steady_deg > 0:
            return None     # a trial may become the frame's result: a full registration
        tr = self.tracker
        changes = {}
        if self.trial_passes is not None and self.trial_passes != tr.params.passes:
            changes['passes'] = self.trial_passes
        if not self.trial_wind and tr.garment is not None and tr.params.wind_samples > 0:
            changes['wind_samples'] = 0
        return dataclasses.replace(tr.params, **changes) if changes else None

    def _steady(self, a, b):
        """Whether registrations ``a`` and ``b`` (FrameResult) agree within the thresholds."""
        if self.steady_deg <= 0:
            return False
        lim = np.radians(self.steady_deg)
        if np.max(np.abs(np.asarray(b.theta) - np.asarray(a.theta))) > lim:
            return False
        Ma, Mb = np.asarray(a.M_root), np.asarray(b.M_root)
        turn = np.linalg.norm(kin.log_rotation(Ma[:3, :3].T @ Mb[:3, :3]))
        shift = np.linalg.norm(Mb[:3, 3] - Ma[:3, 3])
        return bool(turn <= lim and shift <= 1e-3 * self.steady_mm)
