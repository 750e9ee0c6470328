"""
Small rclpy helpers shared by the player, the recorder and the topic tools.

- :func:`message_class`: ``'sensor_msgs/msg/Image'`` -> the rosidl Python class;
- :func:`init_ros`: rclpy.init without rclpy's own signal handlers, with SIGINT/SIGTERM setting
  a :class:`StopFlag` instead, so a process can finish its work (close a bag) before exiting;
- :func:`subscription_qos`: the QoS that matches every current publisher of a topic (as
  ``ros2 bag record`` does: best effort if any publisher is best effort).
"""

import importlib
import json
import signal
import sys
import threading


def message_class(msgtype):
    """
    Return the rosidl message class for a type name.

    Parameters
    ----------
    msgtype : str
        ``pkg/msg/Name`` (or ``pkg/Name``).

    Raises
    ------
    ValueError
        Naming the type if its package is not importable or has no such message.
    """
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'{msgtype}: not a message type name (expected pkg/msg/Name)')
    pkg, kind, name = parts
    try:
        module = importlib.import_module(f'{pkg}.{kind}')
        return getattr(module, name)
    except (ImportError, AttributeError):
        raise ValueError(f'{msgtype}: message type not available in this Python '
                         f'environment') from None


class StopFlag:
    """A thread-safe flag set by SIGINT/SIGTERM; remembers which signal arrived."""

    def __init__(self):
        self._event = threading.Event()
        self.signum = None

    def set(self, signum=None):
        """Set the flag (from a signal handler or code)."""
        if self.signum is None:
            self.signum = signum
        self._event.set()

    def __bool__(self):
        return self._event.is_set()

    def wait(self, timeout):
        """Wait up to ``timeout`` s; return True if the flag is set."""
        return self._event.wait(timeout)


def use_shipped_profile():
    """
    Use the shipped Fast DDS profile unless the environment names one already.

    Sets ``FASTRTPS_DEFAULT_PROFILES_FILE`` (and the Fast DDS 3 name) to
    :func:`clothmocap_bringup.dds.profile_path` in this process before rclpy creates a
    participant, so ``clothmocap replay``/``record``/``topic`` started from a plain shell move
    640x480 images through the 32 MiB shared-memory segment too.
    """
    import os
    if os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE'):
        return
    from .dds import profile_path
    try:
        path = profile_path('shm')
    except FileNotFoundError:
        return
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = path
    os.environ.setdefault('FASTDDS_DEFAULT_PROFILES_FILE', path)


def init_ros(args=None):
    """
    Initialise rclpy without its signal handlers and install SIGINT/SIGTERM handlers.

    Returns
    -------
    StopFlag
        Set when SIGINT or SIGTERM arrives; the process keeps running until it checks.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    use_shipped_profile()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopFlag()

    def handler(signum, _frame):
        stop.set(signum)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def subscription_qos(node, topic, depth=100, reliable=None, latched=True):
    """
    Return a QoS profile compatible with every current publisher of ``topic``.

    Durability is transient local when every publisher is (the segmentation nodes'
    silhouettes): the subscription then also receives what was published before the
    publisher had matched it (the first frames of a run; see ``rclpy`` graph discovery,
    which may report a subscription before the publisher's side has matched it).

    Parameters
    ----------
    node : rclpy.node.Node
    topic : str
    depth : int
        KEEP_LAST history depth.
    reliable : bool or None
        Force reliable / best effort; None decides from the publishers: reliable unless one
        of them is best effort (a reliable subscription does not match a best-effort
        publisher).
    latched : bool
        False: volatile whatever the publishers (a rate measurement must not count the
        history a transient-local publisher hands a new subscription at once).
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    infos = node.get_publishers_info_by_topic(topic)
    if reliable is None:
        reliable = all(i.qos_profile.reliability != ReliabilityPolicy.BEST_EFFORT
                       for i in infos)
    # A transient-local subscription does not match a volatile publisher.
    latched = latched and bool(infos) and all(
        i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def publisher_qos(depth=10):
    """Return the QoS of the player's publishers: reliable, volatile, KEEP_LAST ``depth``."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


class EventWriter:
    """
    Machine-readable events as JSON lines on a stream (for the ``run`` orchestrator).

    Disabled (a no-op) when ``stream`` is None.
    """

    def __init__(self, stream=None):
        self._stream = stream
        self._lock = threading.Lock()

    def __call__(self, event, **fields):
        """Write one event ``{"event": event, **fields}`` and flush."""
        if self._stream is None:
            return
        line = json.dumps(dict(event=event, **fields), separators=(',', ':'))
        with self._lock:
            try:
                self._stream.write(line + '\n')
                self._stream.flush()
            except (BrokenPipeError, ValueError):
                self._stream = None


def stdout_events(enabled):
    """Return an :class:`EventWriter` on stdout if ``enabled`` else a disabled one."""
    return EventWriter(sys.stdout if enabled else None)
