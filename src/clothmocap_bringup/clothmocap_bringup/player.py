"""
The bag player: publishes a rosbag2 bag's raw messages on the live graph.

Three ways to pace the bag:

- replay (default): every message at its recorded time, scaled by ``--rate``; ``--loop``,
  ``--start-offset``, a topic filter and ``/clock`` as ``ros2 bag play`` offers them;
- ``--lockstep``: one frame (the messages sharing a log time) at a time; the next frame goes out
  when ``/tracking_status`` for the previous frame's stamp has arrived, or after
  ``--frame-timeout`` seconds (counted and reported as a timeout);
- ``--realtime``: recorded rate, and every frame's ``/tracking_status`` is accounted for: frames
  whose status never arrives (or arrives after the next frame was due) are counted.

Messages are forwarded as raw CDR, never deserialized. With ``--events`` the player writes JSON
lines on stdout (``ready``, ``published``, ``frame``, ``timeout``, ``done``) for the ``clothmocap
run`` orchestrator; human-readable logs go to stderr.
"""

import argparse
import collections
import struct
import sys
import time

from clothmocap_core.process import exit_without_teardown

from . import bagio
from .rosutil import EventWriter, init_ros, message_class, publisher_qos

#: Exit status when the graph did not come up within --startup-timeout.
EXIT_STARTUP = 3


def restamp(raw, delta_ns):
    """
    Return ``raw`` (CDR of a message whose first field is a Header) with its stamp shifted.

    Parameters
    ----------
    raw : bytes
    delta_ns : int

    Returns
    -------
    bytes
    """
    if delta_ns == 0 or len(raw) < 12:
        return raw
    fmt = '<iI' if raw[1] == 1 else '>iI'
    sec, nanosec = struct.unpack_from(fmt, raw, 4)
    sec, nanosec = divmod(sec * 1_000_000_000 + nanosec + int(delta_ns), 1_000_000_000)
    out = bytearray(raw)
    struct.pack_into(fmt, out, 4, sec, nanosec)
    return bytes(out)


def parse_count_spec(specs, what):
    """
    Parse ``TOPIC=N`` (or ``TOPIC``, N = 1) items into a dict topic -> N.

    Raises ValueError naming the bad item.
    """
    out = {}
    for spec in specs or ():
        topic, _, count = spec.partition('=')
        try:
            out[topic] = int(count) if count else 1
        except ValueError:
            raise ValueError(f'{what} {spec!r}: expected TOPIC or TOPIC=N') from None
        if not topic.startswith('/') or out[topic] < 0:
            raise ValueError(f'{what} {spec!r}: expected an absolute topic and N >= 0')
    return out


