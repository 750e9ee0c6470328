"""
``clothmocap run <seq> --out <dir>``: the whole node graph against a recorded sequence.

Order of events:

1. pre-flight (before any node starts; the fork server loads beside it): the output
   directory, rig.yaml, subject.yaml and the bag's structure
   (:func:`clothmocap_core.sequence.load_sequence`); a problem is one line on stderr and exit
   status 2;
2. the graph, each part a process of its own in a fresh ROS domain: a segmentation node per
   camera (namespace ``/camK``), the tracker, the recorder (``<dir>/bag``, every output topic)
   and the player, which plays only the camera topics once every node is discovered;
3. lockstep (default): the player sends frame k+1 when ``/tracking_status`` for frame k is in
   the output bag (the recorder echoes it on ``/recorder/tracking_status``), or after the
   frame timeout (reported): a status the tracker sent just before it crashed but that never
   reached the recorder makes the frame go out again; ``--realtime``: recorded rate with
   ``/clock``, frames the graph could not keep up with are counted;
   A crashed node is restarted (at most :data:`MAX_RESTARTS` times); a restarted tracker resumes
   from the last pose the recorder wrote (its ``pose`` events), not from a standing start:
   :func:`resume_parameters`;
4. shutdown in order: player, recorder (drains and closes the bag), nodes; leftovers killed;
5. the report (``<dir>/report``) and a summary on stdout.

SIGINT / SIGTERM at any time stop the graph in the same order: the output bag stays readable
and holds every frame finished so far; the command says how far it got (exit status 130 / 143).
"""

import json
import os
import shutil
import signal
import sys
import time

from . import bagio
from .progress import format_duration, Progress

#: Outcome names, index = clothmocap_msgs/TrackingStatus OUTCOME_* value.
OUTCOMES = ('ok', 'doubtful', 'reinitialized', 'failed', 'defect')

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_CONTRACT = 2

#: How often a crashed node is restarted before the run gives up on it.
MAX_RESTARTS = 3

#: What the fork server loads before it forks the nodes (:mod:`.forkserver`): the pure
#: cores and their compiled kernels (numba's CPU target initialized once for all nodes), and
#: the modules the tracker node imports only as it builds its model (``body`` brings
#: ``scipy.ndimage``; the tracker's constructor 0.94 -> 0.71 s with them loaded).
FORK_PRELOAD = ('clothmocap_segmentation.levelset:warm_up',
                'clothmocap_tracker.correspondences:warm_up', 'clothmocap_tracker.inframe',
                'clothmocap_tracker.body', 'clothmocap_tracker.draping',
                'clothmocap_tracker.wind', 'clothmocap_tracker.segprocs',
                'clothmocap_core.sequence')
#: The node modules it forks (``python -m M``); the player and recorder start as before.
FORK_MODULES = ('clothmocap_segmentation.node', 'clothmocap_tracker.node')


def _process_env(base):
    """Return ``base`` (a mapping) with what every process of the graph needs.

    Unbuffered output (the logs and events are read as they come), and one OpenBLAS thread
    unless set: numpy's OpenBLAS starts a thread per core when it is imported, 0.2 s of CPU
    per node process while seven processes start on two cores, and threads the fork server
    would refuse to fork from.  The nodes' matrices are small (the tracker's estimates are
    bit-identical with one thread, and no slower).
    """
    env = dict(base, PYTHONUNBUFFERED='1')
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    return env


class RunError(Exception):
    """A failure of the graph (not of the input): one line, exit status 1."""


