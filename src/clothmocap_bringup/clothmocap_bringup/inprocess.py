"""
The node graph's cores in one process, and how a track copes with faulted images.

:class:`Pipeline` (and :func:`track_sequence` over it) runs what ``clothmocap run`` runs,
without DDS: one level-set :class:`~clothmocap_segmentation.levelset.Segmenter` per camera
(the segmentation node's defaults) fed with the tracker's predicted shape prior, and the
tracker with the Fig. 5 rounds of the tracker node
(:class:`~clothmocap_tracker.inframe.InFrameLoop`, ``refine_rounds`` 2,
``refine_prior_lambda`` 0.2), starting from the camera images.  :func:`frame_errors` compares
the track with the studio's ground truth; :func:`fault_figures` measures the issue's fault
criteria against the studio's ``faults.yaml``:

* corrupted frames: within ``window`` frames after each fault (a run of consecutive faulted
  frames of a camera counts as one, ending at its last frame) the per-frame knee and hip errors
  are back below the 95th percentile of the sequence's fault-free frames;
* a dark camera: knee, hip and root RMS over the dark frames.

No rclpy import (benchmarks and tests call it).
"""

from dataclasses import dataclass
import os
import time

import numpy as np
import yaml

#: The tracker issue's accuracy targets (knee / hip RMS, degrees; root RMS, mm).
TARGETS = {'knee': 3.0, 'hip': 4.0, 'root_mm': 20.0}


def _joint_groups():
    from clothmocap_core import kinematics as kin
    knees = [kin.JOINT_NAMES.index(n) for n in ('left_knee_flexion', 'right_knee_flexion')]
    hips = [i for i, n in enumerate(kin.JOINT_NAMES) if '_hip_' in n]
    return knees, hips


def read_faults(seq_dir):
    """
    Return the faulted images of a studio sequence, ``[{camera, frame, stamp, kind}]``.

    An empty list if the sequence has no ``faults.yaml``.
    """
    path = os.path.join(seq_dir, 'faults.yaml')
    if not os.path.isfile(path):
        return []
    with open(path) as f:
        doc = yaml.safe_load(f) or {}
    return list(doc.get('faults') or [])


def parse_value(text):
    """Return a command-line value parsed as YAML (numbers, bools, lists as tuples), else text.

    ``2e-4`` is a number too (YAML 1.1 reads exponents without a dot as strings).
    """
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return tuple(value) if isinstance(value, list) else value


def parse_overrides(items):
    """Return ``{name: value}`` from ``NAME=VALUE`` strings (benchmarks' parameter overrides).

    Raises
    ------
    ValueError
        For an item without ``=``.
    """
    out = {}
    for item in items:
        name, sep, text = item.partition('=')
        if not sep:
            raise ValueError(f'{item!r}: need NAME=VALUE')
        out[name] = parse_value(text)
    return out


@dataclass
class PipelineFrame:
    """One frame through :class:`Pipeline`.

    Attributes
    ----------
    index : int
    stamp : int
        Nanoseconds.
    frame : dict
        ``(camera, topic) -> decoded message`` as :func:`clothmocap_core.sequence.iter_frames`.
    images : dict
        Camera name -> (h, w, 3) uint8 image or None.
    masks : dict
        Camera name -> (h, w) uint8 first-round silhouette or None (missing or rejected).
    faulted : list of bool
        Per camera (rig order): the segmenter judged the image faulted.
    result : clothmocap_tracker.tracker.FrameResult
    seg_seconds, track_seconds, cpu_seconds : float
        Wall time of the segmentations; of the tracking and the prior prediction; thread CPU
        time of both.
    """

    index: int
    stamp: int
    frame: dict
    images: dict
    masks: dict
    faulted: list
    result: object
    seg_seconds: float
    track_seconds: float
    cpu_seconds: float


