"""
The run report: metrics against the ground truth from known errors, plots, overlays, summary.

The input sequence (box body, noise images, ground truth) and an output bag with errors
chosen here are generated into tmp_path; the report must measure exactly those errors.
"""

import json
import math
import os

import numpy as np
import pytest

from clothmocap_bringup import bagio, report, testing
from clothmocap_core.kinematics import JOINT_NAMES

CAMERAS = ('cam0', 'cam1')
FRAMES = 6
KNEE_OFFSET_DEG = 2.0
ROOT_OFFSET_M = 0.01


def _cloth_msg(store, stamp):
    T = store.types
    header = testing._header(store, stamp, 'world')
    pts = [T['geometry_msgs/msg/Point'](x=x, y=y, z=z)
           for x, y, z in ((0.2, -0.2, 0.6), (0.2, 0.2, 0.6), (0.2, 0.0, 0.9))]
    return T['clothmocap_msgs/msg/ClothMesh'](
        header=header, garment_type=1, vertices=pts,
        triangles=[T['shape_msgs/msg/MeshTriangle'](vertex_indices=np.array([0, 1, 2],
                                                                            dtype=np.uint32))],
        vertex_state=np.array([1, 1, 0], dtype=np.uint8),
        wind=T['clothmocap_msgs/msg/Wind'](
            direction=T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0), force=0.0))


@pytest.fixture(scope='module')
def run_dirs(tmp_path_factory):
    from clothmocap_core.raster import silhouette
    from clothmocap_core.sequence import load_sequence
    base = tmp_path_factory.mktemp('report')
    seq = str(base / 'seq')
    stamps = testing.write_sequence(seq, frames=FRAMES, cameras=CAMERAS, width=96, height=72,
                                    ground_truth=True)
    sequence = load_sequence(seq)
    out = str(base / 'out')
    os.makedirs(out)
    store = bagio.typestore()
    w = bagio.BagWriter(os.path.join(out, 'bag'))
    for topic, msgtype in bagio.output_topics(CAMERAS).items():
        w.add_topic(topic, msgtype)
    knee = JOINT_NAMES.index('left_knee_flexion')
    for k, t in enumerate(stamps):
        th = testing.ground_truth_angles(k)
        th[knee] += math.radians(KNEE_OFFSET_DEG)
        M = testing.ground_truth_root(k)
        M[1, 3] += ROOT_OFFSET_M
        w.write('/joint_states', t, store.serialize_cdr(testing.joint_state_msg(t, th),
                                                        'sensor_msgs/msg/JointState'))
        w.write('/root_pose', t, store.serialize_cdr(testing.pose_msg(t, M),
                                                     'geometry_msgs/msg/PoseStamped'))
        w.write('/cloth_mesh', t, store.serialize_cdr(_cloth_msg(store, t),
                                                      'clothmocap_msgs/msg/ClothMesh'))
        V = sequence.subject.pose(testing.ground_truth_root(k), testing.ground_truth_angles(k))
        for cam in sequence.rig.cameras:
            mask = silhouette(cam, V, sequence.subject.faces)
            if cam.name == 'cam1' and k == 0:
                mask[:] = 0  # one missed silhouette: IoU 0
            w.write(f'/{cam.name}/silhouette', t, store.serialize_cdr(
                testing.image_msg(t, cam.frame_id, mask, 'mono8'), bagio.IMAGE_TYPE))
    w.close()
    return seq, out, sequence, stamps


def test_metrics_measure_the_known_errors(run_dirs):
    seq, out, sequence, stamps = run_dirs
    result = report.write_report(seq, out, sequence, run_summary={'mode': 'lockstep'})
    with open(result['metrics']) as f:
        m = json.load(f)
    assert m['frames_evaluated'] == FRAMES and m['frames_without_estimate'] == 0
    knee = m['joints_deg']['left_knee_flexion']
    assert knee['rms'] == pytest.approx(KNEE_OFFSET_DEG, abs=1e-9)
    assert knee['max_abs'] == pytest.approx(KNEE_OFFSET_DEG, abs=1e-9)
    for name in ('right_knee_flexion', 'left_hip_flexion', 'right_hip_abduction'):
        assert m['joints_deg'][name]['rms'] == pytest.approx(0.0, abs=1e-9)
    # 8 hip/knee joints, one of them off by 2 deg everywhere: RMS = 2 / sqrt(8)
    assert m['hip_knee_deg']['rms'] == pytest.approx(KNEE_OFFSET_DEG / math.sqrt(8))
    assert m['root_position_m']['rms'] == pytest.approx(ROOT_OFFSET_M, abs=1e-9)
    assert m['root_orientation_deg']['max_abs'] == pytest.approx(0.0, abs=1e-5)
    assert m['silhouette_iou']['cam0']['mean'] == pytest.approx(1.0)
    assert m['silhouette_iou']['cam1']['mean'] == pytest.approx((FRAMES - 1) / FRAMES)
    assert m['silhouette_iou']['cam1']['min'] == pytest.approx(0.0)
    assert 'hip/knee RMS 0.7 deg' in result['accuracy_line']


