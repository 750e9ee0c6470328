"""Bag layout validation: topics, types, encodings, sizes, stamps and single-frame defects."""

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from clothmocap_core import sequence as sq
from clothmocap_core.errors import ContractError
from clothmocap_core.rig import Camera, Rig, look_at

TS = get_typestore(Stores.ROS2_JAZZY)
Image = TS.types['sensor_msgs/msg/Image']
CameraInfo = TS.types['sensor_msgs/msg/CameraInfo']
Header = TS.types['std_msgs/msg/Header']
Time = TS.types['builtin_interfaces/msg/Time']
RegionOfInterest = TS.types['sensor_msgs/msg/RegionOfInterest']
W, H = 32, 24


def _rig(n=2):
    cams = []
    for i in range(n):
        R, t = look_at([3 * np.cos(i), 3 * np.sin(i), 1.2], [0, 0, 0.8])
        cams.append(Camera(f'cam{i}', W, H, np.array([[30.0, 0, 16], [0, 30, 12], [0, 0, 1]]),
                           np.zeros(5), R, t))
    return Rig(cams)


def _header(t, frame):
    return Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=frame)


def _image(t, frame, w=W, h=H, encoding='rgb8'):
    ch = 1 if encoding == 'mono8' else 3
    data = np.full(h * w * ch, t % 251, dtype=np.uint8)
    return Image(header=_header(t, frame), height=h, width=w, encoding=encoding, is_bigendian=0,
                 step=w * ch, data=data)


def _info(t, frame):
    return CameraInfo(header=_header(t, frame), height=H, width=W, distortion_model='plumb_bob',
                      d=np.zeros(5), k=np.eye(3).reshape(-1), r=np.eye(3).reshape(-1),
                      p=np.zeros(12), binning_x=0, binning_y=0,
                      roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0,
                                           do_rectify=False))


def write_bag(path, rig, stamps, skip=(), override=None, storage='mcap', info_type=None):
    """Write camera topics; ``override(cam, t) -> Image or None`` replaces single images."""
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {}
        for cam in rig.names:
            if (cam, 'image_raw') not in skip:
                conns[cam, 'image_raw'] = w.add_connection(f'/{cam}/image_raw', Image.__msgtype__,
                                                           typestore=TS)
            if (cam, 'camera_info') not in skip:
                conns[cam, 'camera_info'] = w.add_connection(
                    f'/{cam}/camera_info', info_type or CameraInfo.__msgtype__, typestore=TS)
        for i, t in enumerate(stamps):
            log_time = stamps[0] + i * 40_000_000    # receive order, even when stamps are not
            for cam in rig.names:
                frame = f'{cam}_optical_frame'
                if (cam, 'image_raw') in conns:
                    msg = override(cam, t) if override else None
                    msg = msg if msg is not None else _image(t, frame)
                    w.write(conns[cam, 'image_raw'], log_time,
                            TS.serialize_cdr(msg, Image.__msgtype__))
                if (cam, 'camera_info') in conns and info_type is None:
                    w.write(conns[cam, 'camera_info'], log_time,
                            TS.serialize_cdr(_info(t, frame), CameraInfo.__msgtype__))
    return path


STAMPS = [10**9 + k * 40_000_000 for k in range(6)]


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_good_bag_groups_frames_by_exact_stamp(tmp_path, storage):
    rig = _rig()
    bag = write_bag(tmp_path / 'bag', rig, STAMPS, storage=storage)
    info = sq.inspect_bag(str(bag), rig)
    np.testing.assert_array_equal(info.stamps, STAMPS)
    assert info.present.all() and info.n_defects == 0
    assert info.frame_period_ns == 40_000_000 and info.storage == storage
    frames = list(sq.iter_frames(str(bag), rig))
    assert [t for t, _ in frames] == STAMPS
    assert frames[2][1]['cam1', 'image_raw'].shape == (H, W, 3)


def test_missing_camera_topic(tmp_path):
    rig = _rig()
    bag = write_bag(tmp_path / 'bag', rig, STAMPS, skip={('cam1', 'image_raw')})
    with pytest.raises(ContractError, match=r'^/cam1/image_raw: camera topic missing'):
        sq.inspect_bag(str(bag), rig)


def test_camera_topic_of_wrong_type(tmp_path):
    rig = _rig()
    bag = write_bag(tmp_path / 'bag', rig, STAMPS, info_type='sensor_msgs/msg/Image')
    with pytest.raises(ContractError, match=r'^/cam0/camera_info: has type sensor_msgs/msg/Image'):
        sq.inspect_bag(str(bag), rig)


def test_image_size_not_matching_rig(tmp_path):
    rig = _rig()
    bag = write_bag(tmp_path / 'bag', rig, STAMPS,
                    override=lambda cam, t: _image(t, cam, w=W + 2) if cam == 'cam1' else None)
    with pytest.raises(ContractError, match=r'/cam1/image_raw: image size 34x24 does not match'):
        sq.inspect_bag(str(bag), rig)


def test_unsupported_encoding(tmp_path):
    rig = _rig()
    bag = write_bag(tmp_path / 'bag', rig, STAMPS,
                    override=lambda cam, t: _image(t, cam, encoding='yuv422') if cam == 'cam0'
                    else None)
    with pytest.raises(ContractError, match=r"/cam0/image_raw: encoding: unsupported .*'yuv422'"):
        sq.inspect_bag(str(bag), rig)


def test_single_bad_frames_are_defects_not_errors(tmp_path):
    rig = _rig()
    bad = STAMPS[3]

    def override(cam, t):
        if cam == 'cam1' and t == bad:
            return _image(t, cam, w=W // 2)
        return None
    bag = write_bag(tmp_path / 'bag', rig, STAMPS, override=override)
    info = sq.inspect_bag(str(bag), rig)
    assert info.n_frames == len(STAMPS)
    assert not info.present[3, 1] and info.present[3, 0]
    assert any('does not match rig.yaml' in d for d in info.defects[3])


def test_duplicated_and_out_of_order_stamps_are_defects(tmp_path):
    rig = _rig(1)
    stamps = [STAMPS[0], STAMPS[1], STAMPS[1], STAMPS[3], STAMPS[2], STAMPS[4]]
    bag = write_bag(tmp_path / 'bag', rig, stamps)
    info = sq.inspect_bag(str(bag), rig)
    np.testing.assert_array_equal(info.stamps, STAMPS[:5])
    text = ' '.join(d for v in info.defects.values() for d in v)
    assert 'duplicated stamp' in text and 'out of order' in text


def test_bag_path_missing_or_corrupt(tmp_path):
    rig = _rig()
    with pytest.raises(ContractError, match='bag directory not found'):
        sq.inspect_bag(str(tmp_path / 'nope'), rig)
    bag = write_bag(tmp_path / 'bag', rig, STAMPS)
    mcap = next(bag.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[:200])
    with pytest.raises(ContractError) as e:
        sq.inspect_bag(str(bag), rig)
    assert str(e.value).startswith(str(bag)) and '\n' not in str(e.value)


def test_image_to_array_bgr_and_mono():
    msg = _image(5, 'x', encoding='bgr8')
    msg.data[0::3] = 10
    msg.data[2::3] = 200
    img = sq.image_to_array(msg)
    assert img[0, 0, 0] == 200 and img[0, 0, 2] == 10
    assert sq.image_to_array(_image(5, 'x', encoding='mono8')).shape == (H, W)