class Pipeline:
    """The node graph's cores in one process: the loop every in-process benchmark runs.

    One :class:`~clothmocap_segmentation.levelset.Segmenter` per camera against the tracker's
    predicted shape prior, then the tracker with its Fig. 5 rounds
    (:class:`~clothmocap_tracker.inframe.InFrameLoop`), started from the camera images.
    Constructing it is the set-up; :meth:`frames` runs the frames.

    Parameters
    ----------
    seq : clothmocap_core.sequence.Sequence
    seg_params : LevelSetParams or None
        The segmentation nodes' parameters (None: their defaults).
    tracker_params : TrackerParams or None
    refine_rounds, refine_prior_lambda
        The tracker node's parameters of the same names.
    refine_seg_params : LevelSetParams or None
        The other parameters of the refinement segmentations (None: the defaults).
    refine_workers : int
        The tracker node's ``refine_workers``: threads of the refinement rounds.
    refine_trial_passes : int or None
        The tracker node's ``refine_trial_passes`` (0: as the frame's own registration; None:
        the node's default, ``InFrameLoop.TRIAL_PASSES``).
    refine_steady_deg, refine_steady_mm : float
        The tracker node's parameters of the same names (0 deg: every round).
    refine_trial_wind : bool or None
        The tracker node's ``refine_trial_wind`` (None: the InFrameLoop default).
    refine_leg_search : bool or None
        The tracker node's ``refine_leg_search`` (None: the InFrameLoop default).
    refine_skip_fraction : float or None
        The tracker node's ``refine_skip_fraction`` (None: the InFrameLoop default).
    refine_processes : int or None
        The tracker node's ``refine_processes``: worker processes holding the refinement
        segmenters (0: the ``refine_workers`` threads; None: the InFrameLoop default).
    """

    def __init__(self, seq, seg_params=None, tracker_params=None, refine_rounds=2,
                 refine_prior_lambda=0.2, refine_seg_params=None, refine_workers=2,
                 refine_trial_passes=None, refine_steady_deg=0.0, refine_steady_mm=10.0,
                 refine_trial_wind=None, refine_leg_search=None,
                 refine_skip_fraction=None, refine_processes=None):
        from clothmocap_segmentation.levelset import LevelSetParams, Segmenter
        from clothmocap_tracker.inframe import InFrameLoop
        from clothmocap_tracker.tracker import Tracker, TrackerParams
        self.seq = seq
        self.rig = seq.rig
        params = seg_params or LevelSetParams()
        self.segmenters = {c.name: Segmenter(c.width, c.height, params)
                           for c in self.rig.cameras}
        self.tracker = Tracker(self.rig, seq.subject, tracker_params or TrackerParams())
        self.loop = InFrameLoop(self.tracker, refine_rounds, refine_prior_lambda,
                                seg_params=refine_seg_params, workers=refine_workers,
                                trial_passes=(InFrameLoop.TRIAL_PASSES
                                              if refine_trial_passes is None
                                              else refine_trial_passes),
                                steady_deg=refine_steady_deg, steady_mm=refine_steady_mm,
                                trial_wind=(InFrameLoop.TRIAL_WIND if refine_trial_wind is None
                                            else refine_trial_wind),
                                leg_search=(InFrameLoop.LEG_SEARCH if refine_leg_search is None
                                            else refine_leg_search),
                                skip_fraction=(InFrameLoop.SKIP_FRACTION
                                               if refine_skip_fraction is None
                                               else refine_skip_fraction),
                                processes=(InFrameLoop.PROCESSES if refine_processes is None
                                           else refine_processes))

    def frames(self, max_frames=None, topics=None):
        """Segment and track the sequence's frames; yield a :class:`PipelineFrame` each.

        Parameters
        ----------
        max_frames : int or None
            Stop after this many frames.
        topics : tuple of str or None
            Per-camera topics to decode (None: all); ``image_raw`` is needed.
        """
        from clothmocap_core.sequence import iter_frames
        rig = self.rig
        kw = {} if topics is None else {'topics': tuple(topics)}
        priors = {}
        for k, (stamp, frame) in enumerate(iter_frames(self.seq.bag_dir, rig, **kw)):
            if max_frames is not None and k >= max_frames:
                return
            t0, c0 = time.perf_counter(), time.process_time()
            images = {c.name: frame.get((c.name, 'image_raw')) for c in rig.cameras}
            masks, faulted = {}, []
            for cam in rig.cameras:
                img = images[cam.name]
                try:
                    masks[cam.name] = (None if img is None else
                                       self.segmenters[cam.name].segment(img,
                                                                         priors.get(cam.name)))
                except ValueError:
                    masks[cam.name] = None
                faulted.append(bool(self.segmenters[cam.name].last_faulted))
            t1 = time.perf_counter()
            res = self.loop.track(masks, stamp, images=images)
            priors = self.tracker.predict_priors()
            t2 = time.perf_counter()
            yield PipelineFrame(k, int(stamp), frame, images, masks, faulted, res, t1 - t0,
                                t2 - t1, time.process_time() - c0)


