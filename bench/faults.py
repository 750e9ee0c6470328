#!/usr/bin/env python3
"""Benchmark: how the track copes with faulted images (issue 7, "faults in the data").

Runs the node graph's segmentation + tracker cores in one process
(:func:`clothmocap_bringup.inprocess.track_sequence`: the segmentation node's level set with
the tracker's predicted shape prior, the tracker node's Fig. 5 rounds) on studio sequences with
faults and prints, against the sequence's ground truth:

* corrupted frames (the paper's Fig. 7): per fault, the knee and hip errors from the fault to
  5 frames after it, whether they are back below the 95th percentile of the sequence's
  fault-free frames within 5 frames, whether the segmentation flagged the image as faulted and
  whether the tracker dropped the camera;
* a camera dark for 20 frames: knee, hip and root RMS over those frames against the tracker
  issue's targets (knee <= 3 deg, hip <= 4 deg, root <= 20 mm).

Default sequences: ``bags/skirt_walking`` (cam2 corrupted at frames 64, 65, 131) and a
dark-camera variant of it, generated into ``--tmp`` on first use (cam1 dark, frames 100-119);
skirt_walking is then the dark variant's control (same motion and images, no dark camera).
``--control`` gives any studio sequence with a dark camera such a control: its manifest
(``studio.yaml``) generated again without the dark faults.

Usage::

    python bench/faults.py [SEQ ...] [--control] [--frames N] [--tmp /tmp/clothmocap_faults]
                           [--json FILE]
"""

import argparse
import copy
import json
import os
import sys

import numpy as np
import yaml

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

DARK = {'camera': 'cam1', 'start': 100, 'frames': 20}


def _generate(doc, tmp):
    """Generate the studio manifest ``doc`` into ``tmp/<name>`` (kept if already there)."""
    from clothmocap_studio.sequence import Manifest, generate
    out = os.path.join(tmp, doc['name'])
    info = os.path.join(out, 'studio.yaml')
    if os.path.isfile(info):
        with open(info) as f:
            if (yaml.safe_load(f) or {}).get('manifest') == doc:
                return out
    os.makedirs(tmp, exist_ok=True)
    print(f'generating {out} ...', flush=True)
    generate(Manifest(doc, where=doc['name']), out, overwrite=True)
    return out


def make_dark_variant(tmp):
    """Generate ``bags/skirt_walking.yaml`` with a dark camera instead of corrupt frames."""
    with open(os.path.join(ROOT, 'bags', 'skirt_walking.yaml')) as f:
        doc = copy.deepcopy(yaml.safe_load(f))
    doc['name'] = 'skirt_walking_dark'
    doc['faults'] = {'dark': [dict(DARK)]}
    return _generate(doc, tmp)


def make_control(seq, tmp):
    """Generate studio sequence ``seq`` again without its dark faults; None if it has none."""
    info = os.path.join(seq, 'studio.yaml')
    if not os.path.isfile(info):
        return None
    with open(info) as f:
        doc = copy.deepcopy((yaml.safe_load(f) or {}).get('manifest') or {})
    faults = doc.get('faults') or {}
    if not faults.get('dark'):
        return None
    doc['faults'] = {k: v for k, v in faults.items() if k != 'dark'}
    doc['name'] = f'{doc.get("name", os.path.basename(os.path.normpath(seq)))}_control'
    return _generate(doc, tmp)


