#!/usr/bin/env python3
"""Experiment: the paper's Fig. 5 loop inside each frame, in one process.

The node graph segments each frame once, against the shape prior the tracker *predicted* from
the previous frame, and then registers.  Once the subject moves, the segmentation follows the
lagging prediction and the track drifts.  Fig. 5 of the paper iterates segmentation and
registration within a frame until steady.  This script measures that on a sequence:

1. segment every camera against the predicted prior with a weak prior weight (``--lambda1``);
2. track;
3. rasterize the model at the new estimate, segment the same images again with ``--lambda2``
   and track again from the tracker's state before this frame; repeat for ``--rounds`` rounds
   in all (:class:`clothmocap_tracker.inframe.InFrameLoop`, as the tracker node does).

It prints per-frame silhouette IoU and errors, then RMS of the root position (pelvis joint),
knee and hip flexion.  ``--rounds 1 --lambda1 0.2`` is what ``clothmocap run`` does today.

Usage::

    python bench/fig5_rounds.py bags/skirt_walking --frames 120 --rounds 3 --lambda1 0.09
"""

import argparse
import dataclasses
import time

import numpy as np

from clothmocap_core.sequence import iter_frames, load_sequence, read_ground_truth
from clothmocap_segmentation.levelset import LevelSetParams, Segmenter
from clothmocap_tracker.inframe import InFrameLoop
from clothmocap_tracker.tracker import Tracker, TrackerParams


def _segment_all(rig, segmenters, frame, priors, gt_masks):
    masks, ious = {}, []
    for cam in rig.cameras:
        masks[cam.name] = segmenters[cam.name].segment(frame.get((cam.name, 'image_raw')),
                                                       priors.get(cam.name))
        g, a = gt_masks[cam.name], masks[cam.name] > 0
        ious.append((a & g).sum() / max((a | g).sum(), 1))
    return masks, float(np.mean(ious))


def _overrides(items):
    """Return {name: value} from NAME=VALUE strings (values parsed as YAML)."""
    import yaml
    out = {}
    for item in items:
        name, _, text = item.partition('=')
        value = yaml.safe_load(text)
        if isinstance(value, str):
            try:
                value = float(value)       # YAML 1.1 reads 2e-4 as a string
            except ValueError:
                pass
        out[name] = tuple(value) if isinstance(value, list) else value
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('seq', nargs='?', default='bags/shorts_walking',
                    help='sequence directory with ground truth (default: %(default)s, '
                    'from make bags)')
    ap.add_argument('--frames', type=int, default=60)
    ap.add_argument('--rounds', type=int, default=3, help='segment+track rounds per frame')
    ap.add_argument('--lambda1', type=float, default=0.09,
                    help='prior weight of the first round (against the prediction)')
    ap.add_argument('--lambda2', type=float, default=0.2,
                    help='prior weight of the later rounds (against the current estimate)')
    ap.add_argument('--seg-set', nargs='*', default=[], metavar='NAME=VALUE',
                    help='override LevelSetParams fields (all rounds)')
    ap.add_argument('--tracker-set', nargs='*', default=[], metavar='NAME=VALUE',
                    help='override TrackerParams fields')
    args = ap.parse_args()
    seg_set = _overrides(args.seg_set)
    tracker_set = _overrides(args.tracker_set)

    seq = load_sequence(args.seq, check_images=False)
    rig = seq.rig
    gt = read_ground_truth(seq.bag_dir)
    gi = {int(t): k for k, t in enumerate(gt['stamps'])}
    p1 = dataclasses.replace(LevelSetParams(**seg_set), prior_lambda=args.lambda1)
    segmenters = {c.name: Segmenter(c.width, c.height, p1) for c in rig.cameras}
    tracker = Tracker(rig, seq.subject, TrackerParams(**tracker_set))
    loop = InFrameLoop(tracker, rounds=args.rounds - 1, prior_lambda=args.lambda2,
                       seg_params=LevelSetParams(**seg_set))
    pelvis = np.append(seq.subject.joints['pelvis'], 1.0)
    priors, errors, ious = {}, [], []
    t0 = time.perf_counter()
    frames = iter_frames(seq.bag_dir, rig, topics=('image_raw', 'ground_truth/mask'))
    for k, (stamp, frame) in enumerate(frames):
        if k >= args.frames:
            break
        gt_masks = {c.name: frame[(c.name, 'ground_truth/mask')] > 0 for c in rig.cameras}
        masks, iou = _segment_all(rig, segmenters, frame, priors, gt_masks)
        images = {c.name: frame.get((c.name, 'image_raw')) for c in rig.cameras}
        res = loop.track(masks, stamp, images=images)
        refined = getattr(res, 'refined', None)
        if refined:
            iou = float(np.mean([((refined[n] > 0) & g).sum() / max(((refined[n] > 0) | g).sum(),
                                                                    1)
                                 for n, g in gt_masks.items() if refined.get(n) is not None]))
        priors = tracker.predict_priors()
        k_gt = gi[int(stamp)]
        G, th = gt['M_root'][k_gt], gt['theta'][k_gt]
        dp = np.linalg.norm((res.M_root @ pelvis - G @ pelvis)[:3]) * 1000.0
        e = np.degrees(res.theta - th)
        errors.append([dp, e[3], e[8], e[0], e[5]])
        ious.append(iou)
        if k % 5 == 0:
            print(f'{k:4d} IoU {iou:.3f} root {dp:6.1f} mm knee {e[3]:6.1f} {e[8]:6.1f} '
                  f'hip flexion {e[0]:6.1f} {e[5]:6.1f} deg', flush=True)
    E = np.array(errors)
    print(f'{args.seq}: {len(E)} frames, rounds {args.rounds}, lambda {args.lambda1}/'
          f'{args.lambda2}: root RMS {np.sqrt((E[:, 0] ** 2).mean()):.1f} mm, knee RMS '
          f'{np.sqrt((E[:, 1:3] ** 2).mean()):.2f} deg, hip flexion RMS '
          f'{np.sqrt((E[:, 3:5] ** 2).mean()):.2f} deg, mean IoU {np.mean(ious):.3f}, '
          f'{(time.perf_counter() - t0) / max(len(E), 1):.2f} s/frame')


if __name__ == '__main__':
    main()
