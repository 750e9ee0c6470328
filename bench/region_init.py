#!/usr/bin/env python3
"""Accuracy and speed of the region-based standing-start initialization over the suite.

For every sequence ``<bags>/<name>/`` and ``<bags>/untuned/<name>/`` (``bag/``, ``rig.yaml``,
``subject.yaml``) :func:`clothmocap_tracker.region_init.initialize_from_images` is run on the
camera images of frame 0 and of frames 0-4 combined, and compared with
``/ground_truth/root_pose``: the position error of the pelvis joint (``M_root * joints.pelvis``,
mm) and the heading error (degrees, the model x axis about world z), with the time per init
(the model preparation, the garment draping, timed separately: it is done once per subject).
Targets: < 50 mm and < 15 deg on every sequence, < 2 s per init.

Usage::

    python bench/region_init.py [--bags bags] [--seq NAME ...] [--frames 1 5]
                                [--combine median|sum] [--json FILE]
"""

import argparse
import glob
import json
import math
import os
import sys
import time

import numpy as np

from clothmocap_core import kinematics as kin
from clothmocap_core.rig import load_rig
from clothmocap_core.sequence import iter_frames, read_ground_truth
from clothmocap_core.subject import load_subject
from clothmocap_tracker.region_init import initialize_from_images, RegionInitParams, RegionModel

POS_TARGET_MM = 50.0
HEADING_TARGET_DEG = 15.0
TIME_TARGET_S = 2.0


def sequences(bags, names):
    """Return the sequence directories under ``bags`` and ``bags/untuned``."""
    dirs = sorted(glob.glob(os.path.join(bags, '*', 'bag')))
    dirs += sorted(glob.glob(os.path.join(bags, 'untuned', '*', 'bag')))
    dirs = [os.path.dirname(d) for d in dirs]
    if names:
        dirs = [d for d in dirs if os.path.basename(d) in names]
    return dirs


def first_frames(seq, rig, n):
    """Return the images of the first ``n`` frames (list of dict camera -> array) and stamps."""
    frames, stamps = [], []
    for stamp, frame in iter_frames(os.path.join(seq, 'bag'), rig):
        frames.append({cam: img for (cam, _), img in frame.items()})
        stamps.append(stamp)
        if len(frames) >= n:
            break
    return frames, stamps


def errors(subject, M, M_gt):
    """Return (pelvis position error mm, heading error deg)."""
    pel = np.asarray(subject.joints['pelvis'])[None]
    e = np.linalg.norm(kin.transform_points(M, pel)[0] - kin.transform_points(M_gt, pel)[0])
    h = math.atan2(M[1, 0], M[0, 0])
    h_gt = math.atan2(M_gt[1, 0], M_gt[0, 0])
    dh = (h - h_gt + math.pi) % (2 * math.pi) - math.pi
    return 1000.0 * e, abs(math.degrees(dh))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--bags', default='bags')
    ap.add_argument('--seq', nargs='*', default=None)
    ap.add_argument('--frames', nargs='*', type=int, default=[1, 5],
                    help='numbers of standing frames combined per init')
    ap.add_argument('--combine', default='median', choices=('median', 'sum'),
                    help='how several frames are combined (RegionInitParams.combine)')
    ap.add_argument('--json', default=None, help='write the rows here')
    args = ap.parse_args(argv)
    params = RegionInitParams(combine=args.combine)
    rows = []
    warm = True
    print(f'{"sequence":28s} {"frames":>6s} {"pos mm":>8s} {"head deg":>8s} {"margin":>8s} '
          f'{"time s":>7s} {"model s":>7s}')
    for seq in sequences(args.bags, args.seq):
        name = os.path.relpath(seq, args.bags)
        rig = load_rig(os.path.join(seq, 'rig.yaml'))
        subject = load_subject(os.path.join(seq, 'subject.yaml'))
        gt = read_ground_truth(os.path.join(seq, 'bag'))
        frames, stamps = first_frames(seq, rig, max(args.frames))
        t0 = time.perf_counter()
        model = RegionModel(subject, params)
        t_model = time.perf_counter() - t0
        if warm:  # the numba kernels compile (or load from cache) on the first call
            t0 = time.perf_counter()
            initialize_from_images(rig, subject, frames[:1], params, model=model)
            print(f'first call (numba compile or cache load): {time.perf_counter() - t0:.2f} s')
            warm = False
        for n in args.frames:
            res = initialize_from_images(rig, subject, frames[:n], params, model=model)
            i = int(np.searchsorted(gt['stamps'], stamps[0]))
            pos, head = errors(subject, res.M_root, gt['M_root'][i])
            ok = pos < POS_TARGET_MM and head < HEADING_TARGET_DEG and res.time < TIME_TARGET_S
            rows.append({'sequence': name, 'frames': n, 'position_mm': pos, 'heading_deg': head,
                         'margin': res.heading_margin, 'time_s': res.time,
                         'model_time_s': t_model, 'ok': ok})
            print(f'{name:28s} {n:6d} {pos:8.1f} {head:8.2f} {res.heading_margin:8.1f} '
                  f'{res.time:7.2f} {t_model:7.2f} {"" if ok else "FAIL"}', flush=True)
    if not rows:
        print(f'no sequences under {args.bags}', file=sys.stderr)
        return 2
    for n in args.frames:
        r = [x for x in rows if x['frames'] == n]
        print(f'frames={n}: {sum(x["ok"] for x in r)}/{len(r)} within targets; max position '
              f'{max(x["position_mm"] for x in r):.1f} mm, max heading '
              f'{max(x["heading_deg"] for x in r):.2f} deg, max time '
              f'{max(x["time_s"] for x in r):.2f} s')
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(rows, f, indent=1)
    return 0 if all(x['ok'] for x in rows) else 1


if __name__ == '__main__':
    sys.exit(main())