def check_out_dir(out, overwrite, seq_dir=None):
    """
    Refuse an existing non-empty output directory unless ``overwrite``; prepare it.

    Raises
    ------
    clothmocap_core.errors.ContractError
        One line naming the directory.
    """
    from clothmocap_core.errors import ContractError
    out = os.path.abspath(out)
    if seq_dir is not None and os.path.abspath(seq_dir) == out:
        raise ContractError(out, '', 'output directory is the input sequence')
    if os.path.exists(out) and not os.path.isdir(out):
        raise ContractError(out, '', 'output path exists and is not a directory')
    if os.path.isdir(out) and os.listdir(out):
        if not overwrite:
            raise ContractError(out, '', 'output directory exists and is not empty '
                                '(use --overwrite)')
        if os.path.isfile(os.path.join(out, 'rig.yaml')):
            raise ContractError(out, '', 'refusing to overwrite what looks like a sequence '
                                'directory (it has rig.yaml)')
        for name in os.listdir(out):
            path = os.path.join(out, name)
            if os.path.isdir(path) and not os.path.islink(path):
                shutil.rmtree(path)
            else:
                os.remove(path)
    os.makedirs(out, exist_ok=True)
    return out


def node_commands(seq, cameras, camera_timeout, frame_period_s, tracker_params=(),
                  seg_params=(), python=None):
    """
    Return the command lines of the graph's nodes, name -> argv.

    Parameters
    ----------
    seq : str
        Sequence directory (rig.yaml, subject.yaml).
    cameras : list of str
    camera_timeout : float
        Tracker parameter: seconds to wait for a missing camera's silhouette.
    frame_period_s : float
        Segmentation parameter ``frame_period`` (0: infer).
    tracker_params, seg_params : sequence of str
        Extra ``name:=value`` ROS parameters.
    """
    py = python or sys.executable
    cmds = {}
    for cam in cameras:
        argv = [py, '-m', 'clothmocap_segmentation.node', '--ros-args',
                '-r', f'__ns:=/{cam}', '-r', '__node:=segmentation',
                '-p', f'frame_period:={float(frame_period_s)}']
        for p in seg_params:
            argv += ['-p', p]
        cmds[f'segmentation_{cam}'] = argv
    argv = [py, '-m', 'clothmocap_tracker.node', '--ros-args', '-r', '__node:=tracker',
            '-p', f'rig_file:={os.path.join(seq, "rig.yaml")}',
            '-p', f'subject_file:={os.path.join(seq, "subject.yaml")}',
            '-p', f'camera_timeout:={float(camera_timeout)}']
    for p in tracker_params:
        argv += ['-p', p]
    cmds['tracker'] = argv
    return cmds


def player_command(seq, cameras, realtime, frame_timeout, startup_timeout, repeat=1,
                   python=None):
    """Return the player's argv for ``run`` (camera topics only, graph readiness waits).

    ``repeat`` > 1 plays the bag that many times with the stamps of later passes shifted
    (``--restamp``), so they stay strictly increasing (long load runs from a short bag).
    """
    py = python or sys.executable
    topics = list(bagio.camera_topics(cameras))
    argv = [py, '-m', 'clothmocap_bringup.player', os.path.join(seq, 'bag'), '--events',
            '--topics', *topics, '--frame-timeout', str(frame_timeout),
            '--startup-timeout', str(startup_timeout)]
    argv += ['--realtime', '--clock'] if realtime else ['--lockstep', '--retries', '2']
    argv += ['--status-topic', bagio.RECORDED_STATUS_TOPIC]
    if repeat > 1:
        argv += ['--repeat', str(int(repeat)), '--restamp']
    # The graph is up when the segmentation nodes take the images, the tracker and the
    # recorder take the silhouettes, the recorder takes every output and echoes the statuses.
    for cam in cameras:
        argv += ['--wait-sub', f'/{cam}/image_raw=1',
                 '--wait-pub', f'/{cam}/silhouette=1', '--wait-sub', f'/{cam}/silhouette=2']
    for topic in bagio.OUTPUT_TOPICS:
        argv += ['--wait-pub', f'{topic}=1', '--wait-sub', f'{topic}=1']
    argv += ['--wait-pub', f'{bagio.RECORDED_STATUS_TOPIC}=1']
    return argv