def test_plots_overlays_and_summary(run_dirs):
    import cv2
    seq, out, sequence, stamps = run_dirs
    result = report.write_report(seq, out, sequence)
    rdir = result['dir']
    for name in ('angles.png', 'errors.png', 'summary.md', 'index.html', 'metrics.json'):
        assert os.path.getsize(os.path.join(rdir, name)) > 0, name
    assert len(result['overlays']) == 4
    sheet = cv2.imread(result['overlays'][0])[:, :, ::-1]
    assert sheet.shape == (72, 2 * 96, 3)  # two cameras side by side
    # The body overlay tints the projected box blue where the mask says it is.
    from clothmocap_core.raster import silhouette
    V = sequence.subject.pose(testing.ground_truth_root(0), testing.ground_truth_angles(0))
    cam = sequence.rig.cameras[0]
    mask = silhouette(cam, V, sequence.subject.faces) > 0
    cloth = _cloth_msg(bagio.typestore(), stamps[0])
    CV = np.array([[p.x, p.y, p.z] for p in cloth.vertices])
    cmask = silhouette(cam, CV, np.array([[0, 1, 2]])) > 0
    kernel = np.ones((3, 3), np.uint8)
    body_only = cv2.erode((mask & ~cmask).astype(np.uint8), kernel) > 0
    cloth_in = cv2.erode(cmask.astype(np.uint8), kernel) > 0
    body_only[:30] = cloth_in[:30] = False  # skip the label text
    tile = sheet[:, :96].astype(int)
    assert body_only.sum() > 20 and cloth_in.sum() > 10
    assert (tile[body_only][:, 2] > tile[body_only][:, 0]).mean() > 0.9  # blue body
    assert (tile[cloth_in][:, 0] > tile[cloth_in][:, 2]).mean() > 0.9  # orange cloth
    text = open(os.path.join(rdir, 'summary.md')).read()
    for name in ('angles.png', 'overlay_0.png', 'metrics.json'):
        assert f']({name})' in text
    assert '| left_knee_flexion | 2.00 |' in text
    assert '<img src="overlay_3.png"' in open(os.path.join(rdir, 'index.html')).read()


def test_report_without_ground_truth(tmp_path, run_dirs):
    import shutil
    seq, out, sequence, stamps = run_dirs
    bare = str(tmp_path / 'seq')
    testing.write_sequence(bare, frames=FRAMES, cameras=CAMERAS, width=96, height=72)
    out2 = str(tmp_path / 'out')
    shutil.copytree(os.path.join(out, 'bag'), os.path.join(out2, 'bag'))
    result = report.write_report(bare, out2)
    assert 'metrics' not in result and not os.path.exists(os.path.join(out2, 'report',
                                                                       'metrics.json'))
    assert len(result['overlays']) == 4
    assert 'No ground truth' in open(result['summary']).read()


def test_root_position_error_is_measured_at_the_given_point():
    from clothmocap_bringup.report import joint_errors
    c, s_ = np.cos(0.1), np.sin(0.1)
    G = np.eye(4)
    M = np.eye(4)
    M[:3, :3] = [[c, -s_, 0], [s_, c, 0], [0, 0, 1]]     # 0.1 rad about z, no translation
    est = {'stamps': np.array([5]), 'theta': np.zeros((1, 2)), 'M_root': {5: M}}
    gt = {'stamps': np.array([5]), 'theta': np.zeros((1, 2)), 'M_root': G[None]}
    pelvis = np.array([0.3, 0.0, 0.9])
    assert joint_errors(est, gt)['root_pos_err'][0] == pytest.approx(0.0)
    assert joint_errors(est, gt, point=pelvis)['root_pos_err'][0] == pytest.approx(
        2 * 0.3 * np.sin(0.05))
