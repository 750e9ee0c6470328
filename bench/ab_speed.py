#!/usr/bin/env python3
"""Interleaved A/B timing of two configurations of the in-process pipeline.

Two :class:`clothmocap_bringup.inprocess.Pipeline` objects (the segmentation and tracker
cores, as ``bench/fig5_rounds.py`` and the graph run them) share one process and alternate
frame by frame on the same images (which of the two goes first alternates too), so the drift
of this machine's speed between runs (the same configuration has measured 382 and 512 ms per
frame in two runs) hits both alike.
Configuration A is the defaults plus ``--a-*`` overrides, B the defaults plus ``--b-*``;
without options the two are the same (an A/A run: the estimates must be equal).  (Until
session 18 B's ``refine_trial_passes`` defaulted to 0, full trial registrations, so an A/B of
anything else also compared the trial passes unless ``--b-trial-passes 1`` was given.)
Printed: median and mean
segmentation and tracker time per frame of each (the first ``--warmup`` frames, start-up and
initialization, not counted), B relative to A, and the largest difference of the estimates
(0 when B should give the same answer).

Usage::

    python bench/ab_speed.py [SEQ] [--frames 40] [--b-trial-passes 0]
    python bench/ab_speed.py bags/shorts_knee_bending --b-tracker-set wind_samples=0
"""

import argparse
import itertools
import os

import numpy as np

from clothmocap_bringup.inprocess import Pipeline, parse_overrides
from clothmocap_core.sequence import load_sequence
from clothmocap_segmentation.levelset import LevelSetParams
from clothmocap_tracker.tracker import TrackerParams
from graph import obtain_sequence   # bench/graph.py: generates bags/<name> if missing


def _pipeline(seq, args, side):
    seg_set = parse_overrides(getattr(args, f'{side}_seg_set'))
    tracker_set = parse_overrides(getattr(args, f'{side}_tracker_set'))
    passes = getattr(args, f'{side}_trial_passes')
    refine_set = dict(seg_set, **parse_overrides(getattr(args, f'{side}_refine_seg_set')))
    return Pipeline(
        seq, seg_params=LevelSetParams(**seg_set), refine_seg_params=LevelSetParams(**refine_set),
        tracker_params=TrackerParams(**tracker_set),
        refine_trial_passes=passes,
        refine_workers=getattr(args, f'{side}_workers'),
        refine_trial_wind=getattr(args, f'{side}_trial_wind'),
        refine_leg_search=getattr(args, f'{side}_leg_search'),
        refine_skip_fraction=getattr(args, f'{side}_skip_fraction'),
        refine_processes=getattr(args, f'{side}_processes'))


def _alternating(frames_a, frames_b):
    """Yield ``(frame_a, frame_b)`` pairs, A's frame run first on even frames, B's on odd ones.

    A frame's tail (deferred background updates, garbage collection) may still run when the
    other configuration starts its frame; alternating the order makes any such effect hit both
    alike.  (With A always first, two runs of the same pair of configurations, swapped between
    A and B, disagreed: B / A 1.037 and 1.256; the same configuration on both sides gave
    1.001.)
    """
    for k in itertools.count():
        if k % 2 == 0:
            fa = next(frames_a, None)
            fb = next(frames_b, None)
        else:
            fb = next(frames_b, None)
            fa = next(frames_a, None)
        if fa is None or fb is None:
            return
        yield fa, fb


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('seq', nargs='?', help='sequence directory (default: bags/'
                    'shorts_knee_bending, generated with the studio if missing)')
    ap.add_argument('--frames', type=int, default=40)
    ap.add_argument('--warmup', type=int, default=5, help='frames run first, not counted')
    for side in ('a', 'b'):
        ap.add_argument(f'--{side}-seg-set', nargs='*', default=[], metavar='NAME=VALUE',
                        help=f'LevelSetParams overrides of {side.upper()} (all rounds)')
        ap.add_argument(f'--{side}-refine-seg-set', nargs='*', default=[], metavar='NAME=VALUE',
                        help=f'LevelSetParams overrides of {side.upper()}\'s refinement rounds '
                        'only (after the --seg-set ones)')
        ap.add_argument(f'--{side}-tracker-set', nargs='*', default=[], metavar='NAME=VALUE',
                        help=f'TrackerParams overrides of {side.upper()}')
        ap.add_argument(f'--{side}-trial-passes', type=int, default=None,
                        help='refine_trial_passes (0: as the frame\'s own registration; '
                        'default: the tracker node\'s)')
        ap.add_argument(f'--{side}-workers', type=int, default=2, help='refine_workers')
        ap.add_argument(f'--{side}-trial-wind', type=int, choices=(0, 1), default=None,
                        help='refine_trial_wind (default: the tracker node\'s)')
        ap.add_argument(f'--{side}-leg-search', type=int, choices=(0, 1), default=None,
                        help='refine_leg_search (default: the tracker node\'s)')
        ap.add_argument(f'--{side}-skip-fraction', type=float, default=None,
                        help='refine_skip_fraction (default: the tracker node\'s)')
        ap.add_argument(f'--{side}-processes', type=int, default=None,
                        help='refine_processes (default: the tracker node\'s)')
    args = ap.parse_args(argv)
    if args.seq is None:
        bags = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'bags')
        args.seq = obtain_sequence(argparse.Namespace(seq=None, bags=bags,
                                                      name='shorts_knee_bending', frames=None))
    seq = load_sequence(args.seq, check_images=False)
    try:
        a, b = _pipeline(seq, args, 'a'), _pipeline(seq, args, 'b')
    except (TypeError, ValueError) as err:
        ap.error(str(err))
    times = {'a': ([], []), 'b': ([], [])}
    diff = 0.0
    n = args.frames + args.warmup
    for fa, fb in _alternating(a.frames(n, topics=('image_raw',)),
                               b.frames(n, topics=('image_raw',))):
        if fa.index >= args.warmup:
            for side, f in (('a', fa), ('b', fb)):
                times[side][0].append(f.seg_seconds)
                times[side][1].append(f.track_seconds)
        diff = max(diff, float(np.abs(fa.result.theta - fb.result.theta).max()),
                   float(np.abs(fa.result.M_root - fb.result.M_root).max()))
    stats = {}
    for side in ('a', 'b'):
        seg, trk = (np.array(v) * 1e3 for v in times[side])
        stats[side] = np.median(trk)
        print(f'{side.upper()}: segmentation median {np.median(seg):.0f} ms (mean '
              f'{seg.mean():.0f}), tracker median {np.median(trk):.0f} ms (mean {trk.mean():.0f})'
              f' per frame over {len(trk)} frames')
    print(f'B / A tracker median: {stats["b"] / stats["a"]:.3f}; largest estimate difference '
          f'{diff:.3g} (rad or m)')


if __name__ == '__main__':
    main()