def recorder_command(out_bag, cameras, expected_frames, python=None):
    """Return the recorder's argv for ``run`` (every output topic, header-stamp log times)."""
    py = python or sys.executable
    topics = [f'{t}:{ty}' for t, ty in bagio.output_topics(cameras).items()]
    return [py, '-m', 'clothmocap_bringup.recorder', out_bag, *topics, '--events',
            '--pose-events', '--echo-status', bagio.RECORDED_STATUS_TOPIC, '--header-stamps',
            '--unique-stamps', '--expected-frames', str(expected_frames)]


class LastPose:
    """
    The newest complete pose (joint states and root pose of one stamp) the recorder wrote.

    Fed with the recorder's ``pose`` events (:func:`clothmocap_bringup.recorder.pose_event`)
    and ``status`` events: a frame whose status is in the bag too is preferred (a frame whose
    status was lost with a crashed tracker is played again and tracked from the one before).
    """

    def __init__(self, keep=8):
        self.keep = keep
        self.parts = {}          # stamp -> {'theta': (N_JOINTS,) list, 'pose': 7 floats}

    def add(self, event):
        """Take one ``pose`` event."""
        from clothmocap_core.kinematics import JOINT_NAMES
        import math
        entry = self.parts.setdefault(int(event['stamp']), {})
        if event.get('event') == 'status':
            entry['done'] = True
        elif 'position' in event:
            by_name = dict(zip(event.get('name', ()), event['position']))
            theta = [by_name.get(n) for n in JOINT_NAMES]
            if all(v is not None and math.isfinite(v) for v in theta):
                entry['theta'] = [float(v) for v in theta]
        elif 'pose' in event:
            pose = [float(v) for v in event['pose']]
            if len(pose) == 7 and all(math.isfinite(v) for v in pose):
                entry['pose'] = pose
        for old in sorted(self.parts)[:-self.keep]:
            del self.parts[old]

    def newest(self):
        """Return ``(stamp, root pose [x y z qx qy qz qw], theta)`` or None."""
        complete = [t for t, e in self.parts.items() if 'theta' in e and 'pose' in e]
        done = [t for t in complete if self.parts[t].get('done')]
        if not complete:
            return None
        stamp = max(done or complete)
        return stamp, self.parts[stamp]['pose'], self.parts[stamp]['theta']


def resume_parameters(pose, theta, frame):
    """
    Return the ROS arguments that make a restarted tracker resume from a recorded pose.

    Parameters
    ----------
    pose : sequence of 7 float
        Root pose M_root: x y z (m, world) qx qy qz qw.
    theta : sequence of float
        Joint angles, rad, contract order (``clothmocap_core.kinematics.JOINT_NAMES``).
    frame : int
        Input frame index the pose was recorded at.
    """
    def floats(values):
        return '[' + ','.join(repr(float(v)) for v in values) + ']'
    return ['--ros-args', '-p', f'initial_root_pose:={floats(pose)}',
            '-p', f'initial_joint_angles:={floats(theta)}', '-p', f'resume_frame:={int(frame)}']


