"""subject.yaml + mesh: loading, segment labels, posing and every validation error."""

import numpy as np
import pytest
import trimesh
import yaml

from clothmocap_core import kinematics as kin
from clothmocap_core.errors import ContractError
from clothmocap_core.subject import Garment, Subject, assign_segments, load_subject, save_subject

JOINTS = {
    'pelvis': [0.0, 0.0, 0.95], 'left_hip': [0.0, 0.09, 0.90], 'left_knee': [0.0, 0.09, 0.50],
    'left_ankle': [0.0, 0.09, 0.08], 'right_hip': [0.0, -0.09, 0.90],
    'right_knee': [0.0, -0.09, 0.50], 'right_ankle': [0.0, -0.09, 0.08],
}


def _legs():
    """Two vertical cylinders (legs, floor to hip) and a box pelvis, as one mesh."""
    parts = []
    for y in (0.09, -0.09):
        c = trimesh.creation.cylinder(radius=0.06, height=0.90, sections=16)
        c = c.subdivide().subdivide().subdivide().subdivide()   # vertices at many heights
        c.apply_translation([0.0, y, 0.45])
        parts.append(c)
    box = trimesh.creation.box(extents=[0.22, 0.34, 0.20])
    box.apply_translation([0.0, 0.0, 1.0])
    parts.append(box)
    m = trimesh.util.concatenate(parts)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _subject():
    V, F = _legs()
    joints = {k: np.array(v) for k, v in JOINTS.items()}
    return Subject(V, F, assign_segments(V, joints), joints,
                   Garment('skirt', 0.98, 0.45, 0.80, 1.60))


def test_assign_segments_splits_legs_at_joint_heights():
    s = _subject()
    V, seg = s.vertices, s.segment
    assert set(seg[V[:, 2] > 0.92]) == {kin.PELVIS}
    left = (V[:, 1] > 0.05) & (V[:, 2] < 0.85)
    assert set(seg[left & (V[:, 2] > 0.51)]) == {kin.LEFT_THIGH}
    assert set(seg[left & (V[:, 2] < 0.49) & (V[:, 2] > 0.09)]) == {kin.LEFT_SHANK}
    assert set(seg[left & (V[:, 2] < 0.07)]) == {kin.LEFT_FOOT}
    right = (V[:, 1] < -0.05) & (V[:, 2] < 0.85)
    assert set(seg[right & (V[:, 2] > 0.51)]) == {kin.RIGHT_THIGH}


@pytest.mark.parametrize('with_segments', [True, False])
def test_save_and_load_round_trip_keeps_vertex_order(tmp_path, with_segments):
    s = _subject()
    s.segment[0] = kin.PELVIS if with_segments else s.segment[0]   # a label only the file knows
    path = save_subject(s, tmp_path, with_segments=with_segments)
    back = load_subject(path)
    np.testing.assert_array_equal(back.vertices, s.vertices)
    np.testing.assert_array_equal(back.faces, s.faces)
    np.testing.assert_array_equal(back.segment, s.segment)
    assert back.segments_from_file is with_segments
    assert back.garment == s.garment


def test_pose_moves_vertices_with_their_segment():
    s = _subject()
    theta = np.zeros(kin.N_JOINTS)
    theta[kin.JOINT_NAMES.index('left_knee_flexion')] = np.pi / 2
    P = s.pose(np.eye(4), theta)
    shank = s.segment == kin.LEFT_SHANK
    assert np.all(P[shank, 0] < 0.07)          # folded backward
    np.testing.assert_allclose(P[s.segment == kin.RIGHT_SHANK], s.vertices[s.segment ==
                                                                            kin.RIGHT_SHANK])
    jp = s.joint_positions(np.eye(4), theta)
    np.testing.assert_allclose(jp['left_ankle'], [-0.42, 0.09, 0.50], atol=1e-12)


def _write(tmp_path, doc, mesh=True):
    if mesh:
        V, F = _legs()
        trimesh.Trimesh(V, F, process=False).export(tmp_path / 'subject.ply')
    f = tmp_path / 'subject.yaml'
    f.write_text(yaml.safe_dump(doc))
    return f


def _doc():
    return {'mesh': 'subject.ply', 'joints': {k: list(v) for k, v in JOINTS.items()},
            'garment': {'type': 'skirt', 'waist_height': 0.98, 'length': 0.45,
                        'waist_circumference': 0.8, 'hem_circumference': 1.6}}


@pytest.mark.parametrize('mutate, field', [
    (lambda d: d.pop('joints'), 'joints'),
    (lambda d: d['joints'].pop('left_knee'), 'joints.left_knee'),
    (lambda d: d['joints'].__setitem__('right_hip', [0.0, 0.1]), 'joints.right_hip'),
    (lambda d: d['joints'].__setitem__('pelvis', [0.0, float('inf'), 1.0]), 'joints.pelvis'),
    (lambda d: d['joints'].__setitem__('left_knee', [0.2, 0.09, 0.5]), 'joints.left_knee'),
    (lambda d: d['garment'].__setitem__('type', 'kilt'), 'garment.type'),
    (lambda d: d['garment'].pop('length'), 'garment.length'),
    (lambda d: d['garment'].__setitem__('hem_circumference', float('nan')),
     'garment.hem_circumference'),
    (lambda d: d.__setitem__('mesh', 'missing.ply'), 'mesh'),
])
def test_malformed_subject_names_file_and_field(tmp_path, mutate, field):
    doc = _doc()
    mutate(doc)
    f = _write(tmp_path, doc)
    with pytest.raises(ContractError) as e:
        load_subject(f)
    msg = str(e.value)
    assert msg.startswith(str(f)) and f'{field}:' in msg and '\n' not in msg


