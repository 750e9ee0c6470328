#!/usr/bin/env python3
"""Accuracy, ablation and speed benchmark of the tracker over the standard suite.

For every sequence ``<bags>/<name>/`` (``bag/``, ``rig.yaml``, ``subject.yaml``) the tracker
(:class:`clothmocap_tracker.tracker.Tracker`, in-process) is fed the silhouettes of every frame
and its output is compared with ``/ground_truth/joint_states`` and ``/ground_truth/root_pose``.
Silhouette sources (``--masks``):

* ``gt``: the rendered ground-truth masks ``/camK/ground_truth/mask`` (isolates the tracker);
* ``seg``: ``clothmocap_segmentation.levelset.Segmenter`` on ``/camK/image_raw`` with the
  tracker's predicted shape prior (the real pipeline; background learnt from the sequence).

Per sequence it prints, for each joint, the RMS and maximum error (degrees), the root position
error at the pelvis joint (``M_root * joints.pelvis``, mm) and the root orientation error
(degrees), each next to the do-nothing figure (all joint angles 0, root held at the first
frame's ground truth), the pooled figures checked against the targets (knee RMS <= 3 deg, hip
RMS <= 4 deg, root position RMS <= 20 mm, every frame with output), the ablation with the cloth
model switched off (``--ablation``; on skirt sequences the cloth model must lower knee and hip
RMS by >= 25 %), and the tracker's frames per second.  A Fig. 9-style plot of the knee angles
against ground truth is written per sequence to ``--out``.

``--synthetic N`` runs on N in-process sequences of the tracker's own synthetic scene instead
(no garment; for development and for settings not tuned on: other rig, subject and motion).

Usage::

    python bench/tracking.py [--bags bags] [--seq NAME ...] [--masks gt seg] [--ablation]
                             [--max-frames N] [--out DIR] [--synthetic N]
                             [--set NAME=VALUE ...]   (TrackerParams overrides)
"""

import argparse
import glob
import json
import math
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for pkg in ('clothmocap_core', 'clothmocap_segmentation', 'clothmocap_tracker',
            'clothmocap_studio', 'clothmocap_bringup'):
    path = os.path.join(ROOT, 'src', pkg)
    if os.path.isdir(path) and path not in sys.path:
        sys.path.append(path)

from clothmocap_core import kinematics as kin  # noqa: E402
from clothmocap_core import sequence as seqio  # noqa: E402
from clothmocap_tracker.tracker import Tracker, TrackerParams  # noqa: E402

KNEES = [kin.JOINT_NAMES.index(n) for n in ('left_knee_flexion', 'right_knee_flexion')]
HIPS = [i for i, n in enumerate(kin.JOINT_NAMES) if '_hip_' in n]
TARGETS = {'knee': 3.0, 'hip': 4.0, 'root_mm': 20.0}
ABLATION_GAIN = 0.25