class Run:
    """
    One run of the graph (see the module docstring).

    Parameters
    ----------
    seq : str
    out : str
    realtime : bool
    domain_id : int or None
    frame_timeout, camera_timeout, startup_timeout : float
        Seconds.
    report : bool
        Write the report after the run.
    node_commands : dict, optional
        Replace the node command lines (name -> argv); for tests with stand-in nodes.
    fork_server : bool
        Fork the segmentation nodes and the tracker from a process that has imported their
        cores and loaded their compiled kernels (:mod:`.forkserver`, ``FORK_PRELOAD``)
        instead of starting each as a fresh interpreter; the same command lines, the same
        results.  Not with ``node_commands``.
    """

    def __init__(self, seq, out, realtime=False, domain_id=None, frame_timeout=15.0,
                 camera_timeout=1.0, startup_timeout=90.0, overwrite=False, report=True,
                 profile='shm', tracker_params=(), seg_params=(), node_commands=None,
                 progress_every=10, quiet=False, repeat=1, fork_server=True):
        self.seq = os.path.abspath(seq)
        self.out = out
        self.realtime = realtime
        self.domain_id = domain_id
        self.camera_timeout = float(camera_timeout)
        # The frame timeout must exceed the tracker's camera timeout (it waits that long for
        # a missing camera before it publishes the frame's status).
        self.frame_timeout = max(float(frame_timeout), self.camera_timeout + 2.0)
        self.startup_timeout = float(startup_timeout)
        self.overwrite = overwrite
        self.make_report = report
        self.profile = profile
        self.tracker_params = tracker_params
        self.seg_params = seg_params
        self.custom_nodes = node_commands
        self.progress_every = progress_every
        self.quiet = quiet
        self.repeat = max(int(repeat), 1)
        self.fork_server = bool(fork_server) and node_commands is None
        self.forkserver = None
        self.stop_signal = None
        self.summary = {}

    # -- pre-flight ----------------------------------------------------------------------

    def preflight(self):
        """Validate everything before any node starts; raise ContractError.

        The fork server (``fork_server``) starts once the output directory is accepted and
        loads the nodes' modules while the bag is read (its two halves on the two cores);
        it forks nothing before the pre-flight has passed.
        """
        from clothmocap_core.sequence import load_sequence
        self.out = check_out_dir(self.out, self.overwrite, self.seq)
        if self.fork_server and self.forkserver is None:
            self.forkserver = self._start_forkserver()
        self.sequence = load_sequence(self.seq)
        return self.sequence

    def _start_forkserver(self):
        """Start the fork server; its log goes to ``logs/`` once the graph starts."""
        from .forkserver import ForkServer
        return ForkServer(list(FORK_PRELOAD), _process_env(os.environ), None)

    # -- the graph -----------------------------------------------------------------------

    def _on_signal(self, signum, _frame):
        if self.stop_signal is None:
            self.stop_signal = signum

    def _print(self, *args):
        if not self.quiet:
            print(*args, flush=True)

    def execute(self):
        """Run pre-flight, graph, shutdown and report; return the exit status."""
        from clothmocap_core.errors import ContractError
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            t0 = time.monotonic()
            try:
                self.preflight()
                self.summary['preflight_s'] = time.monotonic() - t0
            except ContractError as e:
                print(str(e), file=sys.stderr)
                return EXIT_CONTRACT
            finally:
                if self.forkserver is not None and 'preflight_s' not in self.summary:
                    self.forkserver.close()     # the pre-flight failed or was interrupted
            if self.stop_signal:
                if self.forkserver is not None:
                    self.forkserver.close()
                return 128 + self.stop_signal
            try:
                status = self._run_graph()
            except RunError as e:
                print(f'clothmocap run: {e}', file=sys.stderr)
                self._write_summary()
                return EXIT_FAILED
            if self.make_report and self.summary.get('frames_done', 0) > 0:
                self._report()
            self._write_summary()
            self._print_summary()
            return status
        finally:
            for s, h in old.items():
                signal.signal(s, h)

    def _run_graph(self):
        from .dds import free_domain_id, ros_env
        from .processes import ProcessGroup
        seq = self.sequence
        cameras = seq.rig.names
        n_frames = seq.bag.n_frames * self.repeat
        stamps = [int(t) for t in seq.bag.stamps]
        shift = stamps[-1] - stamps[0] + seq.bag.frame_period_ns if stamps else 0
        frame_index = {t + k * shift: k * len(stamps) + i for k in range(self.repeat)
                       for i, t in enumerate(stamps)}
        domain = self.domain_id if self.domain_id is not None else free_domain_id()
        # The UDP-only profile with LOCALHOST discovery lost best-effort images on this
        # machine (see tests/test_graph_multihost.py); with it, discover on the subnet.
        env = _process_env(dict(os.environ, **ros_env(
            domain, profile=self.profile,
            discovery_range='SUBNET' if self.profile == 'udp' else 'LOCALHOST')))
        env['RCUTILS_COLORIZED_OUTPUT'] = '0'
        logs = os.path.join(self.out, 'logs')
        out_bag = os.path.join(self.out, 'bag')
        group = ProcessGroup(logs, env, forkserver=self.forkserver, fork_modules=FORK_MODULES)
        if self.forkserver is not None:
            self.forkserver.log_to(os.path.join(logs, 'forkserver.log'))
        period = seq.bag.frame_period_ns / 1e9
        nodes = self.custom_nodes or node_commands(
            self.seq, cameras, self.camera_timeout, period, self.tracker_params,
            self.seg_params)
        s = self.summary
        s.update(sequence=self.seq, out=self.out, bag=out_bag, logs=logs, domain_id=domain,
                 mode='realtime' if self.realtime else 'lockstep', frames_total=n_frames,
                 input_defects=seq.bag.n_defects, cameras=cameras, frames_done=0,
                 outcomes={k: 0 for k in OUTCOMES}, timeouts=0, restarts={},
                 frame_timeout_s=self.frame_timeout, camera_timeout_s=self.camera_timeout)
        t_start = time.monotonic()
        progress = Progress(n_frames, every=self.progress_every,
                            line_stream=sys.stdout if not self.quiet else open(os.devnull, 'w'))
        self._print(f'clothmocap run: {seq.path} ({n_frames} frames, {len(cameras)} cameras, '
                    f'{s["mode"]}, ROS domain {domain}); logs in {logs}')
        try:
            # The tracker takes longest to come up: it goes first.
            for name in sorted(nodes, key=lambda n: n != 'tracker'):
                group.start(name, nodes[name], title=name.replace('segmentation_', 'seg_'))
            group.start('recorder', recorder_command(out_bag, cameras, n_frames), events=True)
            group.start('player', player_command(
                self.seq, cameras, self.realtime, self.frame_timeout, self.startup_timeout,
                self.repeat), events=True)
            status = self._supervise(group, nodes, progress, t_start, frame_index)
        finally:
            progress.close()
            t_stop = time.monotonic()
            self._shutdown(group)
            group.close()
            s['shutdown_s'] = time.monotonic() - t_stop
            s['wall_s'] = time.monotonic() - t_start
        return status

    def _restart_argv(self, node, argv, last_pose, frame_index):
        """Return the argv a crashed ``node`` is restarted with, and a note for the log."""
        if node != 'tracker':
            return argv, ''
        newest = last_pose.newest()
        if newest is None:
            return argv, ' (no pose recorded yet: it starts afresh)'
        stamp, pose, theta = newest
        frame = frame_index.get(stamp, self.summary.get('frames_done', 1) - 1)
        self.summary.setdefault('resumed_from', []).append({'frame': frame, 'stamp': stamp})
        return (list(argv) + resume_parameters(pose, theta, frame),
                f' from the last recorded pose (frame {frame})')

    def _supervise(self, group, nodes, progress, t_start, frame_index=None):
        import collections
        import queue
        s = self.summary
        frame_index = frame_index or {}
        last_pose = LastPose()
        defects_before = 0       # tracker defects counted by earlier tracker processes
        last_defects = 0
        done_stamps = set()
        sent, latency = {}, []
        # Status of one frame seen -> the next frame published (the player's share: reading
        # the bag and publishing the images), seconds.
        last_done_t, gaps = None, []
        recorder_statuses = 0
        player_done = None
        interrupted_at = None
        stopping_player = False
        deferred = collections.deque()   # events taken out of order (see the restarts)
        while True:
            try:
                name, ev = deferred.popleft() if deferred else group.events.get(timeout=0.2)
            except queue.Empty:
                name, ev = None, None
            if ev is not None:
                kind = ev.get('event')
                if name == 'player':
                    if kind == 'published' and 't' in ev:
                        sent.setdefault(ev['stamp'], ev['t'])
                        if last_done_t is not None:
                            gaps.append(ev['t'] - last_done_t)
                            last_done_t = None
                    elif kind == 'ready':
                        s['startup_s'] = time.monotonic() - t_start
                        progress.start()
                    elif kind == 'frame':
                        if ev['stamp'] not in done_stamps:
                            done_stamps.add(ev['stamp'])
                            if ev['stamp'] in sent and 't' in ev:
                                latency.append((ev['t'] - sent[ev['stamp']],
                                                ev.get('processing_ms', 0.0) / 1000.0))
                                last_done_t = ev['t']
                            outcome = ev.get('outcome', 0)
                            key = OUTCOMES[outcome] if 0 <= outcome < len(OUTCOMES) \
                                else str(outcome)
                            s['outcomes'][key] = s['outcomes'].get(key, 0) + 1
                            s['frames_done'] = len(done_stamps)
                            last_defects = ev.get('defects', 0)
                            s['tracker_defects'] = defects_before + last_defects
                            progress.update(len(done_stamps) + s['timeouts'])
                    elif kind == 'timeout':
                        s['timeouts'] += 1
                        s.setdefault('timeout_stamps', []).append(ev['stamp'])
                        progress.update(len(done_stamps) + s['timeouts'])
                    elif kind == 'retry':
                        s['retries'] = s.get('retries', 0) + 1
                    elif kind == 'startup_failed':
                        raise RunError(f'{ev.get("reason")} (see the logs in {s["logs"]})')
                    elif kind == 'done':
                        player_done = ev
                        s['play_s'] = time.monotonic() - t_start - s.get('startup_s', 0.0)
                    elif kind == 'eof' and player_done is None and not stopping_player:
                        rc = group.children['player'].wait(5.0)
                        raise RunError(f'the player exited with status {rc} (see '
                                       f'{group.children["player"].log_path})')
                elif name == 'recorder':
                    if kind == 'pose':
                        last_pose.add(ev)
                    elif kind == 'status':
                        recorder_statuses = ev['n']
                        last_pose.add(ev)
                    elif kind == 'closed':
                        s['recorded'] = ev.get('counts', {})
                    elif kind == 'eof' and player_done is None:
                        rc = group.children['recorder'].wait(5.0)
                        raise RunError(f'the recorder exited with status {rc} (see '
                                       f'{group.children["recorder"].log_path})')
            # Crashed nodes: fatal during start-up, restarted while playing.
            for node in nodes:
                child = group.children[node]
                rc = child.poll()
                if rc is None or player_done is not None or self.stop_signal:
                    continue
                if 'startup_s' not in s:
                    raise RunError(f'{node} exited during start-up with status {rc} (see '
                                   f'{child.log_path})')
                if child.restarts >= MAX_RESTARTS:
                    raise RunError(f'{node} exited with status {rc} {child.restarts + 1} '
                                   f'times (see {child.log_path})')
                # Poses the recorder wrote before the crash are still in the event queue.
                while True:
                    try:
                        pname, pev = group.events.get_nowait()
                    except queue.Empty:
                        break
                    if pname == 'recorder' and pev.get('event') in ('pose', 'status'):
                        last_pose.add(pev)
                    if not (pname == 'recorder' and pev.get('event') == 'pose'):
                        deferred.append((pname, pev))
                argv, note = self._restart_argv(node, nodes[node], last_pose, frame_index)
                print(f'clothmocap run: {node} exited with status {rc}; restarting it{note}',
                      file=sys.stdout, flush=True)
                if node == 'tracker':
                    defects_before += last_defects
                    last_defects = 0
                group.restart(node, argv)
                s['restarts'][node] = child.restarts
            if self.stop_signal and not stopping_player:
                stopping_player = True
                interrupted_at = time.monotonic()
                group.children['player'].signal(signal.SIGINT)
            if player_done is not None or (stopping_player and
                                           group.children['player'].poll() is not None):
                break
            if stopping_player and time.monotonic() - interrupted_at > 5.0:
                break
        if latency:
            import numpy as np
            lat = np.array(latency)
            # Round trip image out -> status back; the tracker's own share; the rest is the
            # segmentation nodes plus the transport.
            s['latency_ms'] = {
                'round_trip_median': float(np.median(lat[:, 0]) * 1000),
                'tracker_median': float(np.median(lat[:, 1]) * 1000),
                'segmentation_and_transport_median': float(np.median(lat[:, 0] - lat[:, 1])
                                                           * 1000),
                'round_trip_mean': float(np.mean(lat[:, 0]) * 1000),
                'tracker_mean': float(np.mean(lat[:, 1]) * 1000)}
            if gaps:
                s['latency_ms']['player_gap_median'] = float(np.median(gaps) * 1000)
                s['latency_ms']['player_gap_mean'] = float(np.mean(gaps) * 1000)
        if player_done is not None:
            for key in ('missing_status', 'late', 'skipped_duplicates', 'unexpected_status'):
                if key in player_done:
                    s[key] = player_done[key]
        # Every status the player saw must reach the bag before the recorder stops.
        deadline = time.monotonic() + (2.0 if self.stop_signal else 10.0)
        while recorder_statuses < len(done_stamps) and time.monotonic() < deadline:
            try:
                name, ev = group.events.get(timeout=0.1)
            except queue.Empty:
                continue
            if name == 'recorder' and ev.get('event') == 'status':
                recorder_statuses = ev['n']
        s['recorder_statuses'] = recorder_statuses
        if self.stop_signal:
            s['interrupted'] = signal.Signals(self.stop_signal).name
            return 128 + self.stop_signal
        return EXIT_OK

    def _shutdown(self, group):
        """Stop the player, the recorder and the nodes together.

        By now the player has played its last frame (or was interrupted) and every status it
        saw has reached the recorder (see :meth:`_supervise`), which records none of the
        player's topics: all may stop at once while the recorder drains and closes the bag
        (one after the other, the player's exit, then the recorder's and the nodes' took
        1.5 s of a run).
        """
        import queue
        s = self.summary
        rest = [n for n in group.children if n not in ('player', 'recorder')]
        for name in ['player'] + rest + ['recorder']:
            if name in group.children and group.children[name].poll() is None:
                group.children[name].signal(signal.SIGINT)
        codes = group.stop(['player'], timeout=5.0, send=False)
        if 'recorder' in group.children:
            codes.update(group.stop(['recorder'], timeout=60.0, send=False))
            while True:
                try:
                    name, ev = group.events.get_nowait()
                except queue.Empty:
                    break
                if name == 'recorder' and ev.get('event') == 'closed':
                    s['recorded'] = ev.get('counts', {})
        # The nodes hold nothing the bag still needs: after 2 s they are killed.
        codes.update(group.stop(rest, timeout=2.0, send=False))
        s['exit_status'] = dict(codes)
        s['exit_after_s'] = dict(group.exit_after)

    # -- outputs -------------------------------------------------------------------------

    def _report(self):
        from .report import write_report
        try:
            self.summary['report'] = write_report(self.seq, self.out, self.sequence,
                                                  run_summary=self.summary)
        except Exception as e:  # the run's outputs stand even if the report fails
            self.summary['report_error'] = f'{type(e).__name__}: {e}'
            print(f'clothmocap run: report failed: {type(e).__name__}: {e}', file=sys.stdout)

    def _write_summary(self):
        if not os.path.isdir(self.out or ''):
            return
        with open(os.path.join(self.out, 'run.json'), 'w') as f:
            json.dump(self.summary, f, indent=2, default=str)

    def _print_summary(self):
        s = self.summary
        done = s.get('frames_done', 0)
        wall = s.get('wall_s', 0.0)
        lines = []
        if s.get('interrupted'):
            lines.append(f'interrupted by {s["interrupted"]} after {done} of '
                         f'{s["frames_total"]} frames; the output bag holds every frame '
                         'finished so far')
        fps = done / wall if wall > 0 else 0.0
        lines.append(f'{done}/{s["frames_total"]} frames in {format_duration(wall)} '
                     f'({wall:.1f} s, {fps:.2f} frames/s including start-up '
                     f'{s.get("startup_s", 0.0):.1f} s)')
        lines.append('outcomes: ' + ', '.join(f'{k} {v}' for k, v in s['outcomes'].items()))
        defects = [f'{s.get("input_defects", 0)} in the input bag (pre-flight)']
        if s.get('tracker_defects'):
            defects.append(f'{s["tracker_defects"]} frames flagged by the tracker')
        if s.get('skipped_duplicates'):
            defects.append(f'{s["skipped_duplicates"]} duplicated-stamp messages not played')
        lines.append('defects: ' + '; '.join(defects))
        if s.get('timeouts'):
            lines.append(f'timeouts: {s["timeouts"]} frames got no status within '
                         f'{s["frame_timeout_s"]:g} s')
        if s['mode'] == 'realtime':
            lines.append(f'not kept up: {s.get("missing_status", 0)} frames without a status, '
                         f'{s.get("late", 0)} frames whose status came after the next frame')
        if s.get('retries'):
            lines.append(f'frames sent again after a timeout: {s["retries"]}')
        if s.get('restarts'):
            lines.append('restarted: ' + ', '.join(f'{k} x{v}' for k, v in
                                                   s['restarts'].items()))
        rec = s.get('recorded', {})
        lines.append(f'output bag: {s["bag"]} ({rec.get("/joint_states", 0)} joint states, '
                     f'{rec.get(bagio.STATUS_TOPIC, 0)} statuses)')
        lines.append(f'logs: {s["logs"]}')
        rep = s.get('report')
        if rep:
            acc = rep.get('accuracy_line')
            if acc:
                lines.append(f'accuracy: {acc}')
            lines.append(f'report: {rep["summary"]}')
        self._print('\n'.join(lines))


