"""Per-camera segmentation node: ``image_raw`` + ``shape_prior`` -> ``silhouette``.

Run one node per camera in the namespace ``camK``. For every image it publishes exactly one
``silhouette`` (sensor_msgs/Image mono8 at the image size, 255 = person incl. garment, the
image's header). It never waits for a shape prior: it uses the newest ``shape_prior`` stamped
for this frame or at most ``prior_max_age_frames`` frames earlier, else none. A malformed image
(unsupported encoding, wrong size, truncated data) is logged in one line and skipped: no
silhouette for that frame, the tracker treats the camera as missing.

The algorithm lives in :mod:`clothmocap_segmentation.levelset`; this module only converts
messages, declares parameters and calls the core.
"""

import dataclasses

import cv2
import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import Image

from clothmocap_core.process import exit_without_teardown
from clothmocap_segmentation.levelset import LevelSetParams, Segmenter

#: Channels of the supported image encodings.
ENCODINGS = {'rgb8': 3, 'bgr8': 3, 'mono8': 1}

#: Level-set parameters exposed as ROS parameters: name -> description.
LEVELSET_PARAMETERS = {
    'scale': 'working resolution relative to the image',
    'iterations': 'evolution steps per warm-started frame',
    'first_iterations': 'evolution steps after a cold start',
    'nu': 'boundary smoothness weight nu',
    'prior_lambda': 'shape prior weight lambda',
    'bins': 'colour histogram bins per channel',
    'hist_sigma': 'histogram smoothing sigma in bins',
    'band': 'narrow band half width (working pixels)',
    'background_weight': 'weight of the per-pixel background model in p2',
    'unknown_llr_scale': 'factor on the data term where the background model is '
                         'unknown (colour histograms only); 1 = off',
    'background_rate': 'learning rate of the background model',
    'background_online': 'learn the background model online from background pixels',
    'shadow_min': 'darkest shadow (factor of the background colour) taken as background '
                  'outside the shape prior (1: none)',
    'update_niceness': 'niceness of the thread that learns from a frame after its silhouette is '
                       'out (the other cameras\' segmentations go first; 0 = same priority)',
}

_LEVELSET_RESTART = {'scale'}


def image_to_array(msg):
    """Convert a sensor_msgs/Image to an RGB or mono uint8 array.

    Parameters
    ----------
    msg : sensor_msgs.msg.Image
        Encoding rgb8, bgr8 or mono8; rows may be padded (``step``).

    Returns
    -------
    image : (height, width, 3) uint8 RGB or (height, width) uint8

    Raises
    ------
    ValueError
        Naming the field at fault (encoding, step, data length).
    """
    channels = ENCODINGS.get(msg.encoding)
    if channels is None:
        raise ValueError(f'encoding {msg.encoding!r} unsupported (need one of '
                         f'{", ".join(ENCODINGS)})')
    h, w = int(msg.height), int(msg.width)
    if h == 0 or w == 0:
        raise ValueError(f'empty image {w}x{h}')
    row = w * channels
    step = int(msg.step) if msg.step else row
    if step < row:
        raise ValueError(f'step {step} < width * channels {row}')
    data = np.frombuffer(bytes(msg.data), np.uint8)
    if data.size < step * (h - 1) + row:
        raise ValueError(f'data holds {data.size} bytes, need {step * h} for {w}x{h} '
                         f'{msg.encoding} (step {step})')
    rows = np.lib.stride_tricks.as_strided(data, (h, row), (step, 1))
    if channels == 1:
        return np.ascontiguousarray(rows)
    img = rows.reshape(h, w, 3)
    if msg.encoding == 'bgr8':
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(img)


def mask_to_image(mask, header):
    """Return a mono8 sensor_msgs/Image of a (h, w) uint8 mask with the given header."""
    out = Image()
    out.header = header
    out.height, out.width = mask.shape
    out.encoding = 'mono8'
    out.is_bigendian = 0
    out.step = mask.shape[1]
    out.data = np.ascontiguousarray(mask, np.uint8).tobytes()
    return out


