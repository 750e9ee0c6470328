"""The paper's Fig. 5 loop within one frame: segmentation <-> registration until steady.

Fig. 5 of the paper iterates, per frame, silhouette extraction (pose constant), registration of
legs and cloth (segmentation constant), draping and wind.  The node graph segments each frame
once, against the shape prior the tracker *predicted* from the previous frame; once the subject
moves, that segmentation follows the lagging prediction and the track drifts (measured with
``bench/fig5_rounds.py``: first 40 frames of shorts_walking, knee RMS 25.5 deg with one round,
1.9 deg with three).  :class:`InFrameLoop` adds the missing rounds: after a registration it
rasterizes the model at the *current* estimate, segments the same images again with that shape
prior and registers again from the state the tracker had before the frame.

A leg faster than the prediction defeats the rounds: the first segmentation keeps the lagging
model's shank (its prior), the registration confirms it and so does every later round.  The
data term of the segmentation (colour densities and background model, without the prior)
still tells: at frame 50 of skirt_knee_pulling the stuck fit overlaps the refined silhouettes
better than the true pose (IoU 0.865 vs 0.821) while the data term summed over the model's
pixels prefers the true pose by 17 %.  So when the first registration leaves an unusual share
of that evidence outside the model, each leg is registered again from a lifted and a lowered
start and the start the images prefer is kept (:meth:`InFrameLoop._leg_search`).

Pure module (no rclpy); the tracker node and the benchmarks share it.
"""

import collections
import dataclasses
from concurrent.futures import ThreadPoolExecutor
import time

import cv2
import numpy as np

from clothmocap_core import kinematics as kin

