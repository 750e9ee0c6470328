#!/usr/bin/env python3
"""Whole-graph speed: ``clothmocap run`` (lockstep) against the same cores in one process.

1. **Graph**: the wall clock of ``clothmocap run <seq> --out <tmp> --no-report`` as a
   subprocess, start-up included (pre-flight, 4 segmentation nodes, tracker, player and
   recorder as separate processes over DDS, shutdown).
2. **In-process**: the same frames through ``clothmocap_segmentation.levelset.Segmenter`` (one
   per camera, fed the tracker's predicted shape prior as the nodes do) and
   ``clothmocap_tracker.tracker.Tracker`` called in one Python process, with its set-up (bag
   reading, model loading) included too.

Printed: frames per second of both, the graph's overhead over the in-process figure, the
graph's start-up time, and the hip/knee RMS of both against the ground truth (the graph must
give the same answer). Targets (issue 6): whole graph >= 3 frames/s; overhead < 15 %.

This machine's speed drifts between runs by more than the overhead target (the in-process
half has measured 58.6 and 65.8 s on the same code), so by default the in-process run
brackets the graph run, once before and once after (``--inprocess-runs 2``); the overhead is
against their mean, and their difference is printed as the drift.

The sequence is a 150-frame standard sequence (default ``shorts_knee_bending`` from
``bags/``), generated with the studio when it is missing.

Usage::

    python bench/graph.py [--bags bags] [--name shorts_knee_bending] [--seq DIR]
                          [--frames N] [--skip-inprocess] [--inprocess-runs N]
                          [--json out.json]
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
TARGET_FPS = 3.0
TARGET_OVERHEAD = 0.15


def _cli(*args):
    return [sys.executable, '-m', 'clothmocap_bringup.cli', *args]


def obtain_sequence(args):
    """Return the sequence directory, generating it with the studio if needed."""
    if args.seq:
        return args.seq
    seq = os.path.join(args.bags, args.name)
    manifest = os.path.join(args.bags, f'{args.name}.yaml')
    if not os.path.isfile(os.path.join(seq, 'bag', 'metadata.yaml')):
        print(f'bench/graph: generating {seq} from {manifest}', flush=True)
        cmd = _cli('studio', 'generate', manifest, seq, '--overwrite')
        if args.frames:
            cmd += ['--frames', str(args.frames)]
        subprocess.run(cmd, check=True)
    return seq


def run_graph(seq, out):
    """Run ``clothmocap run``; return (wall seconds, run.json summary)."""
    t0 = time.perf_counter()
    r = subprocess.run(_cli('run', seq, '--out', out, '--overwrite', '--no-report'),
                       stdout=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f'bench/graph: clothmocap run failed with status {r.returncode}\n'
                         f'{r.stdout}')
    with open(os.path.join(out, 'run.json')) as f:
        return wall, json.load(f)


def run_inprocess(seq_dir, max_frames=None):
    """Segment and track every frame in this process; return (wall s, estimates dict)."""
    t0 = time.perf_counter()
    from clothmocap_bringup.inprocess import Pipeline
    from clothmocap_core.kinematics import JOINT_NAMES
    from clothmocap_core.sequence import load_sequence
    # The nodes' defaults: the segmentation nodes', the tracker node's refine_rounds 2.
    pipeline = Pipeline(load_sequence(seq_dir))
    stamps, theta, roots = [], [], {}
    t_seg, t_track = [], []
    t_setup = time.perf_counter() - t0
    for f in pipeline.frames(max_frames or None):
        t_seg.append(f.seg_seconds)
        t_track.append(f.track_seconds)
        stamps.append(f.stamp)
        theta.append(np.asarray(f.result.theta, dtype=np.float64))
        roots[f.stamp] = np.asarray(f.result.M_root, dtype=np.float64)
    wall = time.perf_counter() - t0
    est = {'stamps': np.array(stamps, dtype=np.int64),
           'theta': np.array(theta).reshape(-1, len(JOINT_NAMES)), 'M_root': roots,
           'seg_ms_median': float(np.median(t_seg) * 1000) if t_seg else math.nan,
           'track_ms_median': float(np.median(t_track) * 1000) if t_track else math.nan}
    return wall, t_setup, est


def run_inprocess_fresh(seq_dir, max_frames=None):
    """Run :func:`run_inprocess` in a fresh Python process (imports and set-up paid alike).

    Returns
    -------
    dict
        ``wall_s``, ``setup_s``, ``frames``, ``hip_knee_rms_deg``, ``seg_ms_median``,
        ``track_ms_median``.
    """
    with tempfile.TemporaryDirectory(prefix='bench_graph_inprocess_') as tmp:
        path = os.path.join(tmp, 'figures.json')
        cmd = [sys.executable, os.path.abspath(__file__), '--seq', seq_dir,
               '--inprocess-only', path]
        if max_frames:
            cmd += ['--max-frames', str(max_frames)]
        r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        if r.returncode != 0:
            raise SystemExit(f'bench/graph: the in-process run failed with status '
                             f'{r.returncode}\n{r.stdout}')
        with open(path) as f:
            return json.load(f)


def _inprocess_only(seq_dir, path, max_frames):
    wall, setup, est = run_inprocess(seq_dir, max_frames=max_frames)
    with open(path, 'w') as f:
        json.dump({'wall_s': wall, 'setup_s': setup, 'frames': int(len(est['stamps'])),
                   'hip_knee_rms_deg': hip_knee_rms(seq_dir, est),
                   'seg_ms_median': est['seg_ms_median'],
                   'track_ms_median': est['track_ms_median']}, f)
    return 0


def hip_knee_rms(seq_dir, est):
    """Return the hip/knee RMS error in degrees against the ground truth (NaN without)."""
    from clothmocap_bringup.report import joint_errors
    from clothmocap_core.kinematics import JOINT_NAMES
    from clothmocap_core.sequence import read_ground_truth
    gt = read_ground_truth(os.path.join(seq_dir, 'bag'))
    if not len(gt['stamps']):
        return math.nan
    errs = joint_errors(est, gt)
    cols = [i for i, n in enumerate(JOINT_NAMES) if 'ankle' not in n]
    e = errs['err_deg'][:, cols]
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e ** 2))) if e.size else math.nan


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--bags', default=os.path.join(ROOT, 'bags'))
    p.add_argument('--name', default='shorts_knee_bending',
                   help='standard sequence (bags/<name>.yaml; 150 frames)')
    p.add_argument('--seq', help='use this sequence directory instead')
    p.add_argument('--frames', type=int, help='generate with this many frames')
    p.add_argument('--skip-inprocess', action='store_true')
    p.add_argument('--inprocess-runs', type=int, default=2, choices=(1, 2),
                   help='in-process runs: 2 = before and after the graph (default), 1 = after')
    p.add_argument('--json', help='also write the figures to this file')
    p.add_argument('--inprocess-only', metavar='JSON', help=argparse.SUPPRESS)
    p.add_argument('--max-frames', type=int, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.inprocess_only:      # one in-process run (a child of the benchmark)
        return _inprocess_only(args.seq, args.inprocess_only, args.max_frames)

    from clothmocap_bringup.report import read_estimates
    seq = obtain_sequence(args)
    inprocess = []      # run_inprocess_fresh figures per in-process run
    if not args.skip_inprocess and args.inprocess_runs == 2:
        print('bench/graph: the frames in one process (before the graph) ...', flush=True)
        inprocess.append(run_inprocess_fresh(seq))
    with tempfile.TemporaryDirectory(prefix='bench_graph_') as tmp:
        out = os.path.join(tmp, 'run')
        print(f'bench/graph: clothmocap run {seq} (lockstep) ...', flush=True)
        g_wall, summary = run_graph(seq, out)
        frames = summary['frames_done']
        g_est = read_estimates(os.path.join(out, 'bag'))
    figures = {
        'sequence': seq, 'frames': frames, 'frames_total': summary['frames_total'],
        'graph_wall_s': g_wall, 'graph_fps': frames / g_wall,
        'graph_startup_s': summary.get('startup_s'),
        'graph_fps_after_startup': frames / (summary['wall_s'] - summary.get('startup_s', 0)),
        'graph_outcomes': summary['outcomes'], 'graph_timeouts': summary['timeouts'],
        'graph_hip_knee_rms_deg': hip_knee_rms(seq, g_est),
        'graph_latency_ms': summary.get('latency_ms', {}),
        'graph_phases_s': {k: summary.get(k)
                           for k in ('preflight_s', 'startup_s', 'play_s', 'shutdown_s')},
    }
    if not args.skip_inprocess:
        print('bench/graph: the same frames in one process ...', flush=True)
        inprocess.append(run_inprocess_fresh(seq, max_frames=frames))
        if inprocess[0]['frames'] != inprocess[-1]['frames']:
            inprocess = inprocess[-1:]    # the graph did fewer frames: compare those only
        walls = [r['wall_s'] for r in inprocess]
        i_wall = float(np.mean(walls))
        last = inprocess[-1]
        figures.update(inprocess_wall_s=i_wall, inprocess_walls_s=walls,
                       inprocess_setup_s=last['setup_s'],
                       inprocess_fps=last['frames'] / i_wall,
                       inprocess_hip_knee_rms_deg=last['hip_knee_rms_deg'],
                       inprocess_seg_ms_median=last['seg_ms_median'],
                       inprocess_track_ms_median=last['track_ms_median'],
                       overhead=g_wall / i_wall - 1.0)
    f = figures
    print()
    print(f'sequence: {seq} ({f["frames"]}/{f["frames_total"]} frames done in the graph, '
          f'{f["graph_timeouts"]} timeouts)')
    print(f'graph (clothmocap run, start-up included): {f["graph_wall_s"]:.1f} s = '
          f'{f["graph_fps"]:.2f} frames/s  [target >= {TARGET_FPS:g}: '
          f'{"PASS" if f["graph_fps"] >= TARGET_FPS else "FAIL"}]')
    print(f'  start-up {f["graph_startup_s"]:.1f} s; after start-up '
          f'{f["graph_fps_after_startup"]:.2f} frames/s; hip/knee RMS '
          f'{f["graph_hip_knee_rms_deg"]:.2f} deg')
    ph, lat = f['graph_phases_s'], f['graph_latency_ms']
    print('  phases: ' + ', '.join(f'{k[:-2]} {v:.1f} s' for k, v in ph.items() if v is not None))
    if lat:
        print(f'  per frame (median): image out -> status back {lat["round_trip_median"]:.0f} ms'
              f' = tracker node {lat["tracker_median"]:.0f} ms + segmentation nodes and '
              f'transport {lat["segmentation_and_transport_median"]:.0f} ms')
        if 'round_trip_mean' in lat:
            gap = (f'; status back -> next image out {lat["player_gap_mean"]:.0f} ms (median '
                   f'{lat["player_gap_median"]:.0f})' if 'player_gap_mean' in lat else '')
            print(f'  per frame (mean): image out -> status back {lat["round_trip_mean"]:.0f} '
                  f'ms, tracker node {lat["tracker_mean"]:.0f} ms{gap}')
    if 'overhead' in f:
        print(f'  in-process per frame (median): 4 x segmentation '
              f'{f["inprocess_seg_ms_median"]:.0f} ms + tracker and priors '
              f'{f["inprocess_track_ms_median"]:.0f} ms')
        walls = f['inprocess_walls_s']
        runs = (f' (mean of {len(walls)} runs, before / after the graph: '
                + ' / '.join(f'{w:.1f}' for w in walls) + ' s)') if len(walls) > 1 else ''
        print(f'in-process (segmentation + tracker cores, set-up included): '
              f'{f["inprocess_wall_s"]:.1f} s = {f["inprocess_fps"]:.2f} frames/s{runs} '
              f'(set-up {f["inprocess_setup_s"]:.1f} s); hip/knee RMS '
              f'{f["inprocess_hip_knee_rms_deg"]:.2f} deg')
        print(f'graph overhead: {100 * f["overhead"]:+.1f} %  [target < '
              f'{100 * TARGET_OVERHEAD:.0f} %: '
              f'{"PASS" if f["overhead"] < TARGET_OVERHEAD else "FAIL"}]')
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(figures, fh, indent=2, default=str)
    return 0


if __name__ == '__main__':
    sys.exit(main())
