"""Subject bodies: the parametric generator and the MakeHuman (anny) base mesh."""

import importlib.util

import numpy as np
import pytest
import trimesh

from clothmocap_core import kinematics as kin
from clothmocap_core.subject import load_subject, save_subject
from clothmocap_studio import body

HAS_ANNY = importlib.util.find_spec('anny') is not None


def _rest_pose_ok(s, tol=0.02):
    return body.check_rest_pose(s) <= tol


@pytest.mark.parametrize('measures', [
    {}, {'height': 1.55, 'hip_width': 0.15, 'thigh_girth': 0.48, 'calf_girth': 0.31},
    {'height': 1.95, 'hip_width': 0.22, 'waist_girth': 0.95, 'hip_girth': 1.08}])
def test_parametric_body_is_watertight_and_labelled(measures):
    s = body.parametric_body(body.BodyMeasures.from_dict(measures))
    m = trimesh.Trimesh(s.vertices, s.faces, process=False)
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume > 0.02  # outward normals, litres of a lower body
    assert set(np.unique(s.segment)) == set(range(7))
    assert _rest_pose_ok(s)
    assert abs(s.vertices[:, 2].min()) < 1e-9  # soles on the floor
    left = np.isin(s.segment, (kin.LEFT_THIGH, kin.LEFT_SHANK, kin.LEFT_FOOT))
    assert np.all(s.vertices[left, 1] > -0.01)
    h = body.BodyMeasures.from_dict(measures).height
    assert 0.45 * h < s.joints['left_hip'][2] < 0.55 * h


def test_parametric_girths_follow_measures():
    m = body.BodyMeasures(thigh_girth=0.60, calf_girth=0.40)
    s = body.parametric_body(m)
    knee = s.joints['left_knee'][2]
    ankle = s.joints['left_ankle'][2]
    calf_z = knee - 0.30 * (knee - ankle)
    sel = (np.abs(s.vertices[:, 2] - calf_z) < 0.01) & (s.vertices[:, 1] > 0)
    P = s.vertices[sel][:, :2]
    r = np.linalg.norm(P - P.mean(axis=0), axis=1).mean()
    assert abs(2 * np.pi * r - 0.40) < 0.04


def test_bad_measures_name_the_field():
    with pytest.raises(Exception, match=r'm.yaml: subject.height'):
        body.BodyMeasures.from_dict({'height': 3.0}, where='m.yaml')
    with pytest.raises(Exception, match=r'subject.thigh_girth'):
        body.BodyMeasures.from_dict({'thigh_girth': 'wide'}, where='m.yaml')


def test_save_and_load_roundtrip(tmp_path):
    s = body.parametric_body()
    s.garment = body.garment_for(s, 'skirt')
    save_subject(s, str(tmp_path))
    r = load_subject(str(tmp_path / 'subject.yaml'))
    np.testing.assert_array_equal(r.vertices, s.vertices)
    np.testing.assert_array_equal(r.segment, s.segment)
    assert r.segments_from_file
    assert r.garment.type == 'skirt' and r.garment.length > 0.3


@pytest.mark.parametrize('gtype', ['skirt', 'shorts'])
def test_garment_measures_are_plausible(gtype):
    s = body.parametric_body()
    g = body.garment_for(s, gtype)
    assert s.joints['left_hip'][2] < g.waist_height < s.joints['left_hip'][2] + 0.2
    assert 0.6 < g.waist_circumference < 1.2
    assert (g.hem_circumference > 1.2) if gtype == 'skirt' else (0.5 < g.hem_circumference < 1.0)


@pytest.mark.skipif(not HAS_ANNY, reason='anny not installed')
def test_anny_mesh_found_without_importing_anny():
    import sys
    path = body.anny_obj_path()
    assert path.endswith('base.obj') and 'anny' not in sys.modules
    V, groups = body.read_obj_groups(path)
    assert len(V) > 19000 and 'body' in groups and 'helper-skirt' in groups


@pytest.mark.skipif(not HAS_ANNY, reason='anny not installed')
@pytest.mark.parametrize('with_segments', [True, False])
def test_makehuman_lower_body_loads_with_and_without_labels(tmp_path, with_segments):
    s = body.makehuman_body()
    # metres, upright, cut to the lower body, legs straightened to the contract's rest pose
    assert 0.75 < s.joints['left_hip'][2] < 1.0
    assert s.vertices[:, 2].max() < s.joints['left_hip'][2] + 0.3
    assert s.joints['left_hip'][1] > 0 > s.joints['right_hip'][1]
    assert _rest_pose_ok(s)
    toes = s.vertices[np.isin(s.segment, (kin.LEFT_FOOT, kin.RIGHT_FOOT))]
    assert toes[:, 0].max() > 0.1  # feet point forward (+x)
    s.garment = body.garment_for(s, 'shorts')
    save_subject(s, str(tmp_path), with_segments=with_segments)
    r = load_subject(str(tmp_path / 'subject.yaml'))
    assert r.segments_from_file == with_segments
    np.testing.assert_array_equal(r.vertices, s.vertices)
    agree = np.mean(r.segment == s.segment)
    assert agree > (0.999 if with_segments else 0.97)
    # posable: +90 deg left hip flexion lifts the left knee to hip height
    th = np.zeros(kin.N_JOINTS)
    th[0] = np.pi / 2
    p = r.joint_positions(np.eye(4), th)
    assert abs(p['left_knee'][2] - p['left_hip'][2]) < 0.02
