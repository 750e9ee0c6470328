#!/usr/bin/env python3
"""Load: 8 cameras at 640x480 and 2000 frames through the whole graph, lockstep.

A 200-frame, 8-camera studio sequence (generated into ``--work`` if missing; ``masks: false``
keeps it small) is played ``--repeat`` times by ``clothmocap run --repeat N`` (later passes
with shifted stamps, so the tracker sees 2000 strictly increasing frames). While it runs, the
resident memory of every process of the graph (the run command and all its children) is
sampled every second from /proc (RSS, and PSS, which counts shared pages once); printed:
the peak of the sum, and the sum when frame 200 and when the last frame was done, with the
growth between them. Targets (issue 7): peak <= 4 GB,
growth < 10 % between frame 200 and frame 2000, every frame with an outcome.

Mind the disk: the output bag holds 8 silhouettes per frame (2.5 MB per frame, 5 GB for 2000
frames); ``--keep`` keeps it, otherwise it is deleted at the end.

Usage::

    python bench/load.py [--work /tmp/clothmocap_load] [--frames 200] [--repeat 10] [--keep]
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import threading
import time

import yaml

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PEAK_LIMIT = 4 * 1024 ** 3
GROWTH_LIMIT = 0.10


def _cli(*args):
    return [sys.executable, '-m', 'clothmocap_bringup.cli', *args]


def _memory(pid):
    """Return (rss, pss) bytes of one process (pss = rss where smaps_rollup is missing)."""
    rss = pss = None
    try:
        with open(f'/proc/{pid}/smaps_rollup') as f:
            for line in f:
                if line.startswith('Rss:'):
                    rss = int(line.split()[1]) * 1024
                elif line.startswith('Pss:'):
                    pss = int(line.split()[1]) * 1024
    except OSError:
        pass
    if rss is None:
        try:
            with open(f'/proc/{pid}/statm') as f:
                rss = int(f.read().split()[1]) * os.sysconf('SC_PAGE_SIZE')
        except (OSError, IndexError, ValueError):
            return 0, 0
    return rss, pss if pss is not None else rss


def rss_tree(pid):
    """
    Return the memory of ``pid`` and all its descendants, summed: (rss, pss) in bytes.

    RSS counts shared pages (libraries, numpy, OpenCV) once per process; PSS splits them
    between the processes that share them, so its sum is the memory the graph really holds.
    """
    children = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat') as f:
                fields = f.read().rsplit(')', 1)[1].split()
            children.setdefault(int(fields[1]), []).append(int(entry))
        except (OSError, IndexError, ValueError):
            continue
    rss = pss = 0
    todo = [pid]
    while todo:
        p = todo.pop()
        todo.extend(children.get(p, []))
        r, q = _memory(p)
        rss += r
        pss += q
    return rss, pss


def make_sequence(work, frames):
    """Generate the 8-camera load sequence if missing; return its directory."""
    seq = os.path.join(work, f'load_8cam_{frames}')
    if os.path.isfile(os.path.join(seq, 'bag', 'metadata.yaml')):
        return seq
    with open(os.path.join(ROOT, 'bags', 'skirt_walking.yaml')) as f:
        doc = yaml.safe_load(f)
    doc.update(name=f'load_8cam_{frames}', frames=frames, masks=False)
    doc.pop('faults', None)  # the load test measures memory, not fault recovery
    doc['rig'] = dict(doc.get('rig') or {}, cameras=8)
    os.makedirs(work, exist_ok=True)
    manifest = os.path.join(work, f'load_8cam_{frames}.yaml')
    with open(manifest, 'w') as f:
        yaml.safe_dump(doc, f)
    subprocess.run(_cli('studio', 'generate', manifest, seq, '--overwrite'), check=True)
    return seq


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--work', default='/tmp/clothmocap_load')
    p.add_argument('--frames', type=int, default=200, help='frames of the generated bag')
    p.add_argument('--repeat', type=int, default=10, help='passes over the bag')
    p.add_argument('--keep', action='store_true', help='keep the output directory')
    args = p.parse_args(argv)
    seq = make_sequence(args.work, args.frames)
    out = os.path.join(args.work, 'run')
    proc = subprocess.Popen(_cli('run', seq, '--out', out, '--overwrite', '--no-report',
                                 '--repeat', str(args.repeat)),
                            stdout=subprocess.PIPE, text=True)
    samples = []  # (t, frames done, rss bytes, pss bytes)
    done = [0]
    mark = {}

    def read_progress():
        for line in proc.stdout:
            sys.stdout.write(line)
            if line.startswith('progress: '):
                done[0] = int(line.split()[1].split('/')[0])

    reader = threading.Thread(target=read_progress, daemon=True)
    reader.start()
    t0 = time.monotonic()
    while proc.poll() is None:
        rss, pss = rss_tree(proc.pid)
        samples.append((time.monotonic() - t0, done[0], rss, pss))
        if done[0] >= args.frames and 'first' not in mark:
            mark['first'] = (rss, pss)
        time.sleep(1.0)
    reader.join(timeout=5)
    with open(os.path.join(out, 'run.json')) as f:
        summary = json.load(f)
    playing = [s for s in samples if s[1] > 0]
    total = summary['frames_total']
    print()
    print(f'load: {len(summary["cameras"])} cameras, {summary["frames_done"]}/{total} frames '
          f'in {summary["wall_s"]:.0f} s ({summary["timeouts"]} timeouts), exit status '
          f'{proc.returncode}')
    figures = {}
    for k, name in ((2, 'RSS'), (3, 'PSS')):
        peak = max(s[k] for s in samples) if samples else 0
        # At the end = the first sample with every frame done (before shutdown begins).
        ends = [s for s in playing if s[1] >= total] or playing[-1:]
        last = ends[0][k] if ends else 0
        first = mark['first'][k - 2] if 'first' in mark else last
        growth = last / first - 1.0 if first else float('nan')
        figures[name] = {'peak': peak, 'at_first_pass': first, 'at_end': last,
                         'growth': growth}
        print(f'{name} of all processes together: peak {peak / 1024 ** 3:.2f} GB  [target '
              f'<= 4 GB: {"PASS" if peak <= PEAK_LIMIT else "FAIL"}]; at frame {args.frames} '
              f'{first / 1024 ** 3:.2f} GB, at the end {last / 1024 ** 3:.2f} GB, growth '
              f'{100 * growth:+.1f} %  [target < {100 * GROWTH_LIMIT:.0f} %: '
              f'{"PASS" if growth < GROWTH_LIMIT else "FAIL"}]')
    print('(RSS counts shared library pages once per process; PSS shares them out)')
    with open(os.path.join(args.work, 'load.json'), 'w') as f:
        json.dump({'samples': samples, 'figures': figures, 'summary': summary}, f)
    if not args.keep:
        shutil.rmtree(out, ignore_errors=True)
    return 0 if proc.returncode == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
