"""
DDS settings shared by every process clothmocap starts.

Pure helpers (no rclpy import): the path of the shipped Fast DDS profile, the environment
variables a ROS 2 child process needs, and a free ROS domain id for isolated test graphs.

Typical use when starting a node in a subprocess::

    env = dict(os.environ, **ros_env(free_domain_id()))
    subprocess.Popen([...], env=env)
"""

import os
import random
import socket

#: Profiles shipped in ``share/clothmocap_bringup/config``: name -> file name.
PROFILES = {
    'shm': 'fastdds.xml',   # shared memory (32 MiB segment) + UDPv4: one machine
    'udp': 'fastdds_udp.xml',  # UDPv4 only: several hosts or network namespaces
}

#: RTPS port mapping (DDS-RTPS 9.6.1.1): port base, domain gain, participant gain, unicast
#: metatraffic offset d1.
_PB, _DG, _PG, _D1 = 7400, 250, 2, 10

#: Highest domain id whose ports stay below 65536 with the default mapping.
MAX_DOMAIN_ID = 232


def profile_path(profile='shm'):
    """
    Return the absolute path of a shipped Fast DDS profile.

    Looks in the installed share directory of clothmocap_bringup first (ament index), then
    next to the source tree (``<pkg>/config``), so the helper also works from PYTHONPATH.

    Parameters
    ----------
    profile : str
        ``'shm'`` (shared memory + UDPv4) or ``'udp'`` (UDPv4 only).

    Returns
    -------
    str
        Path of the XML file; raises FileNotFoundError naming the file if it is missing.
    """
    try:
        name = PROFILES[profile]
    except KeyError:
        raise ValueError(
            f'unknown DDS profile {profile!r}; expected one of {sorted(PROFILES)}') from None
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(os.path.join(
            get_package_share_directory('clothmocap_bringup'), 'config', name))
    except (ImportError, LookupError, ValueError):
        pass
    here = os.path.dirname(os.path.abspath(__file__))
    candidates.append(os.path.join(os.path.dirname(here), 'config', name))
    for path in candidates:
        if os.path.isfile(path):
            return os.path.realpath(path)
    raise FileNotFoundError(f'{name}: Fast DDS profile not found (looked in {candidates})')


def ros_env(domain_id=None, profile='shm', discovery_range='LOCALHOST'):
    """
    Return the environment variables every clothmocap ROS 2 process needs.

    Parameters
    ----------
    domain_id : int or None
        ROS_DOMAIN_ID to set (0 .. 232); None keeps the caller's ROS_DOMAIN_ID (not set in
        the result).
    profile : str
        Shipped Fast DDS profile, see :data:`PROFILES`.
    discovery_range : str
        ROS_AUTOMATIC_DISCOVERY_RANGE: ``'LOCALHOST'`` (default, one machine), ``'SUBNET'``,
        ``'OFF'`` or ``'SYSTEM_DEFAULT'``.

    Returns
    -------
    dict of str to str
        To merge into a child's environment: ``dict(os.environ, **ros_env(...))``.
    """
    if discovery_range not in ('LOCALHOST', 'SUBNET', 'OFF', 'SYSTEM_DEFAULT'):
        raise ValueError(f'ROS_AUTOMATIC_DISCOVERY_RANGE: invalid value {discovery_range!r}')
    path = profile_path(profile)
    env = {
        'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
        'FASTRTPS_DEFAULT_PROFILES_FILE': path,
        # Name read by Fast DDS 3 (ROS 2 Kilted and later); harmless for Fast DDS 2.
        'FASTDDS_DEFAULT_PROFILES_FILE': path,
        'ROS_AUTOMATIC_DISCOVERY_RANGE': discovery_range,
    }
    if domain_id is not None:
        domain_id = int(domain_id)
        if not 0 <= domain_id <= MAX_DOMAIN_ID:
            raise ValueError(f'ROS_DOMAIN_ID: {domain_id} outside 0..{MAX_DOMAIN_ID}')
        env['ROS_DOMAIN_ID'] = str(domain_id)
    return env


def domain_in_use(domain_id, participants=4):
    """
    Return True if a DDS participant on this machine seems to use the given domain.

    Probes the unicast metatraffic ports of the first ``participants`` participant ids of
    the domain (RTPS default port mapping): Fast DDS binds them exclusively, so a port that
    cannot be bound belongs to a live participant.
    """
    for pid in range(participants):
        port = _PB + _DG * int(domain_id) + _D1 + _PG * pid
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            try:
                sock.bind(('0.0.0.0', port))
            except OSError:
                return True
    return False


def free_domain_id(low=100, high=200, rng=None):
    """
    Return a ROS domain id in [low, high] that no local participant uses right now.

    Candidates are tried in random order (so parallel test runs rarely pick the same one) and
    probed with :func:`domain_in_use`. Raises RuntimeError if every id in the range is taken.
    """
    if not 0 <= low <= high <= MAX_DOMAIN_ID:
        raise ValueError(f'domain id range {low}..{high} outside 0..{MAX_DOMAIN_ID}')
    rng = rng or random.Random()
    candidates = list(range(low, high + 1))
    rng.shuffle(candidates)
    for domain_id in candidates:
        if not domain_in_use(domain_id):
            return domain_id
    raise RuntimeError(f'no free ROS domain id in {low}..{high}')


def main(argv=None):
    """
    Print ``export`` lines for a shell: ``eval "$(python -m clothmocap_bringup.dds)"``.

    Picks a free domain id in 100..200 unless ``--domain-id`` is given.
    """
    import argparse
    import shlex

    parser = argparse.ArgumentParser(prog='python -m clothmocap_bringup.dds',
                                     description='Print the DDS environment of clothmocap.')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID (default: a free one in 100..200)')
    parser.add_argument('--profile', choices=sorted(PROFILES), default='shm')
    parser.add_argument('--discovery-range', default='LOCALHOST')
    args = parser.parse_args(argv)
    domain_id = free_domain_id() if args.domain_id is None else args.domain_id
    for key, value in ros_env(domain_id, args.profile, args.discovery_range).items():
        print(f'export {key}={shlex.quote(value)}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
