"""In-process test of the segmentation node with a probe node (isolated ROS domain)."""

import os
import random
import time

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data, QoSProfile
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from clothmocap_segmentation import synthetic as syn
from clothmocap_segmentation.node import image_to_array, mask_to_image, PriorBuffer
from clothmocap_segmentation.node import SegmentationNode


def _image_msg(array, encoding, sec, nanosec=0, frame='cam0_optical_frame'):
    msg = mask_to_image(np.zeros((1, 1), np.uint8), Header())
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.header.frame_id = frame
    msg.height, msg.width = array.shape[:2]
    msg.encoding = encoding
    msg.step = array.shape[1] * (array.shape[2] if array.ndim == 3 else 1)
    msg.data = np.ascontiguousarray(array).tobytes()
    return msg


def test_image_conversion_roundtrip_and_padding():
    rgb = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    assert np.array_equal(image_to_array(_image_msg(rgb, 'rgb8', 0)), rgb)
    assert np.array_equal(image_to_array(_image_msg(rgb[..., ::-1], 'bgr8', 0)), rgb)
    padded = _image_msg(np.pad(rgb, ((0, 0), (0, 1), (0, 0))), 'rgb8', 0)
    padded.width = 7
    assert np.array_equal(image_to_array(padded), rgb)
    with pytest.raises(ValueError, match='encoding'):
        image_to_array(_image_msg(rgb, '16UC3', 0))
    short = _image_msg(rgb, 'rgb8', 0)
    short.data = short.data[:-1]
    with pytest.raises(ValueError, match='bytes'):
        image_to_array(short)


def test_prior_buffer_selection():
    buf = PriorBuffer()
    for k in range(5):
        buf.add(k * 100, k)
    assert buf.select(300, 2, 100e-9)[0] == 300           # stamped for this frame
    assert buf.select(450, 2, 100e-9)[0] == 400           # newest earlier one
    assert buf.select(1000, 2, 100e-9) is None           # too old
    assert buf.select(400, 2, None)[0] == 400             # unknown period: exact stamp only
    assert buf.select(450, 2, None) is None


@pytest.fixture
def ros():
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=random.randint(100, 200))
    yield context
    rclpy.try_shutdown(context=context)


def _spin_until(executor, done, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not done():
        executor.spin_once(timeout_sec=0.05)


def test_node_publishes_one_silhouette_per_image_with_its_header(ros):
    frames, masks, priors = syn.sequence(n_frames=3, width=160, height=120, seed=1)
    node = SegmentationNode(context=ros, namespace='cam0', parameter_overrides=[
        Parameter('frame_period', value=0.04), Parameter('scale', value=1.0)])
    probe = rclpy.create_node('probe', context=ros)
    received = []
    probe.create_subscription(Image, '/cam0/silhouette', received.append, QoSProfile(depth=10))
    pub_img = probe.create_publisher(Image, '/cam0/image_raw', qos_profile_sensor_data)
    pub_prior = probe.create_publisher(Image, '/cam0/shape_prior', QoSProfile(depth=10))
    executor = SingleThreadedExecutor(context=ros)
    executor.add_node(node)
    executor.add_node(probe)
    try:
        _spin_until(executor, lambda: pub_img.get_subscription_count() > 0
                    and pub_prior.get_subscription_count() > 0
                    and probe.count_publishers('/cam0/silhouette') > 0)
        # Prior first (so it is there when the image arrives), then the image.
        pub_prior.publish(_image_msg(priors[0], 'mono8', 5, 0))
        _spin_until(executor, lambda: len(node._priors._priors) > 0, 5.0)
        pub_img.publish(_image_msg(frames[0], 'rgb8', 5, 0))
        _spin_until(executor, lambda: len(received) >= 1)
        # A bad image (unsupported encoding) gives no silhouette but one logged error.
        pub_img.publish(_image_msg(frames[1][..., 0].astype('>u2'), 'mono16', 5, 40_000_000))
        _spin_until(executor, lambda: node.rejected >= 1)
        pub_img.publish(_image_msg(frames[2], 'bgr8', 5, 80_000_000))
        _spin_until(executor, lambda: len(received) >= 2)
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
        probe.destroy_node()
    assert len(received) == 2
    assert node.rejected == 1 and 'mono16' in node.last_error
    first, second = received
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (5, 0)
    assert first.header.frame_id == 'cam0_optical_frame'
    assert (second.header.stamp.sec, second.header.stamp.nanosec) == (5, 80_000_000)
    assert first.encoding == 'mono8' and (first.height, first.width) == (120, 160)
    sil = np.frombuffer(bytes(first.data), np.uint8).reshape(120, 160)
    assert set(np.unique(sil)) <= {0, 255}
    assert syn.iou(sil, masks[0]) > 0.8     # with the prior on the first frame


def test_invalid_parameter_is_rejected(ros):
    node = SegmentationNode(context=ros, namespace='cam1')
    try:
        result = node.set_parameters([Parameter('nu', value=-3.0)])[0]
        assert not result.successful
        result = node.set_parameters([Parameter('nu', value=0.3)])[0]
        assert result.successful and node._params.nu == 0.3
    finally:
        node.destroy_node()
