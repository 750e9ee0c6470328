#!/usr/bin/env python3
"""Per-stage time of the tracker core per frame, in one process (issue 5 item 5).

Runs the same loop as ``bench/fig5_rounds.py`` (segmentation against the predicted prior,
then :class:`clothmocap_tracker.inframe.InFrameLoop` with its refinement rounds) on the first
``--frames`` frames of a sequence and prints, per stage, the *exclusive* time per frame in ms
(a stage's time excludes the time of the other timed stages it calls) and how often it ran.
The stages are timed by wrapping the module functions in place; nothing in the tracker is
changed.  The first ``--warmup`` frames (start-up, region-based initialization, numba
compilation) are run but not counted.

``--dump out.npz`` saves every frame's ``M_root`` and ``theta`` and ``--compare ref.npz``
prints the largest difference against such a file (degrees for joints and root orientation,
millimetres for the root position at the pelvis joint), so that a speed-up can be checked
to leave the estimates unchanged.  ``--cprofile N`` prints the N functions with the largest
cumulative time instead of (in addition to) the stage table.

Usage::

    python bench/profile_tracker.py bags/shorts_walking --frames 20 --dump /tmp/before.npz
    python bench/profile_tracker.py bags/shorts_walking --frames 20 --compare /tmp/before.npz
"""

import argparse
import cProfile
import dataclasses
import functools
import pstats
import time

import numpy as np

from clothmocap_bringup.inprocess import parse_overrides, Pipeline
from clothmocap_core.sequence import load_sequence, read_ground_truth
from clothmocap_segmentation import levelset
from clothmocap_tracker import draping, inframe, pose, projection, tracker
from clothmocap_tracker import wind as windmod

# (label, owner, attribute): the timed stages.  Functions are replaced in the namespace they
# are called from (``from x import f`` copies the reference).
STAGES = (
    ('segment (level set)', levelset.Segmenter, 'segment'),
    ('image contour', tracker, 'image_contour'),
    ('project: rasterize', projection, 'rasterize'),
    ('project: contour lift', None, 'project_model'),
    ('camera step (project + pairs)', tracker, 'camera_step'),
    ('pose: world_joint_axes', pose, 'world_joint_axes'),
    ('pose: normal_equations', pose, 'normal_equations'),
    ('pose: floor_terms', pose, 'floor_terms'),
    ('pose: solve_step', pose, 'solve_step'),
    ('model posing', tracker.Tracker, 'posed_model'),
    ('cloth carry', draping.KinematicGarment, 'carry'),
    ('drape', draping.KinematicGarment, 'drape'),
    ('wind: apply_wind', windmod, 'apply_wind'),
    ('wind: mismatch', tracker.Tracker, '_mismatch'),
    ('wind: images', tracker.Tracker, '_wind_images'),
    ('quality / residual', tracker, 'model_residual_px'),
    ('body update', None, 'BodySurface.update'),
    ('priors (inframe + predict)', None, 'priors'),
    ('register (rest)', tracker.Tracker, '_register'),
    ('track (rest)', tracker.Tracker, 'track'),
)