def run_one(seq, frames, window):
    from clothmocap_bringup import inprocess
    from clothmocap_core.sequence import load_sequence, read_ground_truth
    s = load_sequence(seq, check_images=False)
    faults = inprocess.read_faults(seq)
    names = ', '.join(f'{kind} {cam} frames {a}-{b}' for cam, kind, a, b in
                      inprocess.fault_events(faults, ('corrupt', 'dark', 'drop', 'duplicate')))
    print(f'== {seq}: {s.bag.n_frames} frames; faults: {names or "none"}', flush=True)

    def progress(k, res, dt):
        if k % 20 == 0:
            print(f'  frame {k:4d} ({dt:.2f} s)', flush=True)

    track = inprocess.track_sequence(seq, frames=frames, progress=progress)
    gt = read_ground_truth(s.bag_dir)
    err = inprocess.frame_errors(track, gt, s.subject.joints['pelvis'])
    fig = inprocess.fault_figures(track, err, faults, window=window)
    F = len(track['stamps'])
    ff = fig['fault_free_rms']
    print(f'  {F} frames in {track["seconds"]:.0f} s ({track["seconds"] / max(F, 1):.2f} '
          f's/frame); fault-free frames {fig["fault_free"]}: knee RMS {ff["knee"]:.2f} deg, '
          f'hip RMS {ff["hip"]:.2f} deg, root RMS {ff["root_mm"]:.1f} mm; p95 knee '
          f'{fig["p95"]["knee"]:.2f} deg, hip {fig["p95"]["hip"]:.2f} deg')
    outcome_names = 'ODRFX'   # ok, doubtful, reinitialized, failed, defect
    for c in fig['corrupt']:
        rec = c['recovered_after']
        verdict = (f'back below p95 {rec} frame(s) after it: PASS' if rec is not None
                   else f'not back below p95 within {window} frames: FAIL')
        print(f'  corrupt {c["camera"]} frames {c["first"]}-{c["last"]}: {verdict}; '
              f'segmentation flagged {sum(c["detected"])}/{len(c["detected"])}, tracker '
              f'dropped {sum(c["dropped"])}/{len(c["dropped"])}')
        print('    frame  ' + ' '.join(f'{c["first"] + i:6d}' for i in range(len(c['knee']))))
        print('    knee   ' + ' '.join(f'{v:6.2f}' for v in c['knee']))
        print('    hip    ' + ' '.join(f'{v:6.2f}' for v in c['hip']))
        print('    status ' + ' '.join(f'{outcome_names[o]:>6s}' for o in c['outcomes']))
    for d in fig['dark']:
        print(f'  dark {d["camera"]} frames {d["first"]}-{d["last"]}: knee RMS '
              f'{d["knee"]:.2f} deg (<= 3), hip RMS {d["hip"]:.2f} deg (<= 4), root RMS '
              f'{d["root_mm"]:.1f} mm (<= 20): {"PASS" if d["pass"] else "FAIL"}; segmentation '
              f'flagged {d["detected"]}/{d["last"] - d["first"] + 1}, tracker dropped '
              f'{d["dropped"]}')
    if fig['corrupt'] or fig['dark']:
        worst = np.argsort(-err['knee'])[:5]
        print('  largest knee errors: ' + ', '.join(
            f'frame {k} {err["knee"][k]:.1f} deg' for k in worst))
    return {'seq': seq, 'frames': F, 'seconds': track['seconds'], 'err': err, **fig}


def print_control(result, control):
    """Print the control's errors over the dark frames of ``result`` (same motion, no fault)."""
    for d in result['dark']:
        ks = np.arange(d['first'], d['last'] + 1)
        if ks[-1] >= control['frames']:
            continue
        e = control['err']
        fig = {k: float(np.sqrt(np.mean(e[k][ks] ** 2))) for k in ('knee', 'hip', 'root_mm')}
        print(f'  control: frames {d["first"]}-{d["last"]} of {control["seq"]} (same motion '
              f'and images, no dark camera): knee RMS {fig["knee"]:.2f} deg, hip RMS '
              f'{fig["hip"]:.2f} deg, root RMS {fig["root_mm"]:.1f} mm; with {d["camera"]} dark: '
              f'{d["knee"]:.2f} / {d["hip"]:.2f} deg / {d["root_mm"]:.1f} mm')


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('seq', nargs='*', help='sequence directories with faults.yaml and '
                    'ground truth (default: bags/skirt_walking and its dark variant)')
    ap.add_argument('--frames', type=int, default=None, help='only the first N frames')
    ap.add_argument('--window', type=int, default=5, help='frames allowed for recovery')
    ap.add_argument('--control', action='store_true', help='also track each sequence with a '
                    'dark camera again without it (generated into --tmp) and compare')
    ap.add_argument('--tmp', default='/tmp/clothmocap_faults',
                    help='where the dark-camera variant is generated')
    ap.add_argument('--json', metavar='FILE', help='write the figures as JSON')
    args = ap.parse_args()
    default = not args.seq
    seqs = args.seq or [os.path.join(ROOT, 'bags', 'skirt_walking'), make_dark_variant(args.tmp)]
    results = []
    for seq in seqs:
        if not os.path.isfile(os.path.join(seq, 'rig.yaml')):
            print(f'{seq}: not a sequence directory (no rig.yaml)', file=sys.stderr)
            return 2
        results.append(run_one(seq, args.frames, args.window))
        control = make_control(seq, args.tmp) if args.control and not default else None
        if control is not None:
            print_control(results[-1], run_one(control, args.frames, args.window))
    if default:
        # The dark variant differs from skirt_walking only in its faults: a control.
        print_control(results[1], results[0])
    if args.json:
        with open(args.json, 'w') as f:
            json.dump([dict({k: v for k, v in r.items() if k != 'err'},
                            per_frame={k: [round(float(x), 3) for x in r['err'][k]]
                                       for k in ('knee', 'hip', 'root_mm')})
                       for r in results], f)
    ok = all(c['recovered_after'] is not None for r in results for c in r['corrupt']) and \
        all(d['pass'] for r in results for d in r['dark'])
    print('faults: ' + ('PASS' if ok else 'FAIL'))
    return 0


if __name__ == '__main__':
    sys.exit(main())