class Player:
    """
    Publish a bag on a node's publishers.

    Parameters
    ----------
    node : rclpy.node.Node
    bag : str
        Bag directory.
    topics : collection of str or None
        Topics to play (None: all of the bag's topics).
    mode : str
        ``'replay'``, ``'lockstep'`` or ``'realtime'``.
    rate : float
        Speed factor of replay and realtime modes.
    loop : int
        Number of passes over the bag (0 = forever). Passes after the first have their header
        stamps shifted forward by the bag's span plus one frame period when ``restamp`` is set.
    start_offset : float
        Seconds into the bag to start from.
    clock : bool
        Publish ``/clock`` (rosgraph_msgs/Clock) with the bag time.
    clock_hz : float
        Rate of ``/clock`` while waiting between messages.
    frame_timeout : float
        Lockstep: seconds to wait for a frame's status before playing the next frame;
        realtime: seconds to wait at the end for outstanding statuses.
    status_topic : str
    restamp : bool
        Shift the header stamps of later passes (see ``loop``).
    retries : int
        Lockstep: how often a frame without status is sent again, once the graph is up
        again (a node may have been restarted).
    events : EventWriter
    stop : rosutil.StopFlag
    """

    def __init__(self, node, bag, topics=None, mode='replay', rate=1.0, loop=1,
                 start_offset=0.0, clock=False, clock_hz=40.0, frame_timeout=10.0,
                 status_topic=bagio.STATUS_TOPIC, restamp=False, retries=0, events=None,
                 stop=None):
        if mode not in ('replay', 'lockstep', 'realtime'):
            raise ValueError(f'unknown player mode {mode!r}')
        if rate <= 0:
            raise ValueError(f'--rate: expected a positive number, got {rate}')
        self.node = node
        self.bag = bag
        self.mode = mode
        self.rate = float(rate)
        self.loop = int(loop)
        self.start_offset = float(start_offset)
        self.clock = clock
        self.clock_period = 1.0 / clock_hz if clock_hz > 0 else None
        self.frame_timeout = float(frame_timeout)
        self.restamp = restamp
        self.retries = int(retries)
        #: (subscribers, publishers, timeout) of :meth:`wait_for_graph`, for retries.
        self.graph_conditions = None
        self.settle = 0.5
        self.events = events or EventWriter(None)
        self.stop = stop
        self.log = node.get_logger()

        self.reader = bagio.open_reader(bag)
        types = bagio.connection_types(self.reader)
        if topics is None:
            topics = list(types)
        missing = [t for t in topics if t not in types]
        if missing:
            raise ValueError(f'{bag}: topic {missing[0]} not in the bag')
        self.topics = list(topics)
        self.start_ns = self.reader.start_time + int(round(self.start_offset * 1e9))
        qos = publisher_qos(depth=10)
        self.publishers = {t: node.create_publisher(message_class(types[t]), t, qos)
                           for t in self.topics}
        self.clock_pub = None
        if clock:
            from rclpy.qos import QoSProfile
            self.clock_pub = node.create_publisher(
                message_class(bagio.CLOCK_TYPE), '/clock', QoSProfile(depth=10))
        # Status accounting: stamp -> statuses received; stamp -> frames published.
        self.status_count = collections.Counter()
        self.published = collections.Counter()
        self.stamp_index = {}
        self.status_seen = {}
        self.outcomes = collections.Counter()
        self.timeouts = []
        self.late = 0
        self.unexpected_status = 0
        self.frames_published = 0
        self.skipped = []
        if mode != 'replay':
            from clothmocap_msgs.msg import TrackingStatus
            node.create_subscription(TrackingStatus, status_topic, self._on_status,
                                     publisher_qos(depth=100))

    # -- status accounting ---------------------------------------------------------------

    def _on_status(self, msg):
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.status_count[stamp] += 1
        if stamp not in self.published:
            self.unexpected_status += 1
            self.log.warn(f'/tracking_status for stamp {stamp} which was not played')
            return
        self.outcomes[int(msg.outcome)] += 1
        index = self.stamp_index.get(stamp, -1)
        self.status_seen.setdefault(stamp, time.monotonic())
        self.events('frame', index=index, stamp=stamp, outcome=int(msg.outcome),
                    reason=msg.reason, defects=int(msg.defects),
                    processing_ms=float(msg.processing_time_ms), t=time.time())

    def _frame_done(self, stamp):
        return self.status_count[stamp] >= self.published[stamp]

    # -- start-up ------------------------------------------------------------------------

    def wait_for_graph(self, subscribers, publishers, timeout):
        """
        Spin until the graph is up; return the list of unmet conditions ([] when ready).

        Parameters
        ----------
        subscribers : dict of str to int
            Topic -> minimum number of subscriptions in the graph. For the player's own
            topics the count of *matched* subscriptions of its publisher is used.
        publishers : dict of str to int
            Topic -> minimum number of publishers in the graph.
        timeout : float
            Seconds.
        """
        import rclpy
        t0 = time.monotonic()
        deadline = t0 + timeout
        last = None
        while True:
            unmet = []
            for topic, n in subscribers.items():
                pub = self.publishers.get(topic)
                have = (pub.get_subscription_count() if pub is not None
                        else self.node.count_subscribers(topic))
                if have < n:
                    unmet.append(f'{topic}: {have} of {n} subscribers')
            for topic, n in publishers.items():
                have = self.node.count_publishers(topic)
                if have < n:
                    unmet.append(f'{topic}: {have} of {n} publishers')
            if unmet and unmet[0] != last:
                last = unmet[0]
                self.log.info(f'{time.monotonic() - t0:.2f} s: waiting for {last} '
                              f'({len(unmet)} conditions unmet)')
            if not unmet or time.monotonic() > deadline or self.stop:
                self.log.info(f'graph wait ended after {time.monotonic() - t0:.2f} s')
                return unmet
            rclpy.spin_once(self.node, timeout_sec=0.05)

    # -- playing -------------------------------------------------------------------------

    def _spin_until(self, t_end, bag_clock=None):
        """Spin callbacks until monotonic time ``t_end``, publishing /clock on the way."""
        import rclpy
        while not self.stop:
            now = time.monotonic()
            if now >= t_end:
                return
            step = t_end - now
            if self.clock_pub is not None and bag_clock is not None and self.clock_period:
                step = min(step, self.clock_period)
                self.clock_pub.publish(bagio.clock_cdr(bag_clock(now)))
            rclpy.spin_once(self.node, timeout_sec=min(step, 0.05))

    def _publish(self, frame, delta_ns, retry=False):
        if self.clock_pub is not None:
            self.clock_pub.publish(bagio.clock_cdr(frame.log_ns + delta_ns))
        for topic, raw in frame.messages:
            self.publishers[topic].publish(restamp(raw, delta_ns) if delta_ns else raw)
        stamp = frame.stamp_ns + delta_ns
        if retry:
            return stamp
        self.published[stamp] += 1
        self.stamp_index.setdefault(stamp, self.frames_published)
        self.frames_published += 1
        return stamp

    def _frames(self):
        """Yield (frame, stamp shift, pass number) over all passes."""
        period = 0
        passes = 0
        first = last = None  # stamps of the first pass's first and last frames
        by = 'log' if self.mode == 'replay' else 'stamp'
        while not self.stop:
            delta = (last - first + period) * passes if self.restamp and passes else 0
            previous = None
            for frame in bagio.iter_frames(self.reader, self.topics, start_ns=self.start_ns,
                                           skipped=self.skipped, by=by):
                if passes == 0:
                    if previous is not None and not period:
                        period = frame.stamp_ns - previous
                    previous = frame.stamp_ns
                    first = frame.stamp_ns if first is None else first
                    last = frame.stamp_ns
                yield frame, delta, passes
                if self.stop:
                    return
            passes += 1
            if first is None or (self.loop and passes >= self.loop):
                return

    def _lockstep_frame(self, frame, delta, upcoming):
        """
        Publish one frame and wait for its status; return the next frame, read meanwhile.

        After a timeout, wait for the graph to be up again (a node may have been restarted)
        and send the frame again, at most ``retries`` times.

        Parameters
        ----------
        frame : bagio.Frame
        delta : int
            Stamp shift of this pass, ns.
        upcoming : iterator of (frame, delta, pass number)
            The frames still to play: the next one is read from the bag while the graph works
            on this one (reading four 640x480 images takes about 4 ms, otherwise spent
            between the status and the next frame).

        Returns
        -------
        (frame, delta, pass number) or None
            The next item of ``upcoming`` (None at its end).
        """
        stamp = self._publish(frame, delta)
        index = self.frames_published - 1
        self.events('published', index=index, stamp=stamp, t=time.time())
        following = next(upcoming, None)
        self._await_status(frame, delta, stamp, index)
        return following

    def _await_status(self, frame, delta, stamp, index):
        """Spin until ``stamp``'s status arrives, sending the frame again after timeouts."""
        import rclpy
        attempt = 0
        deadline = time.monotonic() + self.frame_timeout
        while not self._frame_done(stamp):
            if self.stop:
                # Interrupted: the frame in flight may still finish; give it a moment so
                # that the summary counts what the output bag will hold.
                drain_end = time.monotonic() + min(self.frame_timeout, 3.0)
                while not self._frame_done(stamp) and time.monotonic() < drain_end:
                    rclpy.spin_once(self.node, timeout_sec=0.05)
                return
            if time.monotonic() > deadline:
                self.log.warn(f'frame {index} (stamp {stamp}): no {bagio.STATUS_TOPIC} within '
                              f'{self.frame_timeout:g} s (attempt {attempt + 1})')
                if attempt >= self.retries:
                    self.timeouts.append(stamp)
                    self.events('timeout', index=index, stamp=stamp)
                    return
                attempt += 1
                if self.graph_conditions is not None:
                    unmet = self.wait_for_graph(*self.graph_conditions)
                    if unmet:
                        self.log.warn('graph still not up: ' + '; '.join(unmet))
                    self._spin_until(time.monotonic() + self.settle)
                if self._frame_done(stamp) or self.stop:
                    break
                self.events('retry', index=index, stamp=stamp, attempt=attempt)
                self._publish(frame, delta, retry=True)
                deadline = time.monotonic() + self.frame_timeout
                continue
            rclpy.spin_once(self.node, timeout_sec=0.05)

    def play(self):
        """Play the bag; return a summary dict (frames, timeouts, outcomes, interrupted)."""
        import rclpy
        t0 = None
        current_pass = None
        previous_stamp = None
        frames = self._frames()
        if self.mode == 'lockstep':
            item = next(frames, None)
            while item is not None and not self.stop:
                item = self._lockstep_frame(item[0], item[1], frames)
            frames = ()
        for frame, delta, pass_no in frames:
            # replay and realtime: recorded timing
            if pass_no != current_pass:
                t0 = time.monotonic()
                base = frame.log_ns
                current_pass = pass_no

            def bag_clock(now, _base=base, _t0=t0, _delta=delta):
                return _base + _delta + int((now - _t0) * self.rate * 1e9)

            due = t0 + (frame.log_ns - base) / 1e9 / self.rate
            self._spin_until(due, bag_clock)
            if self.stop:
                break
            if self.mode == 'realtime' and previous_stamp is not None:
                seen = self.status_seen.get(previous_stamp)
                if seen is None or seen > due:
                    self.late += 1
            stamp = self._publish(frame, delta)
            self.events('published', index=self.frames_published - 1, stamp=stamp)
            previous_stamp = stamp
        if self.mode == 'realtime' and not self.stop:
            deadline = time.monotonic() + self.frame_timeout
            while (time.monotonic() < deadline and not self.stop
                   and not all(self._frame_done(s) for s in self.published)):
                rclpy.spin_once(self.node, timeout_sec=0.05)
        unacked = self.flush()
        summary = dict(frames=self.frames_published, interrupted=bool(self.stop),
                       skipped_duplicates=len(self.skipped))
        if unacked:
            summary['unacknowledged_topics'] = unacked
        if self.mode != 'replay':
            missing = sum(max(n - self.status_count[s], 0) for s, n in self.published.items())
            summary.update(missing_status=missing, timeouts=len(self.timeouts), late=self.late,
                           outcomes={str(k): v for k, v in sorted(self.outcomes.items())},
                           unexpected_status=self.unexpected_status)
        return summary

    def flush(self, timeout=2.0):
        """Wait until the subscribers acknowledged every message published (reliable QoS).

        Without this the last messages were lost when the player exited right after
        publishing them (its DDS participant gone before they were sent: 7 of 8 frames
        recorded, in a test on a loaded machine).

        Returns
        -------
        list of str
            Topics still not acknowledged after ``timeout`` seconds (e.g. a subscriber died).
        """
        from rclpy.duration import Duration
        deadline = time.monotonic() + timeout
        late = []
        for topic, pub in self.publishers.items():
            left = max(deadline - time.monotonic(), 0.0)
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                late.append(topic)
        return late

    def close(self):
        """Close the bag."""
        self.reader.close()