class StageTimer:
    """Exclusive time and call counts of nested wrapped functions.

    ``clock`` is ``time.thread_time`` (CPU time of the calling thread: what a stage costs, not
    inflated when other processes share the cores) or ``time.perf_counter`` (wall).
    """

    def __init__(self, clock=time.thread_time):
        self.clock = clock
        self.total = {}
        self.calls = {}
        self.stack = []
        self.enabled = True

    def wrap(self, label, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            if not self.enabled:
                return fn(*args, **kwargs)
            self.stack.append(0.0)
            t0 = self.clock()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = self.clock() - t0
                child = self.stack.pop()
                self.total[label] = self.total.get(label, 0.0) + dt - child
                self.calls[label] = self.calls.get(label, 0) + 1
                if self.stack:
                    self.stack[-1] += dt
        return timed

    def reset(self):
        self.total.clear()
        self.calls.clear()


def install(timer):
    """Wrap the stages in place; return the timer."""
    for label, owner, name in STAGES:
        if name == 'project_model':
            # Called from tracker (registration, wind, outlier check) and inframe (priors).
            for mod in (tracker, inframe):
                mod.project_model = timer.wrap(label, projection.project_model)
            continue
        if name == 'BodySurface.update':
            from clothmocap_tracker import body
            body.BodySurface.update = timer.wrap(label, body.BodySurface.update)
            continue
        if name == 'priors':
            inframe.InFrameLoop.current_priors = timer.wrap(
                label, inframe.InFrameLoop.current_priors)
            tracker.Tracker.predict_priors = timer.wrap(label, tracker.Tracker.predict_priors)
            continue
        # tracker calls the pose functions through the module (posemod.f).
        setattr(owner, name, timer.wrap(label, getattr(owner, name)))
    return timer


def run(args, timer=None):
    seq = load_sequence(args.seq, check_images=False)
    gt = read_ground_truth(seq.bag_dir)
    gi = {int(t): k for k, t in enumerate(gt['stamps'])}
    pipeline = Pipeline(
        seq, seg_params=dataclasses.replace(levelset.LevelSetParams(), prior_lambda=args.lambda1),
        tracker_params=tracker.TrackerParams(**parse_overrides(args.set)),
        refine_rounds=args.rounds - 1, refine_prior_lambda=args.lambda2,
        refine_workers=args.workers,
        refine_processes=(None if args.no_stages else 0) if args.processes is None
        else args.processes)
    pelvis = np.append(seq.subject.joints['pelvis'], 1.0)
    Ms, ths, errs, walls, cpus = [], [], [], [], []
    if timer is not None and args.warmup == 0:
        timer.reset()
    for f in pipeline.frames(args.frames + args.warmup, topics=('image_raw',)):
        if timer is not None and f.index + 1 == args.warmup:
            timer.reset()              # before the first counted frame is computed
        res = f.result
        walls.append(f.seg_seconds + f.track_seconds)
        cpus.append(f.cpu_seconds)
        Ms.append(res.M_root.copy())
        ths.append(res.theta.copy())
        G, th = gt['M_root'][gi[f.stamp]], gt['theta'][gi[f.stamp]]
        dp = np.linalg.norm((res.M_root @ pelvis - G @ pelvis)[:3]) * 1000.0
        errs.append([dp, *np.degrees(res.theta - th)[[3, 8, 0, 5]]])
    n = len(walls) - args.warmup
    return dict(M=np.array(Ms), theta=np.array(ths), errors=np.array(errs),
                wall=np.array(walls[args.warmup:]), cpu=np.array(cpus[args.warmup:]),
                n=n, pelvis=pelvis)


def compare(out, ref_file):
    ref = np.load(ref_file)
    k = min(len(ref['theta']), len(out['theta']))
    if k == 0:
        print('compare: no common frames')
        return
    pel = out['pelvis']
    dth = np.degrees(np.abs(out['theta'][:k] - ref['theta'][:k]))
    dpos = np.linalg.norm(out['M'][:k] @ pel - ref['M'][:k] @ pel, axis=1) * 1000.0
    R = np.einsum('kji,kjl->kil', ref['M'][:k, :3, :3], out['M'][:k, :3, :3])
    drot = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    print(f'vs {ref_file} over {k} frames: max joint difference {dth.max():.4f} deg '
          f'(frame {int(dth.max(axis=1).argmax())}), max root position difference '
          f'{dpos.max():.3f} mm, max root orientation difference {drot.max():.4f} deg')


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('seq', nargs='?', default='bags/shorts_walking')
    ap.add_argument('--frames', type=int, default=20, help='frames counted')
    ap.add_argument('--warmup', type=int, default=1, help='frames run first, not counted')
    ap.add_argument('--rounds', type=int, default=3, help='segment+track rounds per frame')
    ap.add_argument('--lambda1', type=float, default=0.09)
    ap.add_argument('--lambda2', type=float, default=0.2)
    ap.add_argument('--dump', help='save M_root and theta per frame to this .npz')
    ap.add_argument('--compare', help='.npz from --dump to compare the estimates with')
    ap.add_argument('--cprofile', type=int, default=0, metavar='N',
                    help='profile with cProfile and print the top N functions (cumulative)')
    ap.add_argument('--no-stages', action='store_true', help='do not wrap the stages')
    ap.add_argument('--workers', type=int, default=1,
                    help='threads of the refinement rounds (the tracker node\'s '
                    'refine_workers); more than 1 needs --no-stages')
    ap.add_argument('--processes', type=int, default=None,
                    help='refine_processes (default: 0 for the stage table and --cprofile, '
                    'which see only this process; with --no-stages the tracker node\'s)')
    ap.add_argument('--set', nargs='*', default=[], metavar='NAME=VALUE',
                    help='override TrackerParams fields (as bench/tracking.py)')
    ap.add_argument('--clock', choices=('cpu', 'wall'), default='cpu',
                    help='stage times as CPU time of the thread (default; robust on a shared '
                    'machine) or wall clock')
    args = ap.parse_args()

    if args.workers > 1 and not (args.no_stages or args.cprofile):
        ap.error('--workers > 1 needs --no-stages (the stage timer is not thread-safe)')
    clock = time.thread_time if args.clock == 'cpu' else time.perf_counter
    timer = None if args.no_stages or args.cprofile else install(StageTimer(clock))
    if args.cprofile:
        prof = cProfile.Profile()
        out = prof.runcall(run, args, timer)
    else:
        out = run(args, timer)
    n = max(out['n'], 1)
    if timer is not None:
        print(f'{args.seq}: {out["n"]} frames (after {args.warmup} warm-up), rounds '
              f'{args.rounds}; exclusive {args.clock} time per frame:')
        total = float((out['cpu'] if args.clock == 'cpu' else out['wall']).sum())
        rows = sorted(timer.total.items(), key=lambda kv: -kv[1])
        for label, t in rows:
            print(f'  {label:30s} {1000 * t / n:8.1f} ms  {timer.calls[label] / n:7.1f} calls')
        rest = total - sum(timer.total.values())
        print(f'  {"(untimed: loop, bag reading)":30s} {1000 * rest / n:8.1f} ms')
    E = out['errors'][args.warmup:]
    print(f'wall {1000 * out["wall"].mean():.0f} ms/frame (median '
          f'{1000 * np.median(out["wall"]):.0f}), cpu {1000 * out["cpu"].mean():.0f} ms/frame '
          f'(median {1000 * np.median(out["cpu"]):.0f}); '
          f'root RMS {np.sqrt((E[:, 0] ** 2).mean()):.2f} mm, knee RMS '
          f'{np.sqrt((E[:, 1:3] ** 2).mean()):.3f} deg, hip flexion RMS '
          f'{np.sqrt((E[:, 3:5] ** 2).mean()):.3f} deg')
    if args.cprofile:
        pstats.Stats(prof).sort_stats('cumulative').print_stats(args.cprofile)
        pstats.Stats(prof).sort_stats('tottime').print_stats(args.cprofile)
    if args.dump:
        np.savez(args.dump, M=out['M'], theta=out['theta'], errors=out['errors'])
        print(f'saved {args.dump}')
    if args.compare:
        compare(out, args.compare)


if __name__ == '__main__':
    main()