def rms(x):
    """Return the RMS of the finite entries of ``x`` (NaN if none)."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x ** 2))) if x.size else float('nan')


def amax(x):
    """Return the largest absolute finite entry of ``x`` (NaN if none)."""
    x = np.abs(np.asarray(x, dtype=np.float64))
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else float('nan')


def pelvis_positions(M, pelvis):
    """Return ``M_root * pelvis`` for a stack of root poses, (F, 3)."""
    return np.einsum('fij,j->fi', M[:, :3, :3], pelvis) + M[:, :3, 3]


def rotation_errors_deg(M_est, M_true):
    """Return the angle of ``R_est R_true^T`` per frame, degrees."""
    out = []
    for A, B in zip(M_est, M_true):
        out.append(np.degrees(np.linalg.norm(kin.log_rotation(A[:3, :3] @ B[:3, :3].T))))
    return np.array(out)


def errors(theta, M, gt_theta, gt_M, pelvis):
    """Return the per-frame error arrays of an estimate against ground truth."""
    return {'joint_deg': np.degrees(theta - gt_theta),
            'root_mm': 1000.0 * np.linalg.norm(pelvis_positions(M, pelvis)
                                               - pelvis_positions(gt_M, pelvis), axis=1),
            'rot_deg': rotation_errors_deg(M, gt_M)}


def summary(err):
    """Return the pooled figures of :func:`errors`."""
    j = err['joint_deg']
    return {'knee': rms(j[:, KNEES]), 'hip': rms(j[:, HIPS]), 'root_mm': rms(err['root_mm']),
            'rot_deg': rms(err['rot_deg']),
            'joints': {n: (rms(j[:, i]), amax(j[:, i])) for i, n in enumerate(kin.JOINT_NAMES)},
            'root_max_mm': amax(err['root_mm']), 'rot_max_deg': amax(err['rot_deg'])}


class SegmenterSource:
    """The real pipeline's silhouettes: one level-set Segmenter per camera with shape priors.

    As in the node graph: no background plate (the contract has none, and a plate built from
    the sequence would look at future frames); the segmenters learn online, and the tracker
    starts from the camera images (``images`` is set).
    """

    images = True

    def __init__(self, seq, params=None):
        from clothmocap_segmentation.levelset import Segmenter
        self.segs = {c.name: Segmenter(c.width, c.height, params) for c in seq.rig.cameras}

    def __call__(self, frame, priors):
        out = {}
        for name, seg in self.segs.items():
            img = frame.get((name, 'image_raw'))
            if img is None:
                out[name] = None
                continue
            try:
                out[name] = seg.segment(img, priors.get(name))
            except ValueError:
                out[name] = None
        return out


def gt_source(frame, priors, names):
    """Return the ground-truth masks of a frame."""
    return {n: frame.get((n, 'ground_truth/mask')) for n in names}


def track_sequence(frames, rig, subject, params, source, stamps_gt, loop_options=None):
    """Run the tracker over a frame iterator; return estimates aligned with the GT stamps.

    ``loop_options``: keyword arguments of the InFrameLoop (None: the tracker node's defaults).
    """
    tracker = Tracker(rig, subject, params)
    from clothmocap_tracker.inframe import InFrameLoop
    # The real pipeline refines each frame as the tracker node does; GT masks need no rounds.
    if getattr(source, 'images', False):
        loop = InFrameLoop(tracker, **(loop_options or {}))
    else:
        loop = InFrameLoop(tracker, rounds=0)
    index = {int(t): i for i, t in enumerate(stamps_gt)}
    F = len(stamps_gt)
    theta = np.full((F, kin.N_JOINTS), np.nan)
    M = np.full((F, 4, 4), np.nan)
    times, outcomes, n_frames = [], [], 0
    for stamp, frame in frames:
        priors = tracker.predict_priors() if tracker.initialized else {}
        sil = source(frame, priors)
        images = None
        if getattr(source, 'images', False):
            images = {c.name: frame.get((c.name, 'image_raw')) for c in rig.cameras}
        t0 = time.perf_counter()
        res = loop.track(sil, int(stamp), images=images)
        times.append(time.perf_counter() - t0)
        outcomes.append(res.outcome)
        n_frames += 1
        if int(stamp) in index and np.all(np.isfinite(res.theta)):
            theta[index[int(stamp)]] = res.theta
            M[index[int(stamp)]] = res.M_root
    return {'theta': theta, 'M': M, 'times': np.array(times), 'outcomes': outcomes,
            'frames': n_frames, 'tracker': tracker,
            'leg_search': (loop.leg_counts['searched'], loop.leg_counts['replaced']),
            'skipped': loop.skipped}


def plot_knees(path, title, gt_theta, runs):
    """Write a Fig. 9-style plot: knee angles of the runs against ground truth."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for ax, j in zip(axes, KNEES):
        ax.plot(np.degrees(gt_theta[:, j]), 'k-', lw=2, label='ground truth')
        for label, th in runs.items():
            ax.plot(np.degrees(th[:, j]), lw=1, label=label)
        ax.set_ylabel(kin.JOINT_NAMES[j].replace('_flexion', '') + ' [deg]')
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(fontsize=7)
    axes[1].set_xlabel('frame')
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def report(name, gt, est, nothing, pelvis, fps, first_ms, n_frames, n_gt, extra=''):
    """Print the per-joint table and the pooled figures; return the summary dict."""
    e = summary(errors(est['theta'], est['M'], gt['theta'], gt['M_root'], pelvis))
    z = summary(nothing)
    print(f'  {"joint":26s} {"RMS":>7s} {"max":>7s}   (do-nothing RMS / max) [deg]')
    for n in kin.JOINT_NAMES:
        r, m = e['joints'][n]
        zr, zm = z['joints'][n]
        print(f'  {n:26s} {r:7.2f} {m:7.2f}   ({zr:6.2f} / {zm:6.2f})')
    print(f'  root position [mm]          {e["root_mm"]:7.1f} {e["root_max_mm"]:7.1f}   '
          f'({z["root_mm"]:6.1f} / {z["root_max_mm"]:6.1f})')
    print(f'  root orientation [deg]      {e["rot_deg"]:7.2f} {e["rot_max_deg"]:7.2f}   '
          f'({z["rot_deg"]:6.2f} / {z["rot_max_deg"]:6.2f})')
    with_output = int(np.sum(np.all(np.isfinite(est['theta']), axis=1)))
    ok = {k: e[k] <= v for k, v in TARGETS.items()}
    ok['frames'] = with_output == n_gt
    print(f'  pooled{extra}: knee RMS {e["knee"]:.2f} deg (target <= {TARGETS["knee"]}) '
          f'{"PASS" if ok["knee"] else "FAIL"}; hip RMS {e["hip"]:.2f} deg (<= '
          f'{TARGETS["hip"]}) {"PASS" if ok["hip"] else "FAIL"}; root RMS {e["root_mm"]:.1f} '
          f'mm (<= {TARGETS["root_mm"]}) {"PASS" if ok["root_mm"] else "FAIL"}; frames with '
          f'output {with_output}/{n_gt} {"PASS" if ok["frames"] else "FAIL"}')
    outc = np.bincount(np.asarray(est['outcomes'], dtype=int), minlength=5)
    print(f'  speed: {fps:.1f} frames/s (warm, {n_frames} frames; first frame incl. '
          f'initialization {first_ms:.0f} ms); outcomes ok/doubtful/reinit/failed/defect = '
          f'{"/".join(str(int(v)) for v in outc)}')
    searched, replaced = est.get('leg_search', (0, 0))
    if searched:
        print(f'  leg search: {searched} frames searched, {replaced} registrations replaced')
    e['leg_search'] = {'searched': searched, 'replaced': replaced}
    e['skipped'] = int(est.get('skipped', 0))
    if e['skipped']:
        print(f'  refinement: {e["skipped"]} camera segmentations skipped (prior steady)')
    e['pass'] = ok
    e['fps'] = fps
    return e


def do_nothing(gt, pelvis):
    """Return the errors of the do-nothing estimate (joint angles 0, root at frame 0's truth)."""
    F = len(gt['stamps'])
    M0 = np.repeat(gt['M_root'][:1], F, axis=0)
    return errors(np.zeros((F, kin.N_JOINTS)), M0, gt['theta'], gt['M_root'], pelvis)


def run_bag_sequence(seq_dir, args, out):
    """Benchmark one sequence directory; return {condition: summary}."""
    seq = seqio.load_sequence(seq_dir, check_images=False)
    gt = seqio.read_ground_truth(seq.bag_dir)
    if args.max_frames:
        gt = {k: v[:args.max_frames] for k, v in gt.items()}
    rig, subject = seq.rig, seq.subject
    pelvis = np.asarray(subject.joints['pelvis'])
    name = os.path.basename(os.path.normpath(seq_dir))
    names = rig.names
    overrides = args.overrides
    results = {}
    runs = {}
    conditions = []
    for src in args.masks:
        conditions.append((src, True))
        if args.ablation and subject.garment.type != 'none':
            conditions.append((src, False))
    for src, cloth in conditions:
        label = f'{src}{"" if cloth else " no-cloth"}'
        params = TrackerParams(**dict(overrides, use_cloth=cloth))
        if src == 'gt':
            def source(frame, priors):
                return gt_source(frame, priors, names)
        else:
            source = SegmenterSource(seq, args.seg_params)

        def frames():
            for i, item in enumerate(seqio.iter_frames(seq.bag_dir, rig,
                                                       ('image_raw', 'ground_truth/mask'))):
                if args.max_frames and i >= args.max_frames:
                    break
                yield item

        print(f'{name} [{subject.garment.type}, {len(names)} cameras, '
              f'{len(gt["stamps"])} frames] masks={label}')
        try:
            est = track_sequence(frames(), rig, subject, params, source, gt['stamps'],
                                 args.loop_options)
        except RuntimeError as err:
            print(f'  skipped: {err}')
            continue
        warm = est['times'][1:]
        fps = 1.0 / float(np.mean(warm)) if warm.size else float('nan')
        results[label] = report(name, gt, est, do_nothing(gt, pelvis), pelvis, fps,
                                1000 * est['times'][0], est['frames'], len(gt['stamps']))
        runs[label] = est['theta']
    for src in args.masks:
        a, b = results.get(src), results.get(f'{src} no-cloth')
        if a is not None and b is not None:
            gk = 1.0 - a['knee'] / b['knee'] if b['knee'] > 0 else float('nan')
            gh = 1.0 - a['hip'] / b['hip'] if b['hip'] > 0 else float('nan')
            need = subject.garment.type == 'skirt'
            verdict = ('PASS' if gk >= ABLATION_GAIN and gh >= ABLATION_GAIN else 'FAIL') \
                if need else 'info'
            print(f'  ablation ({src}): cloth model off -> on: knee RMS {b["knee"]:.2f} -> '
                  f'{a["knee"]:.2f} deg ({100 * gk:+.0f} % lower), hip RMS {b["hip"]:.2f} -> '
                  f'{a["hip"]:.2f} deg ({100 * gh:+.0f} % lower) [{verdict}, target >= 25 % on '
                  'skirt sequences]')
    if runs:
        path = os.path.join(out, f'knee_{name}.png')
        plot_knees(path, f'{name}: knee flexion', gt['theta'], runs)
        print(f'  plot: {path}')
    return results


def synthetic_sequences(n, frames):
    """Yield in-process synthetic sequences: (name, rig, subject, gt, frame iterator)."""
    from clothmocap_tracker import synthetic_scene as ss
    rng = np.random.default_rng(1234)
    for k in range(n):
        subject = ss.make_subject()
        rig = ss.make_rig(n_cameras=int(rng.integers(3, 7)), radius=float(rng.uniform(3.0, 4.5)),
                          eye_height=float(rng.uniform(0.8, 2.2)),
                          focal=float(rng.uniform(550, 750)),
                          start_deg=float(rng.uniform(0, 90)),
                          distortion=(float(rng.uniform(-0.1, 0.1)), 0.0, 0.0, 0.0, 0.0))
        M, th = ss.walk(frames, speed=float(rng.uniform(0.5, 1.2)),
                        heading=float(rng.uniform(-math.pi, math.pi)),
                        start=tuple(rng.uniform(-0.6, 0.6, 2)),
                        amplitude=float(rng.uniform(0.7, 1.3)))
        stamps = np.arange(frames, dtype=np.int64) * 33_333_333
        gt = {'stamps': stamps, 'theta': th, 'M_root': M}

        def it(M=M, th=th, rig=rig, subject=subject, stamps=stamps):
            for i in range(len(stamps)):
                sil = ss.render(rig, subject, M[i], th[i])
                yield stamps[i], {(c, 'ground_truth/mask'): m for c, m in sil.items()}
        yield f'synthetic{k}', rig, subject, gt, it


def main(argv=None):
    """Run the benchmark."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--bags', default=os.environ.get('BAGS_DIR', os.path.join(ROOT, 'bags')))
    ap.add_argument('--seq', nargs='*', default=None, help='sequence names (default: all)')
    ap.add_argument('--masks', nargs='*', default=['gt', 'seg'], choices=['gt', 'seg'])
    ap.add_argument('--ablation', action='store_true', help='also run with the cloth model off')
    ap.add_argument('--max-frames', type=int, default=0)
    ap.add_argument('--out', default='/tmp/clothmocap_bench/tracking')
    ap.add_argument('--synthetic', type=int, default=0,
                    help='run N in-process synthetic sequences instead of the suite')
    ap.add_argument('--json', default='', help='write the summaries to this JSON file')
    ap.add_argument('--set', nargs='*', default=[], metavar='NAME=VALUE',
                    help='override TrackerParams fields')
    ap.add_argument('--loop-set', nargs='*', default=[], metavar='NAME=VALUE',
                    help='override InFrameLoop arguments (rounds, trial_wind, ...; the '
                    'tracker node\'s refine_* parameters)')
    ap.add_argument('--seg-set', nargs='*', default=[], metavar='NAME=VALUE',
                    help='override LevelSetParams fields of every segmentation (the first '
                    'round\'s and the refinement rounds\', before --refine-seg-set)')
    ap.add_argument('--refine-seg-set', nargs='*', default=[], metavar='NAME=VALUE',
                    help='override LevelSetParams fields of the refinement segmentations only '
                    '(e.g. scale=0.5; the first round keeps the segmentation nodes\' defaults)')
    args = ap.parse_args(argv)
    from clothmocap_bringup.inprocess import parse_overrides
    try:
        args.overrides = parse_overrides(args.set)
        args.loop_options = parse_overrides(args.loop_set)
        from clothmocap_segmentation.levelset import LevelSetParams
        seg_set = parse_overrides(args.seg_set)
        args.seg_params = LevelSetParams(**seg_set)
        if args.refine_seg_set or seg_set:
            args.loop_options['seg_params'] = LevelSetParams(
                **dict(seg_set, **parse_overrides(args.refine_seg_set)))
    except (TypeError, ValueError) as err:
        ap.error(str(err))
    os.makedirs(args.out, exist_ok=True)
    all_results = {}
    if args.synthetic:
        for name, rig, subject, gt, it in synthetic_sequences(args.synthetic,
                                                              args.max_frames or 60):
            pelvis = np.asarray(subject.joints['pelvis'])
            print(f'{name} [synthetic, {len(rig.cameras)} cameras, {len(gt["stamps"])} frames] '
                  'masks=gt')

            def source(frame, priors, names=rig.names):
                return gt_source(frame, priors, names)
            est = track_sequence(it(), rig, subject, TrackerParams(**args.overrides), source,
                                 gt['stamps'])
            warm = est['times'][1:]
            all_results[name] = {'gt': report(name, gt, est, do_nothing(gt, pelvis), pelvis,
                                              1.0 / float(np.mean(warm)),
                                              1000 * est['times'][0], est['frames'],
                                              len(gt['stamps']))}
            plot_knees(os.path.join(args.out, f'knee_{name}.png'), name, gt['theta'],
                       {'gt masks': est['theta']})
    else:
        dirs = sorted(d for d in glob.glob(os.path.join(args.bags, '*'))
                      if os.path.isdir(os.path.join(d, 'bag')))
        if args.seq:
            dirs = [d for d in dirs if os.path.basename(d) in args.seq]
        if not dirs:
            print(f'no sequences under {args.bags} (expected <name>/bag/)')
            return 1
        for d in dirs:
            all_results[os.path.basename(d)] = run_bag_sequence(d, args, args.out)
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(all_results, f, indent=1, default=lambda o: o if not isinstance(
                o, np.generic) else o.item())
    return 0


if __name__ == '__main__':
    sys.exit(main())
