"""
Topic inspection on the live graph where ros2cli is absent: ``clothmocap topic list|echo|hz``.

- ``list``: topics with their types (and publisher/subscriber counts with ``-v``) after a short
  discovery wait;
- ``echo TOPIC``: messages as YAML-like text, long arrays abbreviated unless ``--full``;
  ``-n N`` / ``--once`` to stop after N messages;
- ``hz TOPIC``: the average rate, min/max/std of the period over a sliding window, once a
  second, from raw (never deserialized) messages.
"""

import array
import contextlib
import math
import sys
import time

from .rosutil import init_ros, message_class, subscription_qos


def to_text(msg, indent='', max_items=16):
    """
    Format a rosidl message as YAML-like text.

    Parameters
    ----------
    msg : rosidl message instance
    indent : str
    max_items : int or None
        Arrays with more elements are shown as their length and first items (None: all).

    Returns
    -------
    str
    """
    lines = []
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, 'get_fields_and_field_types'):
            lines.append(f'{indent}{name}:')
            lines.append(to_text(value, indent + '  ', max_items))
        elif isinstance(value, (list, tuple, array.array, bytes)) or (
                hasattr(value, 'shape') and hasattr(value, 'dtype')):
            items = list(value) if not isinstance(value, bytes) else list(value)
            if items and hasattr(items[0], 'get_fields_and_field_types'):
                shown = items if max_items is None else items[:max_items]
                lines.append(f'{indent}{name}:' + ('' if items else ' []'))
                for item in shown:
                    body = to_text(item, indent + '  ', max_items).lstrip()
                    lines.append(f'{indent}- {body}'.replace('\n', '\n  '))
                if len(shown) < len(items):
                    lines.append(f'{indent}- ... ({len(items)} items)')
            else:
                if max_items is not None and len(items) > max_items:
                    head = ', '.join(_scalar(v) for v in items[:max_items])
                    lines.append(f'{indent}{name}: [{head}, ...]  # {len(items)} items')
                else:
                    lines.append(f'{indent}{name}: [{", ".join(_scalar(v) for v in items)}]')
        else:
            lines.append(f'{indent}{name}: {_scalar(value)}')
    return '\n'.join(lines)


def _scalar(v):
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if hasattr(v, 'item'):
        v = v.item()
    return str(v)


def _resolve_type(node, topic, msgtype, timeout):
    """Wait for ``topic`` to appear in the graph; return its type (or ``msgtype``)."""
    import rclpy
    deadline = time.monotonic() + timeout
    while True:
        types = dict(node.get_topic_names_and_types()).get(topic)
        if types and node.count_publishers(topic):
            return msgtype or types[0]
        if time.monotonic() > deadline:
            if msgtype:
                return msgtype
            raise LookupError(f'{topic}: no publisher found within {timeout:g} s')
        rclpy.spin_once(node, timeout_sec=0.1)


@contextlib.contextmanager
def _ros_node(name):
    """Yield ``(node, stop)``: a node of its own context and the flag set on SIGINT/SIGTERM."""
    import rclpy
    stop = init_ros()
    node = rclpy.create_node(name)
    try:
        yield node, stop
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _topic_class(node, args):
    """Return the message class of ``args.topic`` (waiting ``args.wait``), or None.

    None comes with one line on stderr (no publisher, unknown type).
    """
    try:
        return message_class(_resolve_type(node, args.topic, args.type, args.wait))
    except (LookupError, ValueError) as e:
        print(str(e), file=sys.stderr)
        return None


def cmd_list(args, out=sys.stdout):
    """``clothmocap topic list``: print the live topics; return the exit status."""
    import rclpy
    with _ros_node('clothmocap_topic_list') as (node, stop):
        deadline = time.monotonic() + args.wait
        while time.monotonic() < deadline and not stop:
            rclpy.spin_once(node, timeout_sec=0.1)
        for topic, types in sorted(node.get_topic_names_and_types()):
            if args.verbose:
                print(f'{topic} [{", ".join(types)}] publishers: {node.count_publishers(topic)}'
                      f' subscribers: {node.count_subscribers(topic)}', file=out)
            elif args.show_types:
                print(f'{topic} [{", ".join(types)}]', file=out)
            else:
                print(topic, file=out)
        out.flush()
        return 0


