#!/usr/bin/env python3
"""
Benchmark the DDS image path: K cameras x 640x480 rgb8 at 30 Hz between two processes.

Runs tests/dds_peer.py as subscriber and publisher on a free ROS domain with the shipped Fast
DDS profile (or another one, ``--profile udp``, or none, ``--profile none``) and prints the
delivery ratio and the latency percentiles (publish to callback, same clock).

    python bench/bench_dds.py [--cameras 4] [--seconds 10] [--reliability best_effort]
"""

import argparse
import json
import os
import subprocess
import sys

import numpy as np

from clothmocap_bringup.dds import free_domain_id, ros_env

PEER = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'tests', 'dds_peer.py')


def run(cameras, seconds, rate, reliability, profile):
    env = dict(os.environ, **ros_env(free_domain_id(), profile if profile != 'none' else 'shm'))
    if profile == 'none':
        env.pop('FASTRTPS_DEFAULT_PROFILES_FILE')
        env.pop('FASTDDS_DEFAULT_PROFILES_FILE')
    count = int(round(seconds * rate))
    args = ['--count', str(count), '--cameras', str(cameras), '--rate', str(rate),
            '--reliability', reliability, '--timeout', str(seconds + 20)]
    sub = subprocess.Popen([sys.executable, PEER, 'sub', *args], env=env, text=True,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    pub = None
    try:
        if sub.stdout.readline().strip() != 'subscriber ready':
            raise RuntimeError(f'subscriber failed: {sub.stderr.read()[-2000:]}')
        pub = subprocess.Popen([sys.executable, PEER, 'pub', *args], env=env, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        pub_out, pub_err = pub.communicate(timeout=seconds + 40)
        sub_out, sub_err = sub.communicate(timeout=seconds + 40)
    finally:
        for proc in (sub, pub):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    if pub.returncode or sub.returncode:
        raise RuntimeError(f'peer failed:\n{pub_err[-2000:]}\n{sub_err[-2000:]}')
    p = json.loads(pub_out.splitlines()[-1])
    s = json.loads(sub_out.splitlines()[-1])
    received = sum(len(v) for v in s['received'].values())
    corrupt = sum(len(v) for v in s['corrupt'].values())
    lat = np.array(s['latency_ms']) if s['latency_ms'] else np.array([np.nan])
    sent = count * cameras
    print(f'profile={profile} reliability={reliability} cameras={cameras} rate={rate:g} Hz '
          f'frames/camera={count}: delivered {received}/{sent} ({100.0 * received / sent:.1f}%), '
          f'corrupt {corrupt}, publisher late ticks {p["late"]}, send time {p["seconds"]:.2f} s')
    print(f'  latency ms: p50 {np.percentile(lat, 50):.1f}  p95 {np.percentile(lat, 95):.1f}  '
          f'p99 {np.percentile(lat, 99):.1f}  max {lat.max():.1f}')
    return received == sent and corrupt == 0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cameras', type=int, default=4)
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--rate', type=float, default=30.0, help='Hz')
    parser.add_argument('--reliability', choices=['best_effort', 'reliable'],
                        default='best_effort')
    parser.add_argument('--profile', choices=['shm', 'udp', 'none'], default='shm')
    args = parser.parse_args(argv)
    ok = run(args.cameras, args.seconds, args.rate, args.reliability, args.profile)
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