from .pose import median
from .projection import project_model
from .tracker import OUTCOME_DEFECT, OUTCOME_FAILED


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
    processes : int
        Worker processes that hold the refinement segmenters instead of this process
        (:mod:`.segprocs`; 0: on the ``workers`` threads here).  The segmentations of a round
        then run side by side without sharing the GIL, and their deferred updates do not
        slow the registration; the silhouettes are the same bit for bit.  If the processes
        cannot be started or one fails, the loop segments here again (with fresh segmenters)
        and says why in ``process_error``.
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
    leg_search : bool
        Whether a frame whose first registration leaves much of the image's foreground
        unexplained is registered again from other poses of each leg, scored by the images'
        own evidence (:meth:`_leg_search`).  A leg that moves faster than the prediction
        (a knee pulled up by 10 deg per frame) leaves the shape prior behind; the
        segmentation then keeps the lagging model's shank and the registration confirms it,
        so the silhouettes cannot tell the lifted leg from the stuck one, but the data term
        of the segmentation (colour densities and background model, no prior) can.
    leg_offsets_deg : tuple of (float, float)
        The hypotheses' changes of (hip flexion, knee flexion) of one leg, degrees.
    leg_trigger : float
        The search runs when the fraction of the positive data term outside the model
        exceeds both ``leg_trigger`` times its median over the last frames and
        ``leg_floor``.
    leg_floor : float
        The trigger's lower bound on that fraction.
    leg_margin : float
        A hypothesis replaces the registration when its region score (the data term summed
        over the model's pixels) exceeds the registration's by this fraction.
    skip_fraction : float
        A later round does not segment a camera again whose prior differs from the one it
        was last segmented with in this frame by fewer pixels than this fraction of the
        prior's area: the same image against (nearly) the same prior gives (nearly) the same
        silhouette, which is kept.  In shorts_walking the second round's priors differ from
        the first's by a median 80 px of about 7,000 (1.1 %), its silhouettes from the first
        round's by 58 px.  0 (the default): every round segments every camera.  At 0.008 the
        tracker skips 1-79 % of the second round's segmentations (shorts_walking: 6 % faster),
        but the untuned and real skirts lose up to 0.4 deg (README), so it is off.
    still_level : float
        Stillness (:meth:`stillness`): a pixel near the person changed if its grey level
        differs from the last frame's (exposure gain removed) by more than this, or by five
        times the image noise measured away from the person if that is more.
    still_low, still_high : float
        The frame is still (``Tracker.stillness`` 1) if the changed pixels near the person
        are at most ``still_low`` of the person's area in every camera, moving (0) from
        ``still_high`` in any camera on, linear in between.  Standing still, the studio and
        real sequences' standing starts show 0.000-0.008; from 0.2 deg per frame of joint
        motion on 0.004-0.03.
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

    #: Default of ``leg_search`` (and of the tracker node's ``refine_leg_search``).
    LEG_SEARCH = True
    #: Default of ``skip_fraction`` (and of the tracker node's ``refine_skip_fraction``).
    SKIP_FRACTION = 0.0
    #: Default of ``processes`` (and of the tracker node's ``refine_processes``).
    PROCESSES = 2
    #: Stride of the data-term maps on the segmentation's working image.
    SCORE_STEP = 4

    def __init__(self, tracker, rounds=2, prior_lambda=0.2, seg_params=None, workers=2,
                 trial_passes=TRIAL_PASSES, steady_deg=0.0, steady_mm=10.0,
                 trial_wind=TRIAL_WIND, leg_search=LEG_SEARCH,
                 leg_offsets_deg=((25.0, 30.0), (-25.0, -30.0)), leg_trigger=1.5,
                 leg_floor=0.03, leg_margin=0.01, skip_fraction=SKIP_FRACTION,
                 processes=PROCESSES, still_level=20.0, still_low=0.004, still_high=0.012):
        self.tracker = tracker
        self.still_level = float(still_level)
        self.still_low = float(still_low)
        self.still_high = max(float(still_high), self.still_low + 1e-9)
        self._still_last = {}       # camera name -> (grey image, person mask), every 2nd px
        self.skip_fraction = float(skip_fraction)
        #: Camera segmentations skipped because their prior had not moved (diagnostics).
        self.skipped = 0
        self.seg_params = seg_params
        self.rounds = int(rounds)
        self.prior_lambda = float(prior_lambda)
        self.workers = max(1, int(workers))
        self.trial_passes = max(1, int(trial_passes)) if trial_passes else None
        self.steady_deg = float(steady_deg)
        self.steady_mm = float(steady_mm)
        self.trial_wind = bool(trial_wind)
        self.leg_search = bool(leg_search)
        self.leg_offsets = [tuple(np.radians(o)) for o in leg_offsets_deg]
        self.leg_trigger = float(leg_trigger)
        self.leg_floor = float(leg_floor)
        self.leg_margin = float(leg_margin)
        #: Unexplained fraction of the data term after the last frames' first registration.
        self.unexplained = collections.deque(maxlen=10)
        #: Frames whose legs were searched and frames whose registration a leg hypothesis
        #: replaced, counted (diagnostics), and the indices of the last 1000 replaced.
        self.leg_counts = {'searched': 0, 'replaced': 0}
        self.leg_replaced = collections.deque(maxlen=1000)
        #: Rounds registered for each of the last 1000 frames (the last one included), for
        #: diagnostics (bounded: a live tracker runs for days).
        self.rounds_done = collections.deque(maxlen=1000)
        self.segmenters = {}
        self._pool = None
        self._pending_maps = None
        #: Why the worker processes are not (or no longer) used, or None.
        self.process_error = None
        self._procs = None
        if int(processes) > 0:
            self._start_processes(int(processes))

    def _refine_params(self):
        from clothmocap_segmentation.levelset import LevelSetParams
        return dataclasses.replace(self.seg_params or LevelSetParams(),
                                   prior_lambda=self.prior_lambda)

    def _start_processes(self, n):
        from . import segprocs
        if not segprocs.available():
            self.process_error = 'worker processes need os.memfd_create (Linux)'
            return
        cams = [(c.name, c.width, c.height) for c in self.tracker.rig.cameras]
        try:
            self._procs = segprocs.SegmenterProcesses(cams, self._refine_params(), n)
        except OSError as err:
            self.process_error = f'could not start the refinement segmenter processes: {err}'

    def _lost_processes(self, err):
        """Segment in this process from now on (after a worker failed with ``err``)."""
        self.process_error = (f'{err}; the refinement rounds segment in the tracker process '
                              'from now on')
        procs, self._procs = self._procs, None
        procs.close()

    def _workers(self):
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.workers, thread_name_prefix='inframe')
        return self._pool

    def _map(self, fn, items):
        """Return ``[fn(*item) for item in items]``, on the worker threads if there are any."""
        if self.workers <= 1 or len(items) <= 1:
            return [fn(*item) for item in items]
        return list(self._workers().map(lambda item: fn(*item), items))

    def close(self):
        """Stop the worker threads (started again if needed) and processes (for good)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        if self._procs is not None:
            procs, self._procs = self._procs, None
            procs.close()
            self.process_error = 'closed'

    def _segmenter(self, cam):
        seg = self.segmenters.get(cam.name)
        if seg is None:
            from clothmocap_segmentation.levelset import Segmenter
            seg = self.segmenters[cam.name] = Segmenter(cam.width, cam.height,
                                                        self._refine_params())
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

    def _segment_all(self, jobs):
        """Return the masks of ``(cam, image, prior)`` jobs (None: input rejected)."""
        if self._procs is not None:
            from .segprocs import WorkerError
            try:
                return self._procs.segment([(c.name, im, pr) for c, im, pr in jobs])
            except WorkerError as err:
                self._lost_processes(err)
        return self._map(self._segment, jobs)

    def _submit_data_terms(self, images):
        """Start :meth:`data_term_maps` beside the first registration; return its result().

        Returns None where there is nothing to run it on (one thread, no processes).
        """
        if self._procs is not None:
            from .segprocs import WorkerError
            try:
                result = self._procs.submit_data_terms(images, self.SCORE_STEP)
            except WorkerError as err:
                self._lost_processes(err)
            else:
                def maps():
                    try:
                        return result()
                    except WorkerError as err:
                        self._lost_processes(err)
                        return self.data_term_maps(images)
                return maps
        if self.workers > 1:
            future = self._workers().submit(self.data_term_maps, images)
            self._pending_maps = future
            return future.result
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
        still = 0.0
        if tr.params.still_weight > 0:      # (measured only for the prior it gates)
            still = self.stillness(images or {}, silhouettes)
        tr.stillness = still if tr.initialized else 0.0
        try:
            return self._track(silhouettes, stamp_ns, images)
        finally:
            tr.stillness = 0.0      # a later Tracker.track of its own is not this frame's

    def _track(self, silhouettes, stamp_ns, images):
        """:meth:`track` once the stillness is set."""
        tr = self.tracker
        if not tr.initialized or self.rounds <= 0 or not images:
            return tr.track(silhouettes, stamp_ns, images=None if tr.initialized else images)
        masks = dict(silhouettes)
        if self._procs is not None:
            self._procs.new_frame()
        self._pending_maps = None
        # The data terms need only the images: on a worker while the first registration runs
        # here.
        maps = self._submit_data_terms(images) if self.leg_search else None
        try:
            return self._rounds(masks, stamp_ns, images, maps)
        finally:
            future, self._pending_maps = self._pending_maps, None
            if future is not None and not future.done():
                future.cancel() or future.exception()   # never left running into the next frame

    def _rounds(self, masks, stamp_ns, images, maps):
        """The rounds of :meth:`track` (``maps``: a Future of the data terms, or None)."""
        tr = self.tracker
        trial = self.trial_params()
        prev = None
        hint = None                 # (start pose, label) of a leg hypothesis
        searched = 0.0
        used = {}                   # camera name -> prior of its last segmentation
        for r in range(self.rounds):
            state = tr.state()
            res = tr.track(masks, stamp_ns, params=trial, start=hint and hint[0])
            if trial is None and prev is not None and self._steady(prev, res):
                self.rounds_done.append(r + 1)
                res.refined = masks
                return self._noted(res, hint, searched)   # the tracker keeps this state
            if r == 0 and self.leg_search:
                t0 = time.perf_counter()
                maps = self.data_term_maps(images) if maps is None else maps()
                # A camera without a usable silhouette (missing, rejected, faulted: a dark
                # image) has no data term worth scoring a leg by either.
                maps = {n: m for n, m in maps.items()
                        if masks.get(n) is not None and masks[n].any()}
                found = self._leg_search(res, masks, maps, state, trial)
                searched = time.perf_counter() - t0
                if found is not None:
                    res, label = found
                    hint = ((res.M_root, res.theta), label)
                    self.leg_counts['replaced'] += 1
                    self.leg_replaced.append(res.frame_index)
            prev = res
            priors = self.current_priors(res)
            tr.restore(state)
            # A camera missing, rejected or faulted (empty mask) is not segmented again, nor
            # one whose prior barely moved since its last segmentation in this frame.
            jobs = [(cam, images[cam.name], priors[cam.name]) for cam in tr.rig.cameras
                    if images.get(cam.name) is not None and masks.get(cam.name) is not None
                    and masks[cam.name].any()]
            n_jobs = len(jobs)
            jobs = [job for job in jobs
                    if not self._prior_steady(used.get(job[0].name), job[2])]
            self.skipped += n_jobs - len(jobs)
            used.update((cam.name, prior) for cam, _, prior in jobs)
            for (cam, *_), mask in zip(jobs, self._segment_all(jobs)):
                masks[cam.name] = mask
        res = tr.track(masks, stamp_ns, start=hint and hint[0])
        self.rounds_done.append(self.rounds + 1)
        res.refined = masks
        return self._noted(res, hint, searched)

    def stillness(self, images, masks):
        """Return how still this frame's images are against the last frame's, 0..1.

        Per camera: the grey image (every 2nd pixel) against the last frame's, with the
        exposure gain (median ratio away from the person) divided out; the pixels within 4 px
        of either frame's silhouette that changed by more than ``still_level`` (or five times
        the noise away from the person) as a fraction of the last silhouette's area.  The
        largest fraction over the cameras maps to 1 at ``still_low`` or below and to 0 at
        ``still_high`` or above.  A camera without an image, silhouette or last frame does
        not count; with none, 0.  The frame becomes the next call's last one.

        Parameters
        ----------
        images : dict
            Camera name -> (h, w, 3) RGB or (h, w) mono uint8 image, or None.
        masks : dict
            Camera name -> (h, w) uint8 first-round silhouette, or None.
        """
        last, self._still_last = self._still_last, {}
        kernel = np.ones((5, 5), np.uint8)
        worst = None
        for name, image in images.items():
            mask = masks.get(name)
            if image is None or mask is None or np.shape(image)[:2] != np.shape(mask):
                continue
            grey = np.asarray(image)[::2, ::2]
            if grey.ndim == 3:      # the channels' mean (numpy's mean over axis 2: 8x slower)
                grey = (grey[..., 0].astype(np.float32) + grey[..., 1] + grey[..., 2]) \
                    / np.float32(3.0)
            else:
                grey = grey.astype(np.float32)
            person = np.asarray(mask)[::2, ::2] > 0
            self._still_last[name] = (grey, person)
            if name not in last or last[name][0].shape != grey.shape:
                continue
            grey0, person0 = last[name]
            area = np.count_nonzero(person0)
            near = cv2.dilate((person | person0).astype(np.uint8), kernel) > 0
            away = ~near[::4]           # every 4th row of the rest: enough for medians
            if area < 20 or np.count_nonzero(away) < 100:
                continue
            base = float(median(grey0[::4][away]))
            gain = float(median(grey[::4][away])) / base if base > 1.0 else 1.0
            diff = np.abs(grey - np.float32(gain) * grey0)
            level = max(self.still_level, 5.0 * float(median(diff[::4][away])) / 0.6745)
            frac = np.count_nonzero(diff[near] > level) / area
            worst = frac if worst is None else max(worst, frac)
        if worst is None:
            return 0.0
        return float(np.clip((self.still_high - worst) / (self.still_high - self.still_low),
                             0.0, 1.0))

    def _prior_steady(self, last, prior):
        """Whether ``prior`` differs from ``last`` (or None) by under ``skip_fraction``."""
        if last is None or self.skip_fraction <= 0:
            return False
        area = np.count_nonzero(prior)
        return area > 0 and np.count_nonzero(last != prior) < self.skip_fraction * area

    def _noted(self, res, hint, searched):
        """Return ``res`` with the leg search's time and, if one was used, its hypothesis."""
        if self.leg_search:
            res.timings['leg_search'] = searched
        if hint is not None:
            note = f'registered from a leg hypothesis ({hint[1]})'
            res.reason = f'{res.reason}; {note}' if res.reason else note
        return res

    # ------------------------------------------------------------------ leg hypotheses
    def data_term_maps(self, images):
        """Return camera name -> data-term map of its image (:meth:`Segmenter.data_term`).

        With the refinement segmenters' densities (the last frame's; in their processes if
        they run in processes); cameras without an image, a valid one or densities yet are
        left out.

        Parameters
        ----------
        images : dict
            Camera name -> (h, w, 3) RGB or (h, w) mono uint8 image, or None.

        Returns
        -------
        dict
            Camera name -> (h', w') float32 on the working image's grid ``[::SCORE_STEP]``.
        """
        if self._procs is not None:
            from .segprocs import WorkerError
            try:
                return self._procs.submit_data_terms(images, self.SCORE_STEP)()
            except WorkerError as err:
                self._lost_processes(err)
        out = {}
        for cam in self.tracker.rig.cameras:
            image = images.get(cam.name)
            if image is None:
                continue
            try:
                llr = self._segmenter(cam).data_term(image, self.SCORE_STEP)
            except ValueError:
                continue
            if llr is not None:
                out[cam.name] = llr
        return out

    def _model_masks(self, M_root, theta, cloth, maps):
        """Return camera name -> model silhouette on the grid of its data-term map, bool."""
        tr = self.tracker
        V, F, S = tr.posed_model(M_root, theta, cloth)
        out = {}
        for cam in tr.rig.cameras:
            llr = maps.get(cam.name)
            if llr is None:
                continue
            h, w = llr.shape
            m = project_model(cam, V, F, S, w / cam.width, with_contour=False).mask
            if m.shape != (h, w):
                m = cv2.resize(m, (w, h), interpolation=cv2.INTER_NEAREST)
            out[cam.name] = m > 0
        return out

    @staticmethod
    def region_score(models, maps):
        """Return the data term summed over the model's pixels (the region energy, negated).

        Parameters
        ----------
        models : dict
            Camera name -> (h, w) bool model silhouette on the map's grid.
        maps : dict
            Camera name -> (h, w) float32 ``log p1 - log p2``.
        """
        return float(sum(maps[n][m].sum(dtype=np.float64) for n, m in models.items()))

    @staticmethod
    def unexplained_fraction(models, maps):
        """Return the share of the positive data term that lies outside the (dilated) model."""
        kernel = np.ones((3, 3), np.uint8)
        out = total = 0.0
        for n, m in models.items():
            pos = np.maximum(maps[n], 0.0)
            inside = cv2.dilate(m.astype(np.uint8), kernel) > 0
            total += float(pos.sum(dtype=np.float64))
            out += float(pos[~inside].sum(dtype=np.float64))
        return out / total if total > 0 else 0.0

    def _leg_search(self, res, masks, maps, state, trial):
        """Register from other poses of each leg if the fit leaves foreground unexplained.

        Each hypothesis changes one leg's hip and knee flexion of the registration ``res``
        by one of ``leg_offsets``, is registered against the same silhouettes (as a trial,
        from the tracker's state before the frame) and scored by :meth:`region_score` on the
        data term of the images (``maps``, :meth:`data_term_maps`); the best replaces
        ``res`` if it scores higher by ``leg_margin``.

        Returns
        -------
        (FrameResult, str) or None
            The better registration and its hypothesis (e.g. ``right hip +25 knee +30 deg``);
            the tracker's state is left as it was on the call (after ``res``'s
            registration).
        """
        tr = self.tracker
        if (not maps or res.outcome in (OUTCOME_FAILED, OUTCOME_DEFECT)
                or not np.all(np.isfinite(res.theta))):
            return None         # no registration to improve on (the last pose kept)
        models = self._model_masks(res.M_root, res.theta, res.cloth, maps)
        u = self.unexplained_fraction(models, maps)
        history = list(self.unexplained)
        usual = float(median(history)) if history else u
        if len(history) < 3 or u <= max(self.leg_floor, self.leg_trigger * usual):
            self.unexplained.append(u)
            return None
        self.leg_counts['searched'] += 1
        base = self.region_score(models, maps)
        best, best_models, best_score = None, None, base + self.leg_margin * abs(base)
        after = tr.state()
        for side in ('left', 'right'):
            hip = kin.JOINT_NAMES.index(f'{side}_hip_flexion')
            knee = kin.JOINT_NAMES.index(f'{side}_knee_flexion')
            for d_hip, d_knee in self.leg_offsets:
                th = res.theta.copy()
                th[hip] += d_hip
                th[knee] += d_knee
                tr.restore(state)
                cand = tr.track(masks, res.stamp_ns, params=trial, start=(res.M_root, th))
                cand_models = self._model_masks(cand.M_root, cand.theta, cand.cloth, maps)
                sc = self.region_score(cand_models, maps)
                if sc > best_score:
                    best, best_models, best_score = cand, cand_models, sc
                    label = (f'{side} hip {np.degrees(d_hip):+.0f} knee '
                             f'{np.degrees(d_knee):+.0f} deg')
        tr.restore(after)
        if best is None:
            self.unexplained.append(u)
            return None
        self.unexplained.append(self.unexplained_fraction(best_models, maps))
        return best, label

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