def add_arguments(subparsers):
    """Register ``clothmocap run``."""
    p = subparsers.add_parser('run', help='run the node graph on a sequence')
    p.add_argument('seq', help='sequence directory (bag/, rig.yaml, subject.yaml)')
    p.add_argument('--out', required=True, metavar='DIR', help='output directory')
    p.add_argument('--overwrite', action='store_true', help='replace a non-empty DIR')
    p.add_argument('--realtime', action='store_true',
                   help='play at the recorded rate instead of lockstep')
    p.add_argument('--domain-id', type=int, help='ROS domain (default: a free one)')
    p.add_argument('--dds-profile', choices=('shm', 'udp'), default='shm',
                   help='Fast DDS profile: shm (shared memory + UDP) or udp only')
    p.add_argument('--frame-timeout', type=float, default=15.0, metavar='S',
                   help="lockstep: seconds to wait for a frame's status (default 15)")
    p.add_argument('--camera-timeout', type=float, default=1.0, metavar='S',
                   help='tracker: seconds to wait for a missing camera (default 1)')
    p.add_argument('--startup-timeout', type=float, default=90.0, metavar='S')
    p.add_argument('--tracker-param', action='append', default=[], metavar='NAME:=VALUE')
    p.add_argument('--seg-param', action='append', default=[], metavar='NAME:=VALUE')
    p.add_argument('--repeat', type=int, default=1, metavar='N',
                   help='play the bag N times, stamps shifted (load tests; no report)')
    p.add_argument('--no-report', action='store_true', help='skip the report')
    p.add_argument('--no-fork-server', action='store_true',
                   help='start each node as a fresh interpreter instead of forking it from '
                        'a process that has loaded the nodes\' modules and kernels')
    p.set_defaults(func=cmd_run)
    return p


def cmd_run(args):
    """Run ``clothmocap run``; return the exit status."""
    run = Run(args.seq, args.out, realtime=args.realtime, domain_id=args.domain_id,
              frame_timeout=args.frame_timeout, camera_timeout=args.camera_timeout,
              startup_timeout=args.startup_timeout, overwrite=args.overwrite,
              report=not args.no_report and args.repeat == 1, profile=args.dds_profile,
              tracker_params=args.tracker_param, seg_params=args.seg_param,
              repeat=args.repeat, fork_server=not args.no_fork_server)
    return run.execute()