def cmd_echo(args, out=sys.stdout):
    """``clothmocap topic echo``: print messages; return the exit status."""
    import rclpy
    with _ros_node('clothmocap_topic_echo') as (node, stop):
        cls = _topic_class(node, args)
        if cls is None:
            return 1
        count = [0]
        limit = 1 if args.once else args.count

        def on_msg(msg):
            if limit and count[0] >= limit:
                return
            count[0] += 1
            print(to_text(msg, max_items=None if args.full else 16), file=out)
            print('---', file=out)
            out.flush()

        node.create_subscription(cls, args.topic, on_msg,
                                 subscription_qos(node, args.topic, depth=10))
        deadline = time.monotonic() + args.timeout if args.timeout else None
        while not stop and not (limit and count[0] >= limit):
            if deadline and time.monotonic() > deadline:
                break
            rclpy.spin_once(node, timeout_sec=0.1)
        return 0 if count[0] or not limit else 1


class RateMeter:
    """
    Message rate over a sliding window of arrival times.

    Parameters
    ----------
    window : int
        Number of most recent periods kept.
    """

    def __init__(self, window=100):
        self.window = window
        self.times = []
        self.total = 0

    def tick(self, t):
        """Record an arrival at time ``t`` (s)."""
        self.times.append(t)
        self.total += 1
        if len(self.times) > self.window + 1:
            del self.times[0]

    def stats(self):
        """Return ``(rate_hz, min_s, max_s, std_s, n)`` or None with fewer than 2 arrivals."""
        if len(self.times) < 2:
            return None
        periods = [b - a for a, b in zip(self.times, self.times[1:])]
        mean = sum(periods) / len(periods)
        std = math.sqrt(sum((p - mean) ** 2 for p in periods) / len(periods))
        rate = 1.0 / mean if mean > 0 else float('inf')
        return rate, min(periods), max(periods), std, len(periods)


def cmd_hz(args, out=sys.stdout):
    """``clothmocap topic hz``: print the rate once a second; return the exit status."""
    import rclpy
    with _ros_node('clothmocap_topic_hz') as (node, stop):
        cls = _topic_class(node, args)
        if cls is None:
            return 1
        meter = RateMeter(args.window)
        node.create_subscription(cls, args.topic, lambda raw: meter.tick(time.monotonic()),
                                 subscription_qos(node, args.topic, depth=100, latched=False),
                                 raw=True)
        t_end = time.monotonic() + args.duration if args.duration else None
        next_print = time.monotonic() + 1.0
        printed = 0
        while not stop:
            now = time.monotonic()
            if t_end and now > t_end:
                break
            if now >= next_print:
                next_print = now + 1.0
                s = meter.stats()
                if s is None:
                    print('no new messages', file=out)
                else:
                    rate, lo, hi, std, n = s
                    print(f'average rate: {rate:.3f}\n\tmin: {lo:.3f}s max: {hi:.3f}s '
                          f'std dev: {std:.5f}s window: {n + 1}', file=out)
                out.flush()
                printed += 1
                if args.count and printed >= args.count:
                    break
            rclpy.spin_once(node, timeout_sec=0.05)
        return 0 if meter.total else 1


def add_arguments(subparsers):
    """Register ``topic list|echo|hz`` on an argparse subparsers object."""
    p = subparsers.add_parser('topic', help='inspect topics of the live graph')
    sub = p.add_subparsers(dest='topic_command', required=True, metavar='{list,echo,hz}')
    pl = sub.add_parser('list', help='list the live topics')
    pl.add_argument('-t', '--show-types', action='store_true', help='show message types')
    pl.add_argument('-v', '--verbose', action='store_true',
                    help='show types and publisher/subscriber counts')
    pl.add_argument('--wait', type=float, default=2.0, metavar='S',
                    help='discovery time before listing (default 2 s)')
    pl.set_defaults(func=cmd_list)
    pe = sub.add_parser('echo', help='print the messages of a topic')
    pe.add_argument('topic')
    pe.add_argument('type', nargs='?', help='message type (default: from the graph)')
    pe.add_argument('-n', '--count', type=int, default=0, help='stop after N messages')
    pe.add_argument('--once', action='store_true', help='stop after one message')
    pe.add_argument('--full', action='store_true', help='print whole arrays')
    pe.add_argument('--timeout', type=float, default=0, metavar='S',
                    help='give up after S seconds (default: never)')
    pe.add_argument('--wait', type=float, default=5.0, metavar='S',
                    help='how long to wait for the topic to appear (default 5 s)')
    pe.set_defaults(func=cmd_echo)
    ph = sub.add_parser('hz', help='print the rate of a topic')
    ph.add_argument('topic')
    ph.add_argument('type', nargs='?', help='message type (default: from the graph)')
    ph.add_argument('--window', type=int, default=100, help='periods in the window')
    ph.add_argument('-n', '--count', type=int, default=0, help='stop after N reports')
    ph.add_argument('--duration', type=float, default=0, metavar='S', help='stop after S s')
    ph.add_argument('--wait', type=float, default=5.0, metavar='S',
                    help='how long to wait for the topic to appear (default 5 s)')
    ph.set_defaults(func=cmd_hz)
    return p
