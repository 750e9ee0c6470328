"""
``clothmocap demo``: what ``make demo`` runs.

Obtains a sequence (the studio's short sample in ``bags/sample``, generated if it is absent),
runs the whole graph on it in lockstep mode (``out/demo``, replaced each time) and prints the
accuracy summary and the path of the report.
"""

import os
import subprocess
import sys


def _repo_root():
    """Return the repository root: the nearest parent of the working directory with src/."""
    here = os.path.abspath(os.getcwd())
    probe = here
    while True:
        if os.path.isdir(os.path.join(probe, 'src', 'clothmocap_bringup')):
            return probe
        parent = os.path.dirname(probe)
        if parent == probe:
            return here
        probe = parent


def cmd_demo(args):
    """Run the demo; return the exit status."""
    from .run import Run
    root = _repo_root()
    seq = args.seq or os.path.join(root, 'bags', 'sample')
    out = args.out or os.path.join(root, 'out', 'demo')
    if args.seq is None:
        # The studio decides whether its sample is complete (it regenerates a partial one).
        print(f'demo: sample sequence {seq}', flush=True)
        cmd = [sys.executable, '-m', 'clothmocap_bringup.cli', 'studio', 'sample', seq]
        if args.frames:
            cmd += ['--frames', str(args.frames)]
        rc = subprocess.call(cmd)
        if rc != 0:
            print(f'demo: generating the sample failed (status {rc})', file=sys.stderr)
            return rc
    elif not os.path.isdir(seq):
        print(f'{seq}: sequence directory not found', file=sys.stderr)
        return 2
    run = Run(seq, out, overwrite=True)
    rc = run.execute()
    rep = run.summary.get('report') or {}
    if rc == 0:
        print()
        print(f'demo: accuracy: {rep.get("accuracy_line") or "(no ground truth)"}')
        if rep.get('html'):
            print(f'demo: report: {rep["html"]}')
    return rc
