"""TEST-ONLY stand-in for the segmentation node (not the real level set).

In its namespace: subscribes image_raw, publishes silhouette (mono8, same size and header,
255 where the red channel is above 128). ``--drop-stamp-index K`` publishes nothing for the
K-th image (to test the tracker's camera timeout and the defect accounting).
"""

import argparse
import sys

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import Image


def main():
    p = argparse.ArgumentParser()
    p.add_argument('--drop-index', type=int, default=-1)
    args = p.parse_args(remove_ros_args(sys.argv)[1:])
    rclpy.init()
    node = rclpy.create_node('segmentation')
    # The real node's QoS (transient local): the recorder may match this publisher only
    # after the first frames, and must still receive them.
    pub = node.create_publisher(Image, 'silhouette',
                                QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                           durability=DurabilityPolicy.TRANSIENT_LOCAL))
    count = [0]

    def on_image(msg):
        k = count[0]
        count[0] += 1
        if k == args.drop_index:
            return
        img = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width, -1)
        mask = np.where(img[:, :, 0] > 128, 255, 0).astype(np.uint8)
        out = Image(header=msg.header, height=msg.height, width=msg.width, encoding='mono8',
                    step=msg.width)
        out.data = mask.tobytes()
        pub.publish(out)

    node.create_subscription(Image, 'image_raw', on_image, qos_profile_sensor_data)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
