"""
Launch the clothmocap node graph on a sequence: a thin mirror of ``clothmocap run``.

UNTESTED HERE: launch / launch_ros are not installable from pip, so this file has never been
run in this project's CI. It starts the same processes with the same arguments as
``clothmocap run`` (clothmocap_bringup/run.py), but without run's pre-flight validation,
progress bar, summary, node restarts and report. Prefer ``clothmocap run``.

    ros2 launch clothmocap_bringup clothmocap.launch.py seq:=/path/to/seq out:=/path/to/out

The Fast DDS profile must be set in the environment beforehand (see the README):
    export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix clothmocap_bringup)/share/\
clothmocap_bringup/config/fastdds.xml
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from clothmocap_bringup import run
from clothmocap_core.rig import load_rig


def _graph(context):
    seq = os.path.abspath(LaunchConfiguration('seq').perform(context))
    out = os.path.abspath(LaunchConfiguration('out').perform(context))
    realtime = LaunchConfiguration('realtime').perform(context).lower() in ('1', 'true')
    camera_timeout = float(LaunchConfiguration('camera_timeout').perform(context))
    frame_timeout = float(LaunchConfiguration('frame_timeout').perform(context))
    cameras = load_rig(os.path.join(seq, 'rig.yaml')).names
    actions = []
    for cam in cameras:
        actions.append(Node(package='clothmocap_segmentation', executable='segmentation_node',
                            name='segmentation', namespace=cam, output='log'))
    actions.append(Node(package='clothmocap_tracker', executable='tracker_node',
                        name='tracker', output='log',
                        parameters=[{'rig_file': os.path.join(seq, 'rig.yaml'),
                                     'subject_file': os.path.join(seq, 'subject.yaml'),
                                     'camera_timeout': camera_timeout}]))
    # The same recorder and player command lines as `clothmocap run` (minus the python -m).
    rec = run.recorder_command(os.path.join(out, 'bag'), cameras, 0)[3:]
    actions.append(Node(package='clothmocap_bringup', executable='recorder', name='recorder',
                        arguments=[a for a in rec if a != '--events'], output='screen'))
    play = run.player_command(seq, cameras, realtime, max(frame_timeout, camera_timeout + 2),
                              90.0)[3:]
    actions.append(Node(package='clothmocap_bringup', executable='player', name='player',
                        arguments=[a for a in play if a != '--events'], output='screen'))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('seq', description='sequence directory (bag/, rig.yaml, '
                              'subject.yaml)'),
        DeclareLaunchArgument('out', description='output directory (the bag goes to out/bag)'),
        DeclareLaunchArgument('realtime', default_value='false'),
        DeclareLaunchArgument('camera_timeout', default_value='1.0'),
        DeclareLaunchArgument('frame_timeout', default_value='15.0'),
        OpaqueFunction(function=_graph),
    ])
