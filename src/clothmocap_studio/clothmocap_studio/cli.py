"""``clothmocap studio ...``: generate synthetic sequences of the data contract.

Sub-commands::

    studio generate <manifest.yaml> <out_dir> [--overwrite] [--frames N]
    studio suite <bags_dir> [--overwrite] [--only NAME ...]
    studio sample <out_dir> [--frames N] [--overwrite]
    studio contact-sheet <seq> --frame N --out sheet.png [--scale S] [--masks]

Exit status 2 with one line on stderr (file or field and what is wrong) on bad input.
"""

import argparse
import glob
import os
import sys
import time

import yaml

from clothmocap_core.errors import ContractError

SAMPLE_MANIFEST = {
    'name': 'sample_skirt_walking',
    'description': 'short demo sample: skirt, walking, 4 cameras',
    'motion': {'type': 'walking'},
    'garment': {'type': 'skirt'},
    'frames': 40, 'fps': 25, 'seed': 7,
}


def add_arguments(subparsers):
    """Register the ``studio`` command and its sub-commands on an argparse subparsers object."""
    p = subparsers.add_parser('studio', help='generate synthetic sequences (data contract)',
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest='studio_command', required=True)
    g = sub.add_parser('generate', help='generate one sequence from a manifest')
    g.add_argument('manifest')
    g.add_argument('out_dir')
    g.add_argument('--overwrite', action='store_true')
    g.add_argument('--frames', type=int, default=None, help='override the manifest frame count')
    g.set_defaults(studio_func=_cmd_generate)
    s = sub.add_parser('suite', help='generate every <bags_dir>/*.yaml into <bags_dir>/<name>/')
    s.add_argument('bags_dir')
    s.add_argument('--overwrite', action='store_true', help='regenerate existing sequences')
    s.add_argument('--only', nargs='*', default=None, help='manifest names to generate')
    s.set_defaults(studio_func=_cmd_suite)
    a = sub.add_parser('sample', help='generate a short sample sequence if it is missing')
    a.add_argument('out_dir')
    a.add_argument('--frames', type=int, default=SAMPLE_MANIFEST['frames'])
    a.add_argument('--overwrite', action='store_true')
    a.set_defaults(studio_func=_cmd_sample)
    c = sub.add_parser('contact-sheet', help='tile the camera views of one frame into a PNG')
    c.add_argument('seq')
    c.add_argument('--frame', type=int, required=True)
    c.add_argument('--out', required=True)
    c.add_argument('--scale', type=float, default=0.5)
    c.add_argument('--masks', action='store_true', help='outline the ground-truth masks')
    c.set_defaults(studio_func=_cmd_contact_sheet)
    p.set_defaults(func=run)
    return p


def _summary_line(s):
    t = s['timing_s']
    return (f"{s['name']}: {s['frames']} frames x {s['cameras']} cameras in {s['seconds']} s "
            f"(cloth {t['cloth']} s, render {t['render']} s, bag {t['write']} s), "
            f"{s['faults']} faulted images")


def _cmd_generate(args):
    from .sequence import Manifest, generate
    man = Manifest.load(args.manifest)
    if args.frames is not None:
        doc = dict(man.doc, frames=args.frames)
        man = Manifest(doc, where=args.manifest)
    s = generate(man, args.out_dir, overwrite=args.overwrite, progress=True)
    print(_summary_line(s))
    return 0


def _complete(seq_dir, manifest_doc):
    meta = os.path.join(seq_dir, 'bag', 'metadata.yaml')
    info = os.path.join(seq_dir, 'studio.yaml')
    if not (os.path.isfile(meta) and os.path.isfile(info)):
        return False
    try:
        with open(info) as f:
            return yaml.safe_load(f).get('manifest') == manifest_doc
    except (OSError, yaml.YAMLError, AttributeError):
        return False


def _cmd_suite(args):
    from .sequence import Manifest, generate
    if not os.path.isdir(args.bags_dir):
        raise ContractError(args.bags_dir, '', 'not a directory')
    paths = sorted(glob.glob(os.path.join(args.bags_dir, '*.yaml')))
    if not paths:
        raise ContractError(args.bags_dir, '', 'no *.yaml manifests')
    mans = [Manifest.load(p) for p in paths]  # validate all before generating any
    t0 = time.time()
    for man, p in zip(mans, paths):
        name = os.path.splitext(os.path.basename(p))[0]
        if args.only and name not in args.only:
            continue
        out = os.path.join(args.bags_dir, name)
        if not args.overwrite and _complete(out, man.doc):
            print(f'{name}: up to date')
            continue
        s = generate(man, out, overwrite=True)
        print(_summary_line(s), flush=True)
    print(f'suite done in {time.time() - t0:.1f} s')
    return 0


def _cmd_sample(args):
    from .sequence import Manifest, generate
    doc = dict(SAMPLE_MANIFEST, frames=args.frames)
    man = Manifest(doc, where='sample')
    if not args.overwrite and _complete(args.out_dir, man.doc):
        print(f'{args.out_dir}: sample exists')
        return 0
    s = generate(man, args.out_dir, overwrite=True)
    print(_summary_line(s))
    return 0


def _cmd_contact_sheet(args):
    from .readback import write_contact_sheet
    if not os.path.isdir(args.seq):
        raise ContractError(args.seq, '', 'sequence directory not found')
    out = write_contact_sheet(args.seq, args.frame, args.out, scale=args.scale,
                              with_masks=args.masks)
    print(out)
    return 0


def run(args):
    """Run a parsed ``studio`` command; return the exit status."""
    try:
        return args.studio_func(args)
    except ContractError as e:
        print(f'error: {e}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def main(argv=None):
    """Entry point of ``python -m clothmocap_studio.cli`` (the ``studio`` command alone)."""
    parser = argparse.ArgumentParser(prog='clothmocap')
    sub = parser.add_subparsers(dest='command', required=True)
    add_arguments(sub)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == '__main__':
    sys.exit(main())