def build_parser():
    """Return the argument parser of the player (shared with ``clothmocap replay``)."""
    p = argparse.ArgumentParser(prog='player', description=__doc__.split('\n\n')[0])
    add_arguments(p)
    return p


def add_arguments(p):
    """Add the player's options to an argparse parser."""
    p.add_argument('bag', help='rosbag2 bag directory (mcap or sqlite3)')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='play only these topics')
    mode = p.add_mutually_exclusive_group()
    mode.add_argument('--lockstep', action='store_true',
                      help='one frame at a time, paced by /tracking_status')
    mode.add_argument('--realtime', action='store_true',
                      help='recorded rate, with /tracking_status accounting')
    p.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1)')
    p.add_argument('--loop', action='store_true', help='play again and again until stopped')
    p.add_argument('--repeat', type=int, default=1, metavar='N',
                   help='number of passes over the bag (default 1)')
    p.add_argument('--restamp', action='store_true',
                   help='shift header stamps of later passes so stamps keep increasing')
    p.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                   help='start S seconds into the bag')
    p.add_argument('--clock', action='store_true', help='publish /clock with the bag time')
    p.add_argument('--clock-hz', type=float, default=40.0, help='/clock rate between messages')
    p.add_argument('--frame-timeout', type=float, default=10.0, metavar='S',
                   help="lockstep: wait at most S s for a frame's status (default 10)")
    p.add_argument('--status-topic', default=bagio.STATUS_TOPIC, metavar='TOPIC',
                   help='lockstep / realtime: the TrackingStatus topic that marks a frame done '
                   '(default %(default)s)')
    p.add_argument('--retries', type=int, default=0, metavar='N',
                   help='lockstep: send a frame without status again up to N times, once '
                   'the graph is up again')
    p.add_argument('--wait-sub', action='append', metavar='TOPIC[=N]',
                   help='before playing, wait for N subscribers on TOPIC')
    p.add_argument('--wait-pub', action='append', metavar='TOPIC[=N]',
                   help='before playing, wait for N publishers on TOPIC')
    p.add_argument('--wait-subscribers', action='store_true',
                   help='before playing, wait for one subscriber on every played topic')
    p.add_argument('--settle', type=float, default=0.5, metavar='S',
                   help='extra seconds after the graph is up (endpoint matching)')
    p.add_argument('--startup-timeout', type=float, default=60.0, metavar='S')
    p.add_argument('--events', action='store_true', help='JSON-line events on stdout')
    return p


