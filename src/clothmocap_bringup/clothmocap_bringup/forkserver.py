"""
A fork server for the graph's node processes: their imports and compiled kernels loaded once.

Every segmentation node and the tracker import numpy, OpenCV and numba, and numba's first
kernel in a process initializes its CPU target (0.4-0.5 s) before it loads anything from its
cache: about 1 s of CPU per node process before its first frame, five times over while seven
processes start on two cores.  ``clothmocap run`` therefore starts one server process that
imports the pure core modules and loads their kernels (``module:function`` specs, e.g.
``clothmocap_segmentation.levelset:warm_up``), and forks the nodes from it: each is still a
process of its own, with its own ROS context and DDS participant (rclpy is imported and
initialized after the fork: importing it starts two threads), its log file, process group and
exit status, started by the same command line as before (``python -m module args``, run as
``module.main()``).  Its ``/proc/<pid>/cmdline`` is the server's; its name (``comm``: ``top``,
``ps -o comm``, ``pgrep``) is the title it was started with (``tracker``, ``seg_cam0``).

Protocol (JSON lines): the server reads requests on stdin, ``{"id": n, "argv": [...],
"log": path, "env": {...}, "cwd": dir}`` with ``argv = [python, "-m", module, args...]``,
and writes events on stdout: ``{"event": "ready"}`` after the preload, ``{"event":
"started", "id": n, "pid": p}``, ``{"event": "exit", "pid": p, "status": s}`` (status as
``subprocess.Popen.returncode``: negative for a signal), ``{"event": "error", "id": n,
"message": ...}`` when it cannot fork.  It exits when its stdin closes and its children have
exited.  The server has a single thread, checked after the preload: a fork copies only the
calling thread, and a library whose threads vanished in the child could wait for them.

:class:`ForkServer` is the orchestrator's end (no rclpy import): :meth:`ForkServer.spawn`
returns at once a :class:`ForkedProcess`, which answers ``pid``, ``poll()`` and ``wait()``
as a ``subprocess.Popen`` does.  If the server fails (a preload that raises, the server
killed), the requests it has not started are started by ``subprocess.Popen`` instead, with
the same command line.
"""

import ctypes
import importlib
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
import traceback

from .processes import _child_setup

_PR_SET_NAME = 15


def _die_with_parent():
    """Get SIGTERM when the parent process ends (Linux); return False if it already has."""
    parent = os.getppid()
    _child_setup()
    return os.getppid() == parent


# -- the server --------------------------------------------------------------------------------

def _emit(event):
    os.write(1, (json.dumps(event) + '\n').encode())