def track_sequence(seq_dir, frames=None, refine_rounds=2, refine_prior_lambda=0.2,
                   progress=None):
    """
    Segment and track a sequence in one process, as the node graph does (:class:`Pipeline`).

    Parameters
    ----------
    seq_dir : str
        Sequence directory (bag/, rig.yaml, subject.yaml).
    frames : int, optional
        Track only the first ``frames`` frames.
    refine_rounds, refine_prior_lambda
        The tracker node's parameters of the same names.
    progress : callable, optional
        ``progress(k, result, seconds)`` after every frame.

    Returns
    -------
    dict
        ``stamps`` (F,) int64; ``theta`` (F, N_JOINTS) float64 rad; ``M_root`` (F, 4, 4)
        float64; ``outcome`` (F,) int; ``reason`` list of str; ``dropped`` list of list of
        camera names (silhouette outliers the tracker dropped); ``seg_faulted`` (F, C) bool
        (the segmenter flagged the image as faulted); ``cameras`` list of str; ``seconds``
        float.
    """
    from clothmocap_core.sequence import load_sequence
    seq = load_sequence(seq_dir, check_images=False)
    pipeline = Pipeline(seq, refine_rounds=refine_rounds,
                        refine_prior_lambda=refine_prior_lambda)
    out = {'stamps': [], 'theta': [], 'M_root': [], 'outcome': [], 'reason': [], 'dropped': [],
           'seg_faulted': [], 'cameras': list(seq.rig.names)}
    t0 = time.perf_counter()
    for f in pipeline.frames(frames):
        res = f.result
        out['stamps'].append(f.stamp)
        out['theta'].append(np.asarray(res.theta, dtype=np.float64))
        out['M_root'].append(np.asarray(res.M_root, dtype=np.float64))
        out['outcome'].append(int(res.outcome))
        out['reason'].append(res.reason)
        out['dropped'].append(list(res.dropped))
        out['seg_faulted'].append(f.faulted)
        if progress is not None:
            progress(f.index, res, f.seg_seconds + f.track_seconds)
    out['seconds'] = time.perf_counter() - t0
    for key, dtype in (('stamps', np.int64), ('theta', np.float64), ('M_root', np.float64),
                       ('outcome', np.int64), ('seg_faulted', bool)):
        out[key] = np.array(out[key], dtype=dtype)
    return out


def frame_errors(track, gt, pelvis):
    """
    Return the per-frame errors of a track against ground truth.

    Parameters
    ----------
    track : dict
        From :func:`track_sequence`.
    gt : dict
        From :func:`clothmocap_core.sequence.read_ground_truth`.
    pelvis : (3,) float64
        The subject's pelvis joint (model frame): the root position is compared there.

    Returns
    -------
    dict
        ``knee`` (F,) RMS over both knee flexions, deg; ``hip`` (F,) RMS over the six hip
        angles, deg; ``root_mm`` (F,) pelvis position error, mm; ``joint_deg`` (F, N_JOINTS).
    """
    knees, hips = _joint_groups()
    index = {int(t): i for i, t in enumerate(gt['stamps'])}
    rows = [index[int(t)] for t in track['stamps']]
    d = np.degrees(track['theta'] - gt['theta'][rows])
    p = np.append(np.asarray(pelvis, dtype=np.float64), 1.0)
    root = 1000.0 * np.linalg.norm((track['M_root'] @ p)[:, :3] - (gt['M_root'][rows] @ p)[:, :3],
                                   axis=1)
    return {'knee': np.sqrt(np.mean(d[:, knees] ** 2, axis=1)),
            'hip': np.sqrt(np.mean(d[:, hips] ** 2, axis=1)),
            'root_mm': root, 'joint_deg': d}


