"""Sequence generation: bag read-back, stamps, ground truth, masks, faults, determinism."""

import os

import numpy as np
import pytest
import yaml

from clothmocap_core import kinematics as kin
from clothmocap_core.rig import load_rig
from clothmocap_core.subject import load_subject
from clothmocap_studio.readback import image_to_rgb, open_reader, stamp_ns
from clothmocap_studio.sequence import Manifest, generate


def read_all(seq):
    out = {}
    with open_reader(seq) as r:
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((t, c.msgtype, r.deserialize(raw, c.msgtype)))
    return out


@pytest.fixture(scope='module')
def small(small_seq):
    return small_seq[0], read_all(small_seq[0])


def test_directory_layout(small):
    seq, _ = small
    for f in ('bag/metadata.yaml', 'rig.yaml', 'subject.yaml', 'subject.ply', 'faults.yaml'):
        assert os.path.isfile(os.path.join(seq, f)), f
    assert len(load_rig(os.path.join(seq, 'rig.yaml')).cameras) == 4
    assert load_subject(os.path.join(seq, 'subject.yaml')).garment.type == 'skirt'


def test_topics_types_counts(small):
    seq, msgs = small
    cams = [f'cam{i}' for i in range(4)]
    want = {'/ground_truth/joint_states': 'sensor_msgs/msg/JointState',
            '/ground_truth/root_pose': 'geometry_msgs/msg/PoseStamped'}
    for c in cams:
        want[f'/{c}/image_raw'] = 'sensor_msgs/msg/Image'
        want[f'/{c}/camera_info'] = 'sensor_msgs/msg/CameraInfo'
        want[f'/{c}/ground_truth/mask'] = 'sensor_msgs/msg/Image'
    assert set(msgs) == set(want)
    for topic, typ in want.items():
        assert {m[1] for m in msgs[topic]} == {typ}
    assert len(msgs['/cam0/image_raw']) == 13      # one dropped
    assert len(msgs['/cam3/image_raw']) == 15      # one duplicated
    assert len(msgs['/cam1/image_raw']) == 14
    assert len(msgs['/ground_truth/joint_states']) == 14


def test_stamps_identical_across_cameras_and_log_time(small):
    _, msgs = small
    ref = [t for t, _, _ in msgs['/ground_truth/joint_states']]
    assert np.all(np.diff(ref) > 0) and len(set(np.diff(ref))) == 1
    assert np.diff(ref)[0] == 40_000_000
    for topic, rows in msgs.items():
        for t, _, m in rows:
            assert stamp_ns(m.header) == t
        stamps = sorted({t for t, _, _ in rows})
        if topic in ('/cam0/image_raw', '/cam0/camera_info'):
            assert stamps == [s for i, s in enumerate(ref) if i != 12]
        else:
            assert stamps == ref


def test_camera_info_matches_rig(small):
    seq, msgs = small
    rig = load_rig(os.path.join(seq, 'rig.yaml'))
    for cam in rig.cameras:
        for _, _, m in msgs[f'/{cam.name}/camera_info']:
            assert m.header.frame_id == f'{cam.name}_optical_frame'
            assert m.distortion_model == 'plumb_bob'
            np.testing.assert_allclose(m.k, cam.K.ravel())
            np.testing.assert_allclose(m.d, cam.D)
            np.testing.assert_allclose(m.r, np.eye(3).ravel())
            np.testing.assert_allclose(np.reshape(m.p, (3, 4))[:, :3], cam.K)
            assert (m.width, m.height) == (cam.width, cam.height)
        for _, _, m in msgs[f'/{cam.name}/image_raw']:
            assert m.encoding == 'rgb8' and (m.width, m.height) == (cam.width, cam.height)
            assert m.header.frame_id == f'{cam.name}_optical_frame'


def test_ground_truth_joint_states_and_root_pose(small):
    _, msgs = small
    for _, _, m in msgs['/ground_truth/joint_states']:
        assert list(m.name) == list(kin.JOINT_NAMES)
        assert len(m.position) == 10 and np.all(np.isfinite(m.position))
    for _, _, m in msgs['/ground_truth/root_pose']:
        assert m.header.frame_id == 'world'
        q = m.pose.orientation
        assert abs(np.linalg.norm([q.x, q.y, q.z, q.w]) - 1) < 1e-9


