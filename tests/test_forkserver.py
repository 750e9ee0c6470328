"""
The fork server ``clothmocap run`` starts the nodes from (clothmocap_bringup.forkserver).

A probe module stands in for a node: the forked child must run its ``main()`` with the
request's arguments and environment, in a process group of its own, with stdout and stderr in
its log, the name it was given, its own random seed and the preload already done in the
server; exit statuses (a return value, a SystemExit, an exception, a signal) must come back as
``subprocess.Popen`` gives them; and a server that cannot serve (its preload raises, or leaves
a thread running) must not lose a child: those start by ``Popen`` with the same command line.
"""

import os
import signal
import sys
import textwrap
import time

import pytest

from clothmocap_bringup.forkserver import ForkServer
from clothmocap_bringup.processes import ProcessGroup

PROBE = textwrap.dedent('''
    import os
    import sys
    import threading
    import time

    import numpy as np

    PRELOADED_BY = None


    def preload():
        global PRELOADED_BY
        PRELOADED_BY = os.getpid()
        np.random.random()      # numpy's global generator exists (and is seeded) in the server


    def broken():
        raise RuntimeError('this preload fails')


    def leave_a_thread():
        threading.Thread(target=time.sleep, args=(30,), daemon=True).start()


    def main():
        what = sys.argv[1]
        print(f'probe {what} pid={os.getpid()} pgid={os.getpgid(0)} '
              f'preloaded={PRELOADED_BY is not None and PRELOADED_BY != os.getpid()} '
              f'env={os.environ.get("PROBE_VALUE")} '
              f'name={open("/proc/self/comm").read().strip()} rnd={np.random.random()}',
              flush=True)
        print('on stderr', file=sys.stderr, flush=True)
        if what == 'sleep':
            time.sleep(60)
        if what == 'raise':
            raise ValueError('probe failed')
        if what == 'exit':
            sys.exit(int(sys.argv[2]))
        return int(sys.argv[2]) if len(sys.argv) > 2 else 0


    if __name__ == '__main__':      # as started by Popen (python -m fs_probe)
        sys.exit(main())
''')


@pytest.fixture
def probe_env(tmp_path):
    (tmp_path / 'fs_probe.py').write_text(PROBE)
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(tmp_path)] + [
        p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    env['PROBE_VALUE'] = 'from-request'
    return env


def _argv(*args):
    return [sys.executable, '-m', 'fs_probe', *args]


def _log(path):
    with open(path) as f:
        return f.read()


def test_forked_child_runs_main_with_its_status_log_and_group(probe_env, tmp_path):
    server = ForkServer(['fs_probe:preload'], probe_env, str(tmp_path / 'server.log'))
    try:
        returns = server.spawn(_argv('return', '3'), str(tmp_path / 'a.log'), probe_env,
                               title='probe_returns_3')
        exits = server.spawn(_argv('exit', '4'), str(tmp_path / 'b.log'), probe_env)
        raises = server.spawn(_argv('raise'), str(tmp_path / 'c.log'), probe_env)
        assert returns.wait(30) == 3
        assert exits.wait(30) == 4
        assert raises.wait(30) == 1
        assert server.ready and server.failed is None
    finally:
        server.close()
    text = _log(tmp_path / 'a.log')
    pid = returns.pid
    assert (f'probe return pid={pid} pgid={pid} preloaded=True env=from-request '
            'name=probe_returns_3' in text)
    assert 'on stderr' in text
    assert 'ValueError: probe failed' in _log(tmp_path / 'c.log')
    rnd = [_log(tmp_path / f'{n}.log').split('rnd=')[1].split()[0] for n in 'abc']
    assert len(set(rnd)) == 3     # numpy's global generator seeded afresh in each child
    assert pid != os.getpid() and returns.poll() == 3


def test_signal_reaches_the_child_and_its_status_is_negative(probe_env, tmp_path):
    server = ForkServer(['fs_probe:preload'], probe_env, str(tmp_path / 'server.log'))
    group = ProcessGroup(str(tmp_path / 'logs'), probe_env, forkserver=server,
                         fork_modules=['fs_probe'])
    try:
        child = group.start('sleeper', _argv('sleep'))
        assert child.launcher is group.forkserver
        t_end = time.monotonic() + 30
        while 'probe sleep pid=' not in _log(child.log_path) and time.monotonic() < t_end:
            time.sleep(0.05)
        assert child.poll() is None
        codes = group.stop(['sleeper'], signum=signal.SIGTERM, timeout=10)
        assert codes == {'sleeper': -signal.SIGTERM}
        # a restarted child is forked again
        group.restart('sleeper', _argv('return', '5'))
        assert child.wait(30) == 5
        assert _log(child.log_path).count(' pgid=') == 2
    finally:
        group.stop_all(timeout=5)
        group.close()


@pytest.mark.parametrize('preload', ['fs_probe:broken', 'fs_probe:leave_a_thread'])
def test_a_server_that_cannot_serve_loses_no_child(probe_env, tmp_path, preload):
    server = ForkServer([preload], probe_env, str(tmp_path / 'server.log'))
    try:
        child = server.spawn(_argv('return', '6'), str(tmp_path / 'a.log'), probe_env)
        assert child.wait(60) == 6
        assert server.failed is not None
        late = server.spawn(_argv('return', '7'), str(tmp_path / 'b.log'), probe_env)
        assert late.wait(60) == 7
    finally:
        server.close()
    assert 'probe return' in _log(tmp_path / 'a.log')
    assert 'preloaded=False' in _log(tmp_path / 'a.log')
    assert 'fork server given up' in _log(tmp_path / 'server.log')
