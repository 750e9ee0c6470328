#!/usr/bin/env python3
"""Benchmark of the level-set segmentation over the standard suite.

For every sequence ``<bags>/<name>/`` (``bag/``, ``rig.yaml``, ``subject.yaml``, optionally a
faults file) and camera, prints the mean and worst IoU of the silhouette against
``/camK/ground_truth/mask`` and the time per frame, under two conditions:

* ``prior``: with the shape prior the tracker would send at the true pose, i.e. the model's own
  body + kinematically draped garment projected at the ground-truth pose
  (``clothmocap_tracker.prior.predict_prior``). Until the tracker provides it, the prior is the
  subject's body mesh posed with the ground-truth joint states (``body-only``), never the
  ground-truth mask.
* ``noprior``: no prior at all.

The background model is learnt online from the frames seen so far, as the live node does (no
background plate, no future frames, no ground truth): the per-pixel most stable colour, with
evidence from pixels confidently outside the own result and the prior. ``--plate-frames N``
instead seeds it from a temporal median of N frames sampled over the whole sequence (a
background plate; it looks at future frames, for comparison only). The worst IoU excludes
faulted frames and the 3 frames after each. Time is the wall time of ``Segmenter.segment``
for one camera in this process plus its state update (``deferred_update``: the update runs on
a worker thread after the mask is returned; here it is waited for and counted, so the time is
the whole cost of a frame); the first (cold) frame is reported separately from the median and
95th percentile of the warm-started frames, and ``call`` is the median of the call alone (the
latency of a silhouette). The ``prior`` column is the IoU of
the prior itself against the ground truth.

Usage::

    python bench/segmentation.py [--bags bags] [--seq NAME ...] [--cameras cam0 ...]
                                 [--conditions prior noprior] [--max-frames N]
                                 [--stride K] [--set NAME=VALUE ...] [--json FILE]
"""

import argparse
import glob
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for pkg in ('clothmocap_core', 'clothmocap_segmentation', 'clothmocap_tracker'):
    path = os.path.join(ROOT, 'src', pkg)
    if os.path.isdir(path) and path not in sys.path:
        sys.path.append(path)

from clothmocap_bringup.inprocess import parse_overrides  # noqa: E402
from clothmocap_core import sequence as seqio  # noqa: E402
from clothmocap_segmentation.levelset import LevelSetParams, Segmenter  # noqa: E402
from clothmocap_segmentation.synthetic import iou  # noqa: E402

TARGET_MEAN = {'prior': 0.95, 'noprior': 0.90}
TARGET_WORST = 0.85
TARGET_MEDIAN_MS = 20.0
FAULT_TAIL = 3


def prior_function():
    """Return ``(name, priors)``: ``priors(subject, rig, camera_indices, root_pose, theta)``.

    The result is ``{camera_index: (h, w) uint8}``: the tracker's model (body + kinematically
    draped garment, ``clothmocap_tracker.prior``) projected at the given pose, posed and draped
    once per frame and rasterised per camera; without the tracker package, the body only.
    """
    from clothmocap_core.raster import silhouette
    try:
        from clothmocap_tracker.prior import model_mesh
        name = 'model'
    except ImportError:
        model_mesh = None
        name = 'body-only'

    def priors(subject, rig, camera_indices, root_pose, joint_angles):
        if model_mesh is not None:
            vertices, faces = model_mesh(subject, root_pose, joint_angles)
        else:
            vertices, faces = subject.pose(root_pose, joint_angles), subject.faces
        return {k: silhouette(rig.cameras[k], vertices, faces) for k in camera_indices}

    return name, priors


def read_faults(seq_dir, stamps, cameras):
    """Return {camera: set of faulted frame indices} from the faults file, if any.

    Accepts ``faults.yaml``/``faults.json`` holding a list (or ``{'faults': [...]}``) of entries
    with ``frame`` or ``frames`` (indices) or ``stamp``/``stamp_ns`` and an optional
    ``camera`` (all cameras when absent).
    """
    out = {c: set() for c in cameras}
    for name in ('faults.yaml', 'faults.yml', 'faults.json'):
        path = os.path.join(seq_dir, name)
        if not os.path.exists(path):
            continue
        with open(path) as f:
            if name.endswith('json'):
                doc = json.load(f)
            else:
                import yaml
                doc = yaml.safe_load(f)
        entries = doc.get('faults', []) if isinstance(doc, dict) else (doc or [])
        index = {int(t): i for i, t in enumerate(stamps)}
        for k, entry in enumerate(entries):
            if not isinstance(entry, dict):
                raise ValueError(f'{path}: faults[{k}] is not a mapping')
            frames = entry.get('frames', [entry['frame']] if 'frame' in entry else [])
            if 'stamp' in entry or 'stamp_ns' in entry:
                t = int(entry.get('stamp_ns', entry.get('stamp')))
                if t in index:
                    frames = list(frames) + [index[t]]
            cams = entry.get('camera', entry.get('cameras', cameras))
            cams = [cams] if isinstance(cams, str) else cams
            for c in cams:
                if c in out:
                    out[c].update(int(i) for i in frames)
    return out


