"""
Child processes of the node graph: start, watch, stop, never orphan (no rclpy import).

Every child runs in a process group of its own (so a terminal Ctrl-C reaches only the
orchestrator, which then stops the graph in order: player, recorder, nodes) and gets
``PR_SET_PDEATHSIG`` = SIGTERM, so it also ends if the orchestrator itself is killed.
stdout and stderr go to ``<logs>/<name>.log``; children started with ``events=True`` write
JSON-line events on stdout instead, which a reader thread puts on a queue (and copies into
the log).
"""

import ctypes
import json
import os
import queue
import signal
import subprocess
import threading
import time

_PR_SET_PDEATHSIG = 1


def _child_setup():
    """Run in the child before exec: die with the parent (Linux)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass


class Child:
    """One running child process (see :class:`ProcessGroup`)."""

    def __init__(self, name, argv, env, log_path, events_queue=None, cwd=None, launcher=None,
                 title=None):
        self.name = name
        self.launcher = launcher
        self.title = title or name
        self.argv = list(argv)
        self.env = env
        self.log_path = log_path
        self.cwd = cwd
        self.events_queue = events_queue
        self.restarts = 0
        self.proc = None
        self.started = None
        self._log = None
        self._reader = None
        self.start()

    def start(self):
        """Start (or restart) the process."""
        self._log = open(self.log_path, 'ab', buffering=0)
        stamp = time.strftime('%H:%M:%S') + f'.{int(time.time() * 1000) % 1000:03d}'
        self._log.write(f'# {stamp} start: {" ".join(self.argv)}\n'.encode())
        stdout = subprocess.PIPE if self.events_queue is not None else self._log
        if self.launcher is not None:
            self.proc = self.launcher.spawn(self.argv, self.log_path, self.env, self.cwd,
                                            title=self.title)
        else:
            self.proc = subprocess.Popen(
                self.argv, env=self.env, cwd=self.cwd, stdin=subprocess.DEVNULL,
                stdout=stdout, stderr=self._log, process_group=0, preexec_fn=_child_setup)
        self.started = time.monotonic()
        if self.events_queue is not None:
            self._reader = threading.Thread(target=self._read_events, daemon=True,
                                            name=f'events-{self.name}')
            self._reader.start()

    def _read_events(self):
        proc = self.proc
        for line in proc.stdout:
            self._log.write(line)
            try:
                event = json.loads(line)
            except ValueError:
                continue
            if isinstance(event, dict):
                self.events_queue.put((self.name, event))
        self.events_queue.put((self.name, {'event': 'eof'}))

    @property
    def pid(self):
        """Return the process id."""
        return self.proc.pid

    def poll(self):
        """Return the exit status, or None while running."""
        return self.proc.poll()

    def signal(self, signum):
        """Send ``signum`` to the child's process group (ignored if already gone)."""
        try:
            os.killpg(self.proc.pid, signum)
        except (ProcessLookupError, PermissionError):
            pass

    def wait(self, timeout):
        """Wait up to ``timeout`` s; return the exit status or None."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def finish(self):
        """Join the event reader and close the log (after the process has exited)."""
        if self._reader is not None:
            self._reader.join(timeout=2.0)
        if self._log is not None:
            rc = self.proc.poll()
            try:
                stamp = time.strftime('%H:%M:%S') + f'.{int(time.time() * 1000) % 1000:03d}'
                self._log.write(f'# {stamp} exit status {rc}\n'.encode())
                self._log.close()
            except ValueError:
                pass
            self._log = None


class ProcessGroup:
    """
    The processes of one graph.

    Parameters
    ----------
    log_dir : str
        Where ``<name>.log`` files go (created).
    env : dict
        Environment of every child.
    cwd : str or None
    forkserver : clothmocap_bringup.forkserver.ForkServer or None
        Children started as ``python -m M`` with ``M`` in ``fork_modules`` (without events)
        are forked from it; :meth:`close` ends it.
    fork_modules : sequence of str
    """

    def __init__(self, log_dir, env, cwd=None, forkserver=None, fork_modules=()):
        os.makedirs(log_dir, exist_ok=True)
        self.log_dir = log_dir
        self.env = env
        self.cwd = cwd
        self.children = {}
        self.events = queue.Queue()
        self.exit_after = {}
        self.fork_modules = set(fork_modules)
        self.forkserver = forkserver

    def _launcher(self, argv, events):
        """The fork server if ``argv`` is one of its modules' command lines, else None."""
        if (self.forkserver is None or events or len(argv) < 3 or argv[1] != '-m'
                or argv[2] not in self.fork_modules):
            return None
        return self.forkserver

    def start(self, name, argv, events=False, title=None):
        """Start a child called ``name``; return its :class:`Child`.

        ``title``: the process name of a forked child (default ``name``; 15 bytes are kept).
        """
        if name in self.children:
            raise ValueError(f'child {name} already started')
        child = Child(name, argv, self.env, os.path.join(self.log_dir, f'{name}.log'),
                      self.events if events else None, cwd=self.cwd,
                      launcher=self._launcher(argv, events), title=title)
        self.children[name] = child
        return child

    def restart(self, name, argv=None):
        """Restart an exited child (with ``argv`` instead of its last command line); return it."""
        child = self.children[name]
        child.finish()
        child.restarts += 1
        if argv is not None:
            child.argv = list(argv)
        child.start()
        return child

    def alive(self):
        """Return the names of children still running."""
        return [n for n, c in self.children.items() if c.poll() is None]

    def stop(self, names, signum=signal.SIGINT, timeout=5.0, send=True):
        """
        Signal ``names`` and wait for them; SIGKILL whatever is left after ``timeout``.

        With ``send=False`` they are only waited for (already signalled). The seconds each
        child took to exit after this call are kept in ``self.exit_after``.

        Returns
        -------
        dict of str to int
            Exit status per child.
        """
        names = [n for n in names if n in self.children]
        t0 = time.monotonic()
        for n in names:
            if send and self.children[n].poll() is None:
                self.children[n].signal(signum)
        waiting = set(names)
        while waiting and time.monotonic() - t0 < timeout:
            for n in list(waiting):
                if self.children[n].poll() is not None:
                    waiting.discard(n)
                    self.exit_after[n] = time.monotonic() - t0
            if waiting:
                time.sleep(0.02)
        for n in names:
            child = self.children[n]
            if child.poll() is None:
                child.signal(signal.SIGKILL)
                child.wait(5.0)
                self.exit_after[n] = None
            child.finish()
        return {n: self.children[n].poll() for n in names}

    def stop_all(self, timeout=5.0):
        """Stop every child (SIGINT, then SIGKILL after ``timeout``)."""
        return self.stop(list(self.children), timeout=timeout)

    def close(self):
        """End the fork server, if any (after the children it forked have been stopped)."""
        if self.forkserver is not None:
            self.forkserver.close()
