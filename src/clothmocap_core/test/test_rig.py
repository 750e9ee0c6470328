"""Cameras: projection against OpenCV, Pluecker back-projection, rig.yaml validation."""

import cv2
import numpy as np
import pytest
import yaml

from clothmocap_core.errors import ContractError
from clothmocap_core.rig import Camera, Rig, load_rig, look_at, save_rig


def _camera(D=(-0.12, 0.05, 0.001, -0.0015, -0.01)):
    R, t = look_at([3.0, 1.0, 1.4], [0.0, 0.0, 0.8])
    K = np.array([[560.0, 0, 322.5], [0, 558.0, 241.0], [0, 0, 1]])
    return Camera('cam0', 640, 480, K, np.array(D), R, t)


def test_look_at_is_optical_and_looks_at_target():
    cam = _camera(D=(0, 0, 0, 0, 0))
    uv, depth = cam.project(np.array([[0.0, 0.0, 0.8], [0.0, 0.0, 1.8]]))
    np.testing.assert_allclose(uv[0], cam.K[:2, 2], atol=1e-9)
    assert depth[0] > 0
    assert uv[1, 1] < uv[0, 1]      # higher in the world = up in the image (y down)


def test_projection_matches_opencv():
    cam = _camera()
    X = np.random.default_rng(0).uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 1.6], size=(200, 3))
    uv, _ = cam.project(X)
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(X, rvec, cam.t, cam.K, cam.D)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-6)


def test_pluecker_lines_contain_the_projected_points():
    cam = _camera()
    X = np.random.default_rng(1).uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 1.6], size=(100, 3))
    uv, _ = cam.project(X)
    n, m = cam.pluecker_lines(uv)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    np.testing.assert_allclose(np.cross(X, n) - m, 0.0, atol=1e-7)


def test_undistort_inverts_opencv_and_its_compiled_loop_gives_the_numpy_bits(monkeypatch):
    from clothmocap_core import rig as rigmod
    rng = np.random.default_rng(2)
    xd, yd = rng.uniform(-0.6, 0.6, 500), rng.uniform(-0.45, 0.45, 500)
    D = np.array([-0.12, 0.03, 0.001, -0.0005, 0.002])
    x, y = rigmod.undistort(xd, yd, D)
    # As OpenCV's undistortPoints (the same fixed-point iteration, its own iteration count).
    ref = cv2.undistortPoints(np.stack([xd, yd], 1)[:, None], np.eye(3), D).reshape(-1, 2)
    np.testing.assert_allclose(np.stack([x, y], 1), ref, atol=1e-4)
    np.testing.assert_allclose(np.stack(rigmod.distort(x, y, D), 1), np.stack([xd, yd], 1),
                               atol=1e-7)
    monkeypatch.setattr(rigmod, '_undistort_fused', None)     # the numpy form
    xn, yn = rigmod.undistort(xd, yd, D)
    np.testing.assert_array_equal(x, xn)
    np.testing.assert_array_equal(y, yn)


def test_rig_yaml_round_trip(tmp_path):
    rig = Rig([_camera()])
    save_rig(rig, tmp_path / 'rig.yaml')
    back = load_rig(tmp_path / 'rig.yaml')
    assert back.names == ['cam0']
    np.testing.assert_allclose(back.cameras[0].K, rig.cameras[0].K)
    np.testing.assert_allclose(back.cameras[0].R, rig.cameras[0].R)


def _good():
    cam = _camera()
    return {'frame_id': 'world', 'cameras': [{
        'name': 'cam0', 'width': 640, 'height': 480, 'K': cam.K.reshape(-1).tolist(),
        'D': cam.D.tolist(), 'R': cam.R.reshape(-1).tolist(), 't': cam.t.tolist()}]}


def _break(doc, path, value):
    node = doc
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


@pytest.mark.parametrize('path, value, field', [
    (('cameras',), KeyError, 'cameras'),
    (('cameras', 0, 'K'), KeyError, 'cameras[0].K'),
    (('cameras', 0, 'K'), [1.0, 2.0, 3.0], 'cameras[0].K'),
    (('cameras', 0, 'D'), [0.0, 0.0, 0.0, 0.0], 'cameras[0].D'),
    (('cameras', 0, 't'), [0.0, float('nan'), 1.0], 'cameras[0].t'),
    (('cameras', 0, 'R'), [1.0, 0, 0, 0, 1.0, 0, 0, 0, 2.0], 'cameras[0].R'),
    (('cameras', 0, 'width'), -640, 'cameras[0].width'),
    (('cameras', 0, 'name'), 'cam 0', 'cameras[0].name'),
    (('cameras',), [], 'cameras'),
])
def test_malformed_rig_names_file_and_field(tmp_path, path, value, field):
    doc = _break(_good(), path, value)
    f = tmp_path / 'rig.yaml'
    f.write_text(yaml.safe_dump(doc))
    with pytest.raises(ContractError) as e:
        load_rig(f)
    msg = str(e.value)
    assert msg.startswith(str(f)) and field in msg and '\n' not in msg


def test_rig_file_missing_or_not_yaml(tmp_path):
    with pytest.raises(ContractError, match='file not found'):
        load_rig(tmp_path / 'nope.yaml')
    bad = tmp_path / 'rig.yaml'
    bad.write_text('cameras: [\n  - {name: cam0\n')
    with pytest.raises(ContractError, match='not valid YAML'):
        load_rig(bad)
