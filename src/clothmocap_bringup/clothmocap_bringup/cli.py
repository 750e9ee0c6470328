"""
The ``clothmocap`` command-line tool.

Subcommands register themselves in :func:`build_parser`; each one sets ``func`` (called with
the parsed arguments, returns the exit status). Heavy modules are imported only by the
subcommand that needs them, and a missing optional part (the studio) disables only its own
subcommand.

- ``run SEQ --out DIR``: the whole node graph on a sequence (:mod:`.run`);
- ``replay BAG``: play a bag on the live graph (:mod:`.player`);
- ``record OUT [TOPICS]``: record live topics into an mcap bag (:mod:`.recorder`);
- ``topic list|echo|hz``: inspect the live graph (:mod:`.topic`);
- ``report SEQ DIR``: (re)write the report of a finished run (:mod:`.report`);
- ``demo``: the README's main command: a sample sequence, a run and its accuracy;
- ``studio ...``: synthetic sequences (clothmocap_studio, when installed);
- ``msgs-demo``: round-trip the clothmocap_msgs types.
"""

import argparse
import sys


def _msgs_demo(args):
    from clothmocap_bringup.msgs_demo import run

    return run(out_dir=args.out)


def _replay(args):
    from rclpy.utilities import remove_ros_args  # noqa: F401  (fail early without rclpy)

    from .player import run_player
    return run_player(args)


def _record(args):
    from .recorder import run_recorder
    return run_recorder(args)


def _report(args):
    from .report import cmd_report
    return cmd_report(args)


def _demo(args):
    from .demo import cmd_demo
    return cmd_demo(args)


def _add_replay(sub):
    from .player import add_arguments
    p = sub.add_parser('replay', help='play a bag on the live graph (rate, loop, /clock)')
    add_arguments(p)
    p.set_defaults(func=_replay)


def _add_record(sub):
    from .recorder import add_arguments
    p = sub.add_parser('record', help='record live topics into a bag (mcap)')
    add_arguments(p)
    p.set_defaults(func=_record)


def _add_studio(sub):
    try:
        from clothmocap_studio.cli import add_arguments
    except ImportError as e:
        p = sub.add_parser('studio', help='synthetic sequences (not available)')
        p.set_defaults(func=lambda args, _e=e: _unavailable('studio', _e))
        p.add_argument('rest', nargs=argparse.REMAINDER)
        return
    add_arguments(sub)


def _unavailable(what, error):
    print(f'clothmocap {what}: not available ({error})', file=sys.stderr)
    return 1


def build_parser():
    """Return the argparse parser of ``clothmocap`` with all subcommands."""
    parser = argparse.ArgumentParser(
        prog='clothmocap',
        description='Markerless motion capture of people in loose clothes (ROS 2 Jazzy).')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True

    from . import run as run_mod
    from . import topic
    run_mod.add_arguments(sub)
    _add_replay(sub)
    _add_record(sub)
    topic.add_arguments(sub)

    rep = sub.add_parser('report', help='write the report of a finished run')
    rep.add_argument('seq', help='the sequence directory the run played')
    rep.add_argument('out', help="the run's output directory (holding bag/)")
    rep.set_defaults(func=_report)

    demo = sub.add_parser('demo', help='generate a sample sequence if needed, run the graph '
                          'on it and print the accuracy and the report path')
    demo.add_argument('--seq', default=None, metavar='DIR',
                      help='sequence to run (default: bags/sample, generated if missing)')
    demo.add_argument('--out', default=None, metavar='DIR',
                      help='output directory (default: out/demo, replaced)')
    demo.add_argument('--frames', type=int, default=None,
                      help='frames of a generated sample (default: the studio default)')
    demo.set_defaults(func=_demo)

    _add_studio(sub)

    msgs = sub.add_parser(
        'msgs-demo', help='round-trip the clothmocap_msgs types through rclpy and an mcap bag')
    msgs.add_argument('--out', metavar='DIR', default=None,
                      help='keep the demo bag in DIR (default: a temporary directory)')
    msgs.set_defaults(func=_msgs_demo)
    return parser


def main(argv=None):
    """Run ``clothmocap``; return the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