def fault_events(faults, kinds=('corrupt',)):
    """
    Return the faults of ``kinds`` as runs ``[(camera, kind, first_frame, last_frame)]``.

    Consecutive faulted frames of one camera and kind form one run.
    """
    frames = {}
    for f in faults:
        if f['kind'] in kinds:
            frames.setdefault((f['camera'], f['kind']), set()).add(int(f['frame']))
    runs = []
    for (cam, kind), fs in frames.items():
        fs = sorted(fs)
        start = prev = fs[0]
        for fr in fs[1:] + [None]:
            if fr is not None and fr == prev + 1:
                prev = fr
                continue
            runs.append((cam, kind, start, prev))
            if fr is not None:
                start = prev = fr
    return sorted(runs, key=lambda r: (r[2], r[0]))


def fault_figures(track, err, faults, window=5, percentile=95.0):
    """
    Measure the fault criteria (see the module docstring).

    Parameters
    ----------
    track : dict
        From :func:`track_sequence`.
    err : dict
        From :func:`frame_errors`.
    faults : list of dict
        From :func:`read_faults`.
    window : int
        Frames after a fault within which the errors must be back below the percentile.
    percentile : float

    Returns
    -------
    dict
        ``fault_free`` (n frames), ``p95`` {'knee', 'hip'} deg over the fault-free frames
        (every frame neither faulted nor within ``window`` frames after a fault) and their
        ``fault_free_rms`` {'knee', 'hip', 'root_mm'};
        ``corrupt``: per run {camera, first, last, recovered_after (frames after the run's
        last frame until knee and hip are both back below ``p95``, None if not within
        ``window``), knee / hip (per frame from ``first`` to ``last + window``), detected
        (the segmenter flagged the images), dropped (the tracker dropped the camera),
        outcomes}; ``dark``: per run {camera, first, last, knee, hip, root_mm (RMS over the
        dark frames), dropped (frames where the tracker dropped the camera), pass}.
    """
    F = len(track['stamps'])
    cams = track['cameras']
    near = np.zeros(F, dtype=bool)
    for f in faults:
        fr = int(f['frame'])
        near[fr:min(fr + window + 1, F)] = True
    free = ~near
    p95 = {k: float(np.percentile(err[k][free], percentile)) if free.any() else float('nan')
           for k in ('knee', 'hip')}
    out = {'fault_free': int(free.sum()), 'p95': p95, 'corrupt': [], 'dark': [],
           'fault_free_rms': {k: float(np.sqrt(np.mean(err[k][free] ** 2)))
                              if free.any() else float('nan') for k in TARGETS}}
    for cam, kind, first, last in fault_events(faults, ('corrupt',)):
        if first >= F:
            continue
        ci = cams.index(cam)
        span = range(first, min(last + window + 1, F))
        recovered = None
        for d in range(1, window + 1):
            k = last + d
            if k < F and err['knee'][k] <= p95['knee'] and err['hip'][k] <= p95['hip']:
                recovered = d
                break
        out['corrupt'].append({
            'camera': cam, 'first': first, 'last': last, 'recovered_after': recovered,
            'knee': [float(err['knee'][k]) for k in span],
            'hip': [float(err['hip'][k]) for k in span],
            'detected': [bool(track['seg_faulted'][k, ci]) for k in range(first, last + 1)
                         if k < F],
            'dropped': [cam in track['dropped'][k] for k in range(first, last + 1) if k < F],
            'outcomes': [int(track['outcome'][k]) for k in span]})
    for cam, kind, first, last in fault_events(faults, ('dark',)):
        if first >= F:
            continue
        ks = np.arange(first, min(last + 1, F))
        ci = cams.index(cam)
        fig = {'camera': cam, 'first': first, 'last': int(ks[-1]),
               'knee': float(np.sqrt(np.mean(err['knee'][ks] ** 2))),
               'hip': float(np.sqrt(np.mean(err['hip'][ks] ** 2))),
               'root_mm': float(np.sqrt(np.mean(err['root_mm'][ks] ** 2))),
               'detected': int(track['seg_faulted'][ks, ci].sum()),
               'dropped': int(sum(cam in track['dropped'][k] for k in ks))}
        fig['pass'] = all(fig[k] <= TARGETS[k] for k in TARGETS)
        out['dark'].append(fig)
    return out