def run_player(args, ros_args=None):
    """Run the player with parsed ``args``; return the exit status."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    events = EventWriter(sys.stdout if args.events else None)
    stop = init_ros(ros_args)
    node = None
    player = None
    try:
        node = rclpy.create_node('player')
        mode = 'lockstep' if args.lockstep else 'realtime' if args.realtime else 'replay'
        player = Player(node, args.bag, topics=args.topics, mode=mode, rate=args.rate,
                        loop=0 if args.loop else args.repeat, start_offset=args.start_offset,
                        clock=args.clock, clock_hz=args.clock_hz,
                        frame_timeout=args.frame_timeout, restamp=args.restamp,
                        status_topic=args.status_topic,
                        retries=args.retries, events=events, stop=stop)
        player.settle = args.settle
        subs = parse_count_spec(args.wait_sub, '--wait-sub')
        if args.wait_subscribers:
            for t in player.topics:
                subs.setdefault(t, 1)
        pubs = parse_count_spec(args.wait_pub, '--wait-pub')
        if subs or pubs:
            player.graph_conditions = (subs, pubs, args.startup_timeout)
            unmet = player.wait_for_graph(subs, pubs, args.startup_timeout)
            if unmet and not stop:
                msg = f'graph not up after {args.startup_timeout:g} s: ' + '; '.join(unmet)
                node.get_logger().error(msg)
                events('startup_failed', reason=msg)
                return EXIT_STARTUP
            player._spin_until(time.monotonic() + args.settle)
        events('ready', topics=player.topics)
        node.get_logger().info(f'playing {args.bag} ({mode}, {len(player.topics)} topics)')
        summary = player.play()
        events('done', **summary)
        node.get_logger().info(f'done: {summary}')
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    except (ValueError, FileNotFoundError) as e:
        print(f'player: {e}', file=sys.stderr)
        return 2
    finally:
        if player is not None:
            player.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def main(argv=None):
    """Console script ``player``."""
    from rclpy.utilities import remove_ros_args
    argv = sys.argv if argv is None else argv
    args = build_parser().parse_args(remove_ros_args(argv)[1:])
    return run_player(args, ros_args=argv)


if __name__ == '__main__':
    exit_without_teardown(main())   # (``clothmocap run`` starts it so)
