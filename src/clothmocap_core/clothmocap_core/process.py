"""How a process of the graph ends (pure: os and sys only, for the nodes and the bringup tools)."""

import os
import sys


def exit_without_teardown(status=0):
    """Flush stdout and stderr and end the process with ``status`` at once.

    For the ``__main__`` of a process of the graph (``python -m``, as ``clothmocap run`` starts
    them), after ROS is shut down and its outputs are closed: the interpreter's own teardown
    (numba, OpenCV, the DDS libraries) took about 0.2 s per process on the idle machine (a
    segmentation node exited 0.34 s after SIGINT, the tracker 0.51 s, now 0.02 s), and the
    whole graph stops at once on two cores.

    Parameters
    ----------
    status : int or None
        Exit status (None: 0).
    """
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(int(status or 0))