def stamp_ns(stamp):
    """Return a builtin_interfaces/Time as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class PriorBuffer:
    """Shape priors keyed by stamp; selects the one to use for an image (pure, no rclpy).

    Parameters
    ----------
    capacity : int
        Priors kept (oldest dropped).
    """

    def __init__(self, capacity=32):
        self.capacity = int(capacity)
        self._priors = {}

    def add(self, stamp, mask):
        """Store a prior (mask (h, w) uint8) at ``stamp`` (int ns)."""
        self._priors[stamp] = mask
        while len(self._priors) > self.capacity:
            del self._priors[min(self._priors)]

    def select(self, stamp, max_age_frames, period):
        """Return the newest prior stamped at ``stamp`` or up to ``max_age_frames`` earlier.

        Parameters
        ----------
        stamp : int
            Image stamp in ns.
        max_age_frames : int
        period : float or None
            Frame period in seconds; ``None`` (unknown) accepts only an exact stamp.

        Returns
        -------
        (stamp, mask) or None
        """
        if period is None or max_age_frames == 0:
            oldest = stamp
        else:
            # Half a period of tolerance for jittery stamps.
            oldest = stamp - int((max_age_frames + 0.5) * period * 1e9)
        best = None
        for t in self._priors:
            if oldest <= t <= stamp and (best is None or t > best):
                best = t
        if best is None:
            return None
        for t in [t for t in self._priors if t < best]:
            del self._priors[t]   # older priors can no longer be the newest for later frames
        return best, self._priors[best]


class SegmentationNode(Node):
    """Segment the person in one camera's images (level set with the tracker's shape prior)."""

    def __init__(self, **kwargs):
        super().__init__('segmentation', **kwargs)
        defaults = LevelSetParams()
        self.declare_parameter(
            'prior_max_age_frames', 2,
            ParameterDescriptor(
                description='use a shape prior stamped at most this many frames before the '
                            'image, else none',
                integer_range=[IntegerRange(from_value=0, to_value=100, step=1)]))
        self.declare_parameter(
            'frame_period', 0.0,
            ParameterDescriptor(
                description='frame period in seconds; 0 = infer from image stamps',
                floating_point_range=[FloatingPointRange(from_value=0.0, to_value=10.0)]))
        self.declare_parameter(
            'background_plate', '',
            ParameterDescriptor(description='image file of the empty scene for this camera '
                                            '(learnt as the background model); empty = none',
                                read_only=True))
        for name, description in LEVELSET_PARAMETERS.items():
            value = getattr(defaults, name)
            lo, hi = LevelSetParams._RANGES.get(name, (None, None))
            desc = ParameterDescriptor(description=f'{description} (levelset.LevelSetParams)')
            if isinstance(value, bool):
                pass
            elif isinstance(value, int):
                desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi),
                                                   step=1)]
            else:
                desc.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                                to_value=float(hi))]
            self.declare_parameter(name, value, desc)
        self._params = self._levelset_params({})
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._segmenter = None
        self._plate = self.get_parameter('background_plate').value
        self._priors = PriorBuffer()
        self._last_stamp = None
        self._period = None
        #: Number of images rejected and the last rejection reason (for tests/diagnostics).
        self.rejected = 0
        self.last_error = ''
        self.published = 0

        # Transient local: a recorder whose subscription this publisher matched only after
        # the first silhouettes (discovery is not atomic) still receives them.
        self._pub = self.create_publisher(
            Image, 'silhouette', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL),
            qos_overriding_options=QoSOverridingOptions.with_default_policies())
        self.create_subscription(
            Image, 'shape_prior', self._on_prior, qos_profile_sensor_data,
            qos_overriding_options=QoSOverridingOptions.with_default_policies())
        self.create_subscription(
            Image, 'image_raw', self._on_image, qos_profile_sensor_data,
            qos_overriding_options=QoSOverridingOptions.with_default_policies())
        ns = self.get_namespace().rstrip('/')
        self.get_logger().info(
            f'segmenting {ns}/image_raw -> {ns}/silhouette (shape prior from {ns}/shape_prior, '
            f'at most {self.get_parameter("prior_max_age_frames").value} frames old)')

    # -- parameters ------------------------------------------------------------------------

    def _levelset_params(self, overrides):
        values = {}
        for name in LEVELSET_PARAMETERS:
            values[name] = overrides.get(name, self.get_parameter(name).value)
        return dataclasses.replace(LevelSetParams(), **values)

    def _on_set_parameters(self, parameters):
        overrides = {p.name: p.value for p in parameters if p.name in LEVELSET_PARAMETERS}
        if not overrides:
            return SetParametersResult(successful=True)
        try:
            params = self._levelset_params(overrides)
        except (ValueError, TypeError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        self._params = params
        if self._segmenter is not None:
            if _LEVELSET_RESTART & overrides.keys():
                self._segmenter = None   # new working resolution: rebuild (and relearn)
            else:
                self._segmenter.params = params
        return SetParametersResult(successful=True)

    # -- callbacks -------------------------------------------------------------------------

    def _reject(self, what, reason):
        self.rejected += 1
        self.last_error = f'{what}: {reason}'
        self.get_logger().error(self.last_error)

    def _on_prior(self, msg):
        try:
            mask = image_to_array(msg)
            if mask.ndim != 2:
                raise ValueError(f'encoding {msg.encoding!r}: a prior must be mono8')
        except ValueError as err:
            self._reject('shape_prior', f'{err}; prior ignored')
            return
        self._priors.add(stamp_ns(msg.header.stamp), mask)

    def _make_segmenter(self, width, height):
        seg = Segmenter(width, height, self._params)
        if self._plate:
            plate = cv2.imread(self._plate, cv2.IMREAD_COLOR)
            if plate is None:
                self.get_logger().error(f'background_plate {self._plate!r}: cannot read it; '
                                        'learning the background online')
            elif plate.shape[:2] != (height, width):
                self.get_logger().error(
                    f'background_plate {self._plate!r}: size {plate.shape[1]}x'
                    f'{plate.shape[0]} differs from the images ({width}x{height}); ignored')
            else:
                seg.learn_background([cv2.cvtColor(plate, cv2.COLOR_BGR2RGB)])
        return seg

    def _update_period(self, stamp):
        configured = self.get_parameter('frame_period').value
        if configured > 0:
            self._period = configured
        elif self._last_stamp is not None and stamp > self._last_stamp:
            dt = (stamp - self._last_stamp) * 1e-9
            self._period = dt if self._period is None else min(self._period * 0.9 + dt * 0.1,
                                                               dt * 1.5)
        self._last_stamp = stamp

    def _on_image(self, msg):
        stamp = stamp_ns(msg.header.stamp)
        try:
            image = image_to_array(msg)
            if self._segmenter is None:
                self._segmenter = self._make_segmenter(image.shape[1], image.shape[0])
            seg = self._segmenter
            if image.shape[:2] != (seg.height, seg.width):
                raise ValueError(f'size {image.shape[1]}x{image.shape[0]} differs from this '
                                 f"camera's {seg.width}x{seg.height}")
            self._update_period(stamp)
            chosen = self._priors.select(
                stamp, self.get_parameter('prior_max_age_frames').value, self._period)
            prior = None
            if chosen is not None:
                prior = chosen[1]
                if prior.shape != image.shape[:2]:
                    self.get_logger().warning(
                        f'shape_prior: size {prior.shape[1]}x{prior.shape[0]} differs from '
                        f'the image; prior ignored')
                    prior = None
            mask = seg.segment(image, prior)
        except ValueError as err:
            self._reject(f'image_raw (stamp {msg.header.stamp.sec}.'
                         f'{msg.header.stamp.nanosec:09d})', f'{err}; frame skipped')
            return
        self._pub.publish(mask_to_image(mask, msg.header))
        self.published += 1


def main(args=None):
    """Run the segmentation node until shutdown."""
    rclpy.init(args=args)
    node = None
    try:
        node = SegmentationNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
    exit_without_teardown()   # (``clothmocap run`` starts it so)