def test_mesh_that_does_not_load_or_has_no_triangles(tmp_path):
    f = _write(tmp_path, _doc(), mesh=False)
    (tmp_path / 'subject.ply').write_bytes(b'ply\nformat binary_little_endian 1.0\ngarbage')
    with pytest.raises(ContractError, match=r'mesh: .*does not load|mesh: .*no triangles'):
        load_subject(f)
    (tmp_path / 'subject.ply').write_text(
        'ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n'
        'property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n')
    with pytest.raises(ContractError, match='mesh: .*no triangles'):
        load_subject(f)


def test_garment_none_needs_no_measures(tmp_path):
    doc = _doc()
    doc['garment'] = {'type': 'none'}
    s = load_subject(_write(tmp_path, doc))
    assert s.garment.type == 'none'


def _ply(path, V, F, encoding, vertex_extra=(), face_extra=(), vtype='double'):
    """Write a PLY by hand: V (n, 3), F (m, k) with optional extra (name, type, values)."""
    import struct
    big = encoding == 'binary_big_endian'
    codes = {'double': 'd', 'float': 'f', 'int': 'i', 'uchar': 'B', 'ushort': 'H'}
    vprops = [(n, vtype) for n in 'xyz'] + [(n, t) for n, t, _ in vertex_extra]
    head = ['ply', f'format {encoding} 1.0', 'comment by test_subject',
            f'element vertex {len(V)}'] + [f'property {t} {n}' for n, t in vprops]
    head += [f'element face {len(F)}'] + [f'property {t} {n}' for n, t, _ in face_extra]
    head += ['property list uchar int vertex_indices', 'end_header']
    vcols = [V[:, 0], V[:, 1], V[:, 2]] + [np.asarray(v) for _, _, v in vertex_extra]
    with open(path, 'wb') as f:
        f.write(('\n'.join(head) + '\n').encode())
        for i in range(len(V)):
            row = [c[i] for c in vcols]
            if encoding == 'ascii':
                f.write((' '.join(repr(float(x)) if t in ('double', 'float') else str(int(x))
                                  for x, (_, t) in zip(row, vprops)) + '\n').encode())
            else:
                fmt = ('>' if big else '<') + ''.join(codes[t] for _, t in vprops)
                f.write(struct.pack(fmt, *row))
        for j, face in enumerate(F):
            extra = [v[j] for _, _, v in face_extra]
            if encoding == 'ascii':
                f.write((' '.join(str(int(x)) for x in extra + [len(face)] + list(face))
                         + '\n').encode())
            else:
                fmt = (('>' if big else '<') + ''.join(codes[t] for _, t, _ in face_extra)
                       + 'B' + 'i' * len(face))
                f.write(struct.pack(fmt, *extra, len(face), *face))


@pytest.mark.parametrize('encoding', ['binary_little_endian', 'binary_big_endian', 'ascii'])
@pytest.mark.parametrize('vtype', ['double', 'float'])
def test_direct_ply_reader_matches_trimesh(tmp_path, encoding, vtype):
    from clothmocap_core.subject import read_mesh, read_ply_triangles, _read_mesh_trimesh
    V, F = _legs()
    rng = np.random.default_rng(3)
    seg = rng.integers(0, 7, len(V))
    path = str(tmp_path / 'm.ply')
    _ply(path, V, F, encoding, vertex_extra=[('segment', 'int', seg),
                                             ('red', 'uchar', rng.integers(0, 255, len(V)))],
         face_extra=[('flags', 'ushort', rng.integers(0, 9, len(F)))], vtype=vtype)
    direct = read_ply_triangles(path)
    assert direct is not None
    ref = _read_mesh_trimesh(path, path, 'mesh')
    np.testing.assert_array_equal(direct[0], ref[0])
    np.testing.assert_array_equal(direct[1], ref[1])
    np.testing.assert_array_equal(direct[2], seg)
    np.testing.assert_array_equal(direct[2], ref[2])
    assert direct[0].dtype == np.float64 and direct[1].dtype == np.int64
    np.testing.assert_allclose(read_mesh(path)[0], V, atol=1e-6 if vtype == 'float' else 0)


def test_direct_ply_reader_leaves_polygons_and_other_layouts_to_trimesh(tmp_path):
    from clothmocap_core.subject import read_mesh, read_ply_triangles
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1]], float)
    quads = np.array([[0, 1, 2, 3]])
    path = str(tmp_path / 'q.ply')
    _ply(path, V, quads, 'binary_little_endian')
    assert read_ply_triangles(path) is None
    vertices, faces, segment = read_mesh(path)        # trimesh triangulates the quad
    assert faces.shape == (2, 3) and segment is None
    # a file cut short: no direct result, and trimesh's error names the file and field
    _ply(path, V, np.array([[0, 1, 2], [0, 2, 4]]), 'binary_little_endian')
    data = open(path, 'rb').read()
    open(path, 'wb').write(data[:-6])
    assert read_ply_triangles(path) is None
    with pytest.raises(ContractError, match=r'q.ply: mesh: '):
        read_mesh(path)
    # a face index beyond the vertices is a clear error, not a crash later
    _ply(path, V, np.array([[0, 1, 9]]), 'ascii')
    with pytest.raises(ContractError, match='face indices outside its 5 vertices'):
        read_mesh(path)