def sample_plate(bag_dir, rig, cameras, n_frames, n_plate):
    """Return {camera: list of images} sampled uniformly over the sequence."""
    step = max(1, n_frames // max(n_plate, 1))
    plate = {c: [] for c in cameras}
    for i, (_, frame) in enumerate(seqio.iter_frames(bag_dir, rig, topics=('image_raw',))):
        if i % step:
            continue
        for c in cameras:
            img = frame.get((c, 'image_raw'))
            if img is not None and len(plate[c]) < n_plate:
                plate[c].append(img)
    return plate


def run_condition(seq, cameras, condition, plate, gt, faults, params, max_frames, prior_fn,
                  stride=1):
    """Segment one sequence under one condition; return {camera: result dict}."""
    rig = seq.rig
    index = {c.name: k for k, c in enumerate(rig.cameras)}
    segs = {}
    for c in cameras:
        cam = rig.camera(c)
        segs[c] = Segmenter(cam.width, cam.height, params)
        if plate.get(c):
            segs[c].learn_background(plate[c])
    gt_index = {int(t): i for i, t in enumerate(gt['stamps'])} if gt is not None else {}
    res = {c: {'iou': [], 'frame': [], 'ms': [], 'call_ms': [], 'prior_iou': []}
           for c in cameras}
    topics = ('image_raw', 'ground_truth/mask')
    for f, (stamp, frame) in enumerate(seqio.iter_frames(seq.bag_dir, rig, topics=topics)):
        if max_frames and f >= max_frames:
            break
        if f % stride:
            continue
        priors = {}
        if condition == 'prior' and int(stamp) in gt_index:
            g = gt_index[int(stamp)]
            priors = prior_fn(seq.subject, rig, [index[c] for c in cameras],
                              gt['M_root'][g], np.nan_to_num(gt['theta'][g]))
        for c in cameras:
            img = frame.get((c, 'image_raw'))
            truth = frame.get((c, 'ground_truth/mask'))
            if img is None:
                continue
            prior = priors.get(index[c])
            if prior is not None:
                prior = np.asarray(prior)
                prior = prior.astype(np.uint8) * 255 if prior.dtype == bool else prior
            t0 = time.perf_counter()
            try:
                mask = segs[c].segment(img, prior)
            except ValueError as err:
                print(f'  {c} frame {f}: rejected: {err}')
                continue
            call = time.perf_counter() - t0
            segs[c].wait()
            res[c]['call_ms'].append(1e3 * call)
            res[c]['ms'].append(1e3 * call + segs[c].last_update_ms)
            if truth is not None:
                res[c]['iou'].append(iou(mask, truth))
                res[c]['frame'].append(f)
                if prior is not None:
                    res[c]['prior_iou'].append(iou(prior, truth))
    for c in cameras:
        r = res[c]
        bad = set()
        for i in faults.get(c, ()):
            bad.update(range(i, i + FAULT_TAIL + 1))
        clean = [v for v, fr in zip(r['iou'], r['frame']) if fr not in bad]
        r['mean'] = float(np.mean(r['iou'])) if r['iou'] else float('nan')
        r['prior_mean'] = float(np.mean(r['prior_iou'])) if r['prior_iou'] else float('nan')
        r['worst'] = float(np.min(clean)) if clean else float('nan')
        r['worst_frame'] = (r['frame'][r['iou'].index(r['worst'])] if clean else -1)
        ms = np.array(r['ms'])
        r['first_ms'] = float(ms[0]) if ms.size else float('nan')
        r['median_ms'] = float(np.median(ms[1:])) if ms.size > 1 else float('nan')
        r['p95_ms'] = float(np.percentile(ms[1:], 95)) if ms.size > 1 else float('nan')
        r['call_ms'] = (float(np.median(r['call_ms'][1:])) if len(r['call_ms']) > 1
                        else float('nan'))
    return res


def main(argv=None):
    """Run the benchmark and print one line per sequence, condition and camera."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--bags', default=os.environ.get('BAGS_DIR', os.path.join(ROOT, 'bags')))
    ap.add_argument('--seq', nargs='*', help='sequence names (default: all under --bags)')
    ap.add_argument('--cameras', nargs='*', help='camera names (default: all)')
    ap.add_argument('--conditions', nargs='*', default=['prior', 'noprior'],
                    choices=['prior', 'noprior'])
    ap.add_argument('--max-frames', type=int, default=0, help='0 = all frames')
    ap.add_argument('--stride', type=int, default=1,
                    help='segment every this many frames only (quick runs; 1 = all)')
    ap.add_argument('--set', nargs='*', default=[], metavar='NAME=VALUE',
                    help='override LevelSetParams fields, e.g. --set scale=1.0 nu=0.3')
    ap.add_argument('--plate-frames', type=int, default=0,
                    help='frames sampled over the whole sequence for a background plate '
                         '(uses future frames; 0 = learn online only, as the node)')
    ap.add_argument('--plate-for', nargs='*', default=['noprior'],
                    choices=['prior', 'noprior'],
                    help='conditions that use the plate; the others learn the background '
                         'online from pixels far from the contour and the prior')
    ap.add_argument('--json', help='also write the results to this file')
    args = ap.parse_args(argv)

    names = args.seq or sorted(os.path.basename(os.path.dirname(p)) for p in
                               glob.glob(os.path.join(args.bags, '*', 'rig.yaml')))
    if not names:
        print(f'segmentation bench: no sequence under {args.bags}/ (run `make bags`)')
        return 2
    prior_name, prior_fn = prior_function()
    try:
        overrides = parse_overrides(args.set)
        params = LevelSetParams(**overrides)
    except (TypeError, ValueError) as err:
        ap.error(f'--set: {err}')
    print(f'prior source: {prior_name}; params: scale={params.scale} '
          f'iterations={params.iterations} nu={params.nu} lambda={params.prior_lambda} '
          f'bins={params.bins} {overrides or ""}; stride={args.stride}; '
          f'background plate ({args.plate_frames} frames) for: '
          f'{" ".join(args.plate_for) or "none"}, others online')
    print(f'{"sequence":24s} {"cond":8s} {"cam":6s} {"mean":>6s} {"worst":>6s} {"@frame":>6s} '
          f'{"first":>7s} {"median":>7s} {"p95":>7s} {"call":>7s} {"prior":>6s}  verdict')
    results = {}
    all_ok = True
    for name in names:
        seq_dir = os.path.join(args.bags, name)
        seq = seqio.load_sequence(seq_dir, check_images=False)
        cameras = args.cameras or list(seq.rig.names)
        gt = seqio.read_ground_truth(seq.bag_dir) if seq.bag.has_ground_truth else None
        faults = read_faults(seq_dir, seq.bag.stamps, cameras)
        for f, what in seq.bag.defects.items():
            for c in cameras:
                if any(c in w for w in what) or not any(k in ' '.join(what) for k in cameras):
                    faults[c].add(int(f))
        n = seq.bag.n_frames
        if args.max_frames:
            n = min(args.max_frames, n)
        plate = (sample_plate(seq.bag_dir, seq.rig, cameras, n, args.plate_frames)
                 if args.plate_frames else {})
        for cond in args.conditions:
            res = run_condition(seq, cameras, cond, plate if cond in args.plate_for else {},
                                gt, faults, params, args.max_frames, prior_fn, args.stride)
            for c in cameras:
                r = res[c]
                ok = (r['mean'] >= TARGET_MEAN[cond] and r['worst'] >= TARGET_WORST
                      and r['median_ms'] <= TARGET_MEDIAN_MS)
                all_ok &= ok
                print(f'{name:24s} {cond:8s} {c:6s} {r["mean"]:6.3f} {r["worst"]:6.3f} '
                      f'{r["worst_frame"]:6d} {r["first_ms"]:6.1f}ms {r["median_ms"]:5.1f}ms '
                      f'{r["p95_ms"]:5.1f}ms {r["call_ms"]:5.1f}ms {r["prior_mean"]:6.3f}  '
                      f'{"ok" if ok else "MISS"}',
                      flush=True)
                results.setdefault(name, {}).setdefault(cond, {})[c] = {
                    k: r[k] for k in ('mean', 'worst', 'worst_frame', 'first_ms', 'median_ms',
                                      'p95_ms', 'call_ms', 'prior_mean')}
    if args.json:
        with open(args.json, 'w') as f:
            json.dump({'prior_source': prior_name, 'results': results}, f, indent=1)
    print(f'targets: mean IoU >= {TARGET_MEAN["prior"]} (prior) / {TARGET_MEAN["noprior"]} '
          f'(noprior), worst >= {TARGET_WORST} outside faults, median <= {TARGET_MEDIAN_MS} ms: '
          f'{"all met" if all_ok else "NOT all met"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