def _set_name(name):
    """Set this process's name (``/proc/<pid>/comm``, what ``top`` and ``pgrep`` show)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_NAME, name.encode()[:15], 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass


def _reseed():
    """Seed numpy's inherited global generator afresh, as a fresh interpreter would.

    (Python's ``random`` reseeds itself after a fork.)
    """
    if 'numpy' in sys.modules:
        sys.modules['numpy'].random.seed()


def _run_child(request):
    """In the forked child: become the node ``request['argv']`` describes; never return."""
    status = 1
    try:
        os.setpgid(0, 0)
        if not _die_with_parent():
            os._exit(1)
        if request.get('title'):
            _set_name(request['title'])
        # As a fresh interpreter has them (SIGPIPE stays ignored, as Python sets it).
        for s in (signal.SIGTERM, signal.SIGCHLD):
            signal.signal(s, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        _reseed()
        log = os.open(request['log'], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)     # over the requests' pipe
        os.dup2(log, 1)      # over the events' pipe
        os.dup2(log, 2)
        os.close(log)
        os.close(null)
        if request.get('env') is not None:
            os.environ.clear()
            os.environ.update(request['env'])
        if request.get('cwd'):
            os.chdir(request['cwd'])
        argv = request['argv']
        module = argv[2]
        sys.argv = [module] + list(argv[3:])
        try:
            status = importlib.import_module(module).main()
        except SystemExit as e:
            status = e.code
        if isinstance(status, str):
            print(status, file=sys.stderr)
            status = 1
        status = int(status or 0)
    except KeyboardInterrupt:
        status = 128 + signal.SIGINT
    except BaseException:
        traceback.print_exc()
        status = 1
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(status)


def _start(request):
    """Fork the child of ``request``; return its pid."""
    argv = request.get('argv') or []
    if len(argv) < 3 or argv[1] != '-m':
        raise ValueError(f'argv must be [python, -m, module, ...], got {argv[:3]}')
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        _run_child(request)
    try:
        os.setpgid(pid, pid)   # also here, so that the pgid holds before "started" is sent
    except OSError:
        pass
    return pid


def _threads():
    """Return the number of threads of this process (native ones included; Linux)."""
    try:
        return len(os.listdir('/proc/self/task'))
    except OSError:  # pragma: no cover - not Linux
        return threading.active_count()


def serve(preload, inp=0):
    """Preload ``preload``, then fork children on request until stdin closes.

    Parameters
    ----------
    preload : list of str
        ``module`` or ``module:function``: modules imported before the first fork, and
        functions called (loading compiled kernels).  Nothing that starts a thread: importing
        rclpy starts two (its DDS libraries), so the children import rclpy themselves.
    inp : int
        File descriptor of the requests.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the orchestrator stops the children
    t0 = time.monotonic()
    for spec in preload:
        name, _, func = spec.partition(':')
        module = importlib.import_module(name)
        if func:
            getattr(module, func)()
    threads = _threads()
    print(f'forkserver: preloaded {", ".join(preload) or "nothing"} in '
          f'{time.monotonic() - t0:.2f} s', file=sys.stderr, flush=True)
    if threads > 1:
        raise RuntimeError(f'{threads} threads after the preload: a fork would copy one of '
                           'them only')
    _emit({'event': 'ready'})
    children = set()
    buf = b''
    open_ = True
    while open_ or children:
        if open_:
            ready, _, _ = select.select([inp], [], [], 0.05)
            if ready:
                chunk = os.read(inp, 65536)
                if not chunk:
                    open_ = False
                buf += chunk
                while b'\n' in buf:
                    line, buf = buf.split(b'\n', 1)
                    try:
                        request = json.loads(line)
                        pid = _start(request)
                    except Exception as e:   # a bad request or fork failure: say so, go on
                        _emit({'event': 'error', 'id': _request_id(line),
                               'message': f'{type(e).__name__}: {e}'})
                        continue
                    children.add(pid)
                    _emit({'event': 'started', 'id': request.get('id'), 'pid': pid})
        else:
            time.sleep(0.05)
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                children.clear()
                break
            if pid == 0:
                break
            children.discard(pid)
            try:
                _emit({'event': 'exit', 'pid': pid, 'status': os.waitstatus_to_exitcode(status)})
            except OSError:   # the orchestrator is gone
                pass


def _request_id(line):
    try:
        return json.loads(line).get('id')
    except (ValueError, AttributeError):
        return None


def main(argv=None):
    """``python -m clothmocap_bringup.forkserver MODULE...``: serve forks (see module doc)."""
    args = sys.argv[1:] if argv is None else argv
    _die_with_parent()
    serve(args)
    sys.stderr.flush()
    os._exit(0)     # without the interpreter's teardown of what it preloaded (0.2-0.4 s)


# -- the orchestrator's end --------------------------------------------------------------------

class ForkedProcess:
    """A child of the fork server, with the part of ``subprocess.Popen``'s API the graph uses.

    ``pid`` waits until the server has forked it (or it was started by ``Popen`` instead);
    ``poll()`` is None until then and while it runs.
    """

    def __init__(self, server, request, log_path):
        self._server = server
        self.request = request
        self.log_path = log_path
        self._pid = None
        self.returncode = None
        self._popen = None
        self._want_popen = False   # to be started by Popen, in the next caller's thread
        self._gone = False      # the server died: no exit status will come

    def _check(self):
        """Start the Popen fallback if it is due (in this thread: see :meth:`_fallback`)."""
        if self._want_popen and self._popen is None:
            with self._server.cond:
                if self._popen is None:
                    self._fallback()

    @property
    def pid(self):
        """Return the process id (waits up to the server's ``timeout`` for the fork)."""
        server = self._server
        with server.cond:
            if not server.cond.wait_for(
                    lambda: self._pid is not None or self._want_popen or self._popen,
                    server.timeout):
                server.fail('no answer from the fork server')
        self._check()
        return self._popen.pid if self._popen is not None else self._pid

    def poll(self):
        """Return the exit status, or None while running (or not started yet)."""
        self._check()
        if self._popen is not None:
            return self._popen.poll()
        with self._server.cond:
            if self.returncode is None and self._gone and self._pid is not None:
                try:
                    os.kill(self._pid, 0)
                except ProcessLookupError:
                    self.returncode = -signal.SIGTERM   # ended with the server
            return self.returncode

    def wait(self, timeout=None):
        """Wait up to ``timeout`` s; return the exit status or raise TimeoutExpired."""
        t_end = None if timeout is None else time.monotonic() + timeout
        while True:
            self._check()
            if self._popen is not None:
                left = None if t_end is None else max(t_end - time.monotonic(), 0.0)
                return self._popen.wait(timeout=left)
            rc = self.poll()
            if rc is not None:
                return rc
            if t_end is not None and time.monotonic() >= t_end:
                raise subprocess.TimeoutExpired(self.request['argv'], timeout)
            with self._server.cond:
                self._server.cond.wait(timeout=0.05)

    def _fallback(self):
        """Start this child by ``subprocess.Popen`` (the server could not); caller holds cond.

        Called in the orchestrator's thread that asks, never in the server's reader thread:
        ``PR_SET_PDEATHSIG`` fires when the *thread* that started a child ends.
        """
        log = open(self.log_path, 'ab', buffering=0)
        try:
            self._popen = subprocess.Popen(
                self.request['argv'], env=self.request.get('env'),
                cwd=self.request.get('cwd'), stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                process_group=0, preexec_fn=_child_setup)
        finally:
            log.close()


class _Log:
    """The fork server's log: held in memory until it has a file (:meth:`ForkServer.log_to`)."""

    def __init__(self, path=None):
        self.lock = threading.Lock()
        self.held = []
        self.file = None
        if path is not None:
            self.open(path)

    def open(self, path):
        with self.lock:
            if self.file is None:
                self.file = open(path, 'ab', buffering=0)
                self.file.write(b''.join(self.held))
                self.held = []

    def write(self, data):
        with self.lock:
            if self.file is not None and not self.file.closed:
                self.file.write(data)
            elif self.file is None:
                self.held.append(data)

    def close(self):
        with self.lock:
            if self.file is not None:
                self.file.close()


class ForkServer:
    """The orchestrator's end of a fork server process (see the module docstring).

    Parameters
    ----------
    preload : list of str
        ``module`` or ``module:function`` specs the server imports (and calls) before it
        forks (see :func:`serve`).
    env : dict
        The server's environment (its children get the one of their request).
    log_path : str or None
        The server's own log (its stderr; also the fallbacks).  None: held in memory until
        :meth:`log_to`.
    cwd : str or None
    timeout : float
        Seconds a child may wait for the server to fork it before ``Popen`` starts it.
    """

    def __init__(self, preload, env, log_path, cwd=None, timeout=60.0):
        self.timeout = float(timeout)
        self.cond = threading.Condition()
        self.pending = {}       # request id -> ForkedProcess not started yet
        self.by_pid = {}
        self.failed = None
        self.ready = False
        self.closing = False
        self._next = 0
        self._log = _Log(log_path)
        self.proc = subprocess.Popen(
            [sys.executable, '-m', 'clothmocap_bringup.forkserver'] + list(preload),
            env=env, cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            process_group=0, preexec_fn=_child_setup)
        self._reader = threading.Thread(target=self._read, daemon=True, name='forkserver')
        self._reader.start()
        self._stderr = threading.Thread(target=self._copy_stderr, daemon=True,
                                        name='forkserver-stderr')
        self._stderr.start()

    def log_to(self, path):
        """Write the server's log (what it said so far, and from now on) to ``path``."""
        self._log.open(path)

    def _copy_stderr(self):
        for line in self.proc.stderr:
            self._log.write(line)

    def spawn(self, argv, log_path, env=None, cwd=None, title=None):
        """Ask for ``argv`` ([python, -m, module, ...]) to be forked; return a ForkedProcess.

        ``title`` (at most 15 bytes) names the process for ``top``, ``ps -o comm`` and
        ``pgrep``: its command line (``ps -f``) is the server's.
        """
        with self.cond:
            self._next += 1
            request = {'id': self._next, 'argv': list(argv), 'log': log_path,
                       'env': dict(env) if env is not None else None, 'cwd': cwd,
                       'title': title}
            child = ForkedProcess(self, request, log_path)
            if self.failed is not None:
                child._fallback()
                return child
            self.pending[self._next] = child
            try:
                self.proc.stdin.write((json.dumps(request) + '\n').encode())
                self.proc.stdin.flush()
            except (OSError, ValueError) as e:
                self.fail(f'cannot write to the fork server: {e}')
            return child

    def fail(self, why):
        """Give up on the server: its pending children start by ``Popen``; caller holds cond."""
        if self.failed is None:
            self.failed = why
            if self.proc.poll() is None:
                self.proc.kill()    # so that it forks no late copy of a child started here
            self._log.write(f'# fork server given up: {why}\n'.encode())
        for child in self.pending.values():
            child._want_popen = True
        self.pending.clear()
        for child in self.by_pid.values():
            child._gone = True
        self.cond.notify_all()

    def _read(self):
        for line in self.proc.stdout:
            try:
                ev = json.loads(line)
            except ValueError:
                continue
            with self.cond:
                kind = ev.get('event')
                if kind == 'ready':
                    self.ready = True
                elif kind == 'started' and ev.get('id') in self.pending:
                    child = self.pending.pop(ev['id'])
                    child._pid = int(ev['pid'])
                    self.by_pid[child._pid] = child
                elif kind == 'exit' and ev.get('pid') in self.by_pid:
                    self.by_pid[ev['pid']].returncode = int(ev['status'])
                elif kind == 'error' and ev.get('id') in self.pending:
                    child = self.pending.pop(ev['id'])
                    self._log.write(f'# fork failed, started by Popen: {ev.get("message")}\n'
                                    .encode())
                    child._want_popen = True
                self.cond.notify_all()
        with self.cond:
            if not self.closing:
                self.fail(f'the fork server ended (status {self.proc.wait()})')

    def close(self, timeout=5.0):
        """Close the requests (the server exits once its children have); wait for it."""
        self.closing = True
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=2.0)
        self._stderr.join(timeout=2.0)
        self._log.close()


if __name__ == '__main__':
    sys.exit(main())
