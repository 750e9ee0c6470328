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

It prints per-frame (every ``--every``-th) silhouette IoU and errors (root position, knees,
hip flexions, pelvis tilt: the angle between the estimated and true root z axes), then RMS of
the root position (pelvis joint), knee and hip flexion.  The defaults (3 rounds, prior weights
0.09 / 0.2) are what ``clothmocap run`` does (the tracker node's ``refine_rounds`` 2);
``--rounds 1`` is the single pass.

``--oracle`` locates the errors that matter: the ground-truth masks are used inside the loop,
in every round, to edit the segmentation's output before the tracker sees it: ``fp`` deletes
its false positives farther than 2 px from the truth, ``fp-lower`` / ``fp-feet`` only those
in the lower half / bottom 15 % of the person's height (and below), ``fp-mid`` those between
the two (lower half, above the feet), ``fn`` fills its false negatives deeper than 2 px inside
the truth.  A diagnosis, never a result.

Usage::

    python bench/fig5_rounds.py bags/skirt_walking --frames 120 --rounds 3 --lambda1 0.09
    python bench/fig5_rounds.py bags/skirt_knee_pulling --frames 160 --oracle fp-lower
"""

import argparse
import dataclasses
import time

import cv2
import numpy as np

from clothmocap_bringup.inprocess import Pipeline, parse_overrides
import clothmocap_core.sequence as seqio
from clothmocap_core.sequence import load_sequence, read_ground_truth
from clothmocap_segmentation import levelset
from clothmocap_segmentation.levelset import LevelSetParams
from clothmocap_tracker.tracker import TrackerParams


def _iou(mask, truth):
    a = mask > 0
    return (a & truth).sum() / max((a | truth).sum(), 1)


ORACLES = ('fp', 'fp-lower', 'fp-mid', 'fp-feet', 'fn')


def oracle_edit(mask, truth, kind):
    """Return ``mask`` (uint8, 255 inside) edited with the ground truth ``truth`` (bool)."""
    g = truth.astype(np.uint8)
    kernel = np.ones((5, 5), np.uint8)
    m = mask > 0
    if kind == 'fn':
        m |= cv2.erode(g, kernel) > 0
    else:
        fp = m & (cv2.dilate(g, kernel) == 0)
        rows = np.flatnonzero(truth.any(axis=1))
        if kind != 'fp' and rows.size:
            frac = 0.5 if kind in ('fp-lower', 'fp-mid') else 0.15
            fp[:int(rows[-1] - frac * (rows[-1] - rows[0]))] = False
            if kind == 'fp-mid':
                fp[int(rows[-1] - 0.15 * (rows[-1] - rows[0])):] = False
        m &= ~fp
    return np.where(m, np.uint8(255), np.uint8(0))


def install_oracle(pipeline, kind):
    """Edit every segmentation of ``pipeline`` (both rounds) with the frame's ground truth."""
    frame = {}
    iter_frames = seqio.iter_frames

    def frames(*args, **kwargs):     # Pipeline.frames reads through this
        for stamp, msgs in iter_frames(*args, **kwargs):
            frame.clear()
            frame.update(msgs)
            yield stamp, msgs
    seqio.iter_frames = frames
    segment = levelset.Segmenter.segment

    def edited(seg, image, prior_mask=None):
        mask = segment(seg, image, prior_mask)
        for segs in (pipeline.segmenters, pipeline.loop.segmenters):
            name = next((n for n, s in segs.items() if s is seg), None)
            truth = frame.get((name, 'ground_truth/mask'))
            if name is not None and truth is not None and mask.any():
                return oracle_edit(mask, truth > 0, kind)
        return mask
    levelset.Segmenter.segment = edited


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
    ap.add_argument('--refine-set', nargs='*', default=[], metavar='NAME=VALUE',
                    help='override LevelSetParams fields of the later rounds only')
    ap.add_argument('--every', type=int, default=5, help='print every N-th frame')
    ap.add_argument('--oracle', choices=ORACLES,
                    help='edit the silhouettes with the ground truth (a diagnosis, see above)')
    ap.add_argument('--tracker-set', nargs='*', default=[], metavar='NAME=VALUE',
                    help='override TrackerParams fields')
    args = ap.parse_args()
    try:
        seg_set = parse_overrides(args.seg_set)
        refine_set = dict(seg_set, **parse_overrides(args.refine_set))
        tracker_set = parse_overrides(args.tracker_set)
    except ValueError as err:
        ap.error(str(err))

    seq = load_sequence(args.seq, check_images=False)
    rig = seq.rig
    gt = read_ground_truth(seq.bag_dir)
    gi = {int(t): k for k, t in enumerate(gt['stamps'])}
    pipeline = Pipeline(
        seq, seg_params=dataclasses.replace(LevelSetParams(**seg_set), prior_lambda=args.lambda1),
        tracker_params=TrackerParams(**tracker_set), refine_rounds=args.rounds - 1,
        refine_prior_lambda=args.lambda2, refine_seg_params=LevelSetParams(**refine_set),
        # The oracle edits Segmenter.segment in this process: the refinement segmenters too.
        refine_processes=0 if args.oracle else None)
    if args.oracle:
        install_oracle(pipeline, args.oracle)
    pelvis = np.append(seq.subject.joints['pelvis'], 1.0)
    errors, ious = [], []
    t0 = time.perf_counter()
    for f in pipeline.frames(args.frames, topics=('image_raw', 'ground_truth/mask')):
        k, stamp, res = f.index, f.stamp, f.result
        gt_masks = {c.name: f.frame[(c.name, 'ground_truth/mask')] > 0 for c in rig.cameras}
        # IoU of the last round's silhouettes (the first round's without refinement).
        masks = getattr(res, 'refined', None) or f.masks
        iou = float(np.mean([_iou(masks[n], g) for n, g in gt_masks.items()
                             if masks.get(n) is not None]))
        k_gt = gi[int(stamp)]
        G, th = gt['M_root'][k_gt], gt['theta'][k_gt]
        dp = np.linalg.norm((res.M_root @ pelvis - G @ pelvis)[:3]) * 1000.0
        # Pelvis tilt error: angle between the estimated and the true root z axes.
        tilt = np.degrees(np.arccos(np.clip(res.M_root[:3, 2] @ G[:3, 2], -1.0, 1.0)))
        e = np.degrees(res.theta - th)
        errors.append([dp, e[3], e[8], e[0], e[5]])
        ious.append(iou)
        if k % max(args.every, 1) == 0:
            print(f'{k:4d} IoU {iou:.3f} root {dp:6.1f} mm knee {e[3]:6.1f} {e[8]:6.1f} '
                  f'hip flexion {e[0]:6.1f} {e[5]:6.1f} deg tilt {tilt:5.1f} deg', flush=True)
    E = np.array(errors)
    oracle = f', oracle {args.oracle}' if args.oracle else ''
    print(f'{args.seq}: {len(E)} frames{oracle}, rounds {args.rounds}, lambda {args.lambda1}/'
          f'{args.lambda2}: root RMS {np.sqrt((E[:, 0] ** 2).mean()):.1f} mm, knee RMS '
          f'{np.sqrt((E[:, 1:3] ** 2).mean()):.2f} deg, hip flexion RMS '
          f'{np.sqrt((E[:, 3:5] ** 2).mean()):.2f} deg, mean IoU {np.mean(ious):.3f}, '
          f'{(time.perf_counter() - t0) / max(len(E), 1):.2f} s/frame')


if __name__ == '__main__':
    main()