def _ground_truth(seq, msgs):
    subj = load_subject(os.path.join(seq, 'subject.yaml'))
    poses = {}
    for (t, _, js), (_, _, rp) in zip(msgs['/ground_truth/joint_states'],
                                      msgs['/ground_truth/root_pose']):
        p, q = rp.pose.position, rp.pose.orientation
        M = kin.pose_from_rt(kin.matrix_from_quaternion([q.x, q.y, q.z, q.w]), [p.x, p.y, p.z])
        poses[t] = subj.joint_positions(M, np.asarray(js.position))
    return poses


def test_joint_centres_project_inside_masks(small, clean_seq):
    for seq, msgs in (small, (clean_seq, read_all(clean_seq))):
        rig = load_rig(os.path.join(seq, 'rig.yaml'))
        gt = _ground_truth(seq, msgs)
        n = 0
        for cam in rig.cameras:
            for t, _, m in msgs[f'/{cam.name}/ground_truth/mask']:
                mask = image_to_rgb(m)
                assert m.encoding == 'mono8' and set(np.unique(mask)) <= {0, 255}
                P = np.array(list(gt[t].values()))
                uv, depth = cam.project(P)
                assert np.all(depth > 0)
                ij = np.round(uv).astype(int)
                assert np.all((ij[:, 0] >= 0) & (ij[:, 0] < cam.width))
                assert np.all((ij[:, 1] >= 0) & (ij[:, 1] < cam.height))
                assert np.all(mask[ij[:, 1], ij[:, 0]] == 255), (seq, cam.name, t)
                n += len(P)
        assert n > 0


def test_images_show_the_person_and_faults_are_listed(small):
    seq, msgs = small
    with open(os.path.join(seq, 'faults.yaml')) as f:
        faults = yaml.safe_load(f)['faults']
    kinds = {(x['camera'], x['frame']): x['kind'] for x in faults}
    assert kinds == {('cam1', 11): 'dark', ('cam1', 12): 'dark', ('cam0', 12): 'drop',
                     ('cam3', 13): 'duplicate'}
    ref = [t for t, _, _ in msgs['/ground_truth/joint_states']]
    masks = {t: image_to_rgb(m) for t, _, m in msgs['/cam1/ground_truth/mask']}
    for t, _, m in msgs['/cam1/image_raw']:
        img = image_to_rgb(m).astype(float)
        frame = ref.index(t)
        if frame in (11, 12):
            assert img.mean() < 10
        else:
            inside, outside = img[masks[t] > 0], img[masks[t] == 0]
            assert img.std() > 15 and len(inside) > 100
            # the person differs from the background around it
            assert np.abs(inside.mean(axis=0) - outside.mean(axis=0)).max() > 8


def test_sqlite3_bag_reads_back(clean_seq):
    msgs = read_all(clean_seq)
    assert os.path.isfile(os.path.join(clean_seq, 'bag', 'metadata.yaml'))
    assert len(msgs['/cam2/image_raw']) == 12
    img = image_to_rgb(msgs['/cam2/image_raw'][0][2])
    assert img.shape == (480, 640, 3)


def test_deterministic_from_seed(tmp_path):
    doc = {'motion': {'type': 'knee_bending', 'standing_frames': 10}, 'garment': 'shorts',
           'frames': 12, 'seed': 3, 'masks': False,
           'rig': {'cameras': 2, 'width': 160, 'height_px': 120, 'focal': 140}}
    a, b = str(tmp_path / 'a'), str(tmp_path / 'b')
    generate(Manifest(doc, 'a.yaml'), a)
    generate(Manifest(doc, 'b.yaml'), b)
    ma, mb = read_all(a), read_all(b)
    for topic in ma:
        for (ta, _, x), (tb, _, y) in zip(ma[topic], mb[topic]):
            assert ta == tb
            if topic.endswith('image_raw'):
                assert bytes(x.data) == bytes(y.data)
    doc['seed'] = 4
    c = str(tmp_path / 'c')
    generate(Manifest(doc, 'c.yaml'), c)
    x = read_all(c)['/cam0/image_raw'][0][2]
    assert bytes(x.data) != bytes(ma['/cam0/image_raw'][0][2].data)
