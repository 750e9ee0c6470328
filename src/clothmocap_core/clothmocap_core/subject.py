"""The subject model: subject.yaml + surface mesh -> a posable free-form surface on the kinematic chain.

Section 2 of the paper: the human is a free-form surface whose nodes carry joint indices; the
joint positions are known.  Here each mesh vertex carries the index of its rigid segment
(:data:`clothmocap_core.kinematics.SEGMENTS`), from the PLY vertex property ``segment`` or
assigned from the joint centres.
"""

from dataclasses import dataclass, field
import os

import numpy as np

from . import kinematics as kin
from .errors import ContractError
from .rig import read_yaml

GARMENT_TYPES = ('none', 'skirt', 'shorts')


@dataclass
class Garment:
    """Garment measures from subject.yaml (metres, model frame)."""

    type: str = 'none'
    waist_height: float = 0.0
    length: float = 0.0
    waist_circumference: float = 0.0
    hem_circumference: float = 0.0


@dataclass
class Subject:
    """A posable lower-body model.

    Attributes
    ----------
    vertices : (n, 3) float64
        Rest-pose mesh vertices, model frame, metres, in file order.
    faces : (m, 3) int64
        Triangles (indices into ``vertices``).
    segment : (n,) int64
        Segment index of each vertex.
    joints : dict
        Joint centre name -> (3,) float64 rest-pose position (model frame).
    garment : Garment
    twists : (N_JOINTS, 6) float64
        Zero-pitch joint twists of the contract's table.
    """

    vertices: np.ndarray
    faces: np.ndarray
    segment: np.ndarray
    joints: dict
    garment: Garment
    mesh_file: str = ''
    segments_from_file: bool = False
    twists: np.ndarray = field(default=None, repr=False)

    def __post_init__(self):
        if self.twists is None:
            self.twists = kin.joint_twists(self.joints)

    def transforms(self, M_root, theta):
        """Return the (7, 4, 4) segment transforms for root pose and joint angles."""
        return kin.segment_transforms(M_root, theta, self.twists)

    def pose(self, M_root, theta):
        """Return the posed vertices in the world frame.

        Parameters
        ----------
        M_root : (4, 4) float
            Root pose.
        theta : (N_JOINTS,) float
            Joint angles, radians, contract order.

        Returns
        -------
        (n, 3) float64
        """
        return kin.transform_points(self.transforms(M_root, theta), self.vertices, self.segment)

    def joint_positions(self, M_root, theta):
        """Return the posed joint centres, dict name -> (3,) world."""
        T = self.transforms(M_root, theta)
        seg_of = {'pelvis': kin.PELVIS, 'left_hip': kin.LEFT_THIGH, 'left_knee': kin.LEFT_SHANK,
                  'left_ankle': kin.LEFT_FOOT, 'right_hip': kin.RIGHT_THIGH,
                  'right_knee': kin.RIGHT_SHANK, 'right_ankle': kin.RIGHT_FOOT}
        return {n: kin.transform_points(T[seg_of[n]], self.joints[n][None])[0]
                for n in kin.JOINT_CENTRES}

    @property
    def floor_z(self):
        """Return the model-frame z of the lowest vertex (the soles)."""
        return float(self.vertices[:, 2].min())


def assign_segments(vertices, joints):
    """Label vertices with their rigid segment from the joint centres.

    Rule (rest pose, legs straight and parallel): above the hip centres -> pelvis; otherwise the
    side of the midline gives the leg, the knee and ankle heights split thigh / shank / foot.

    Parameters
    ----------
    vertices : (n, 3) float
    joints : dict
        Joint centre name -> (3,).

    Returns
    -------
    (n,) int64
    """
    V = np.asarray(vertices, dtype=np.float64)
    lh, rh = np.asarray(joints['left_hip']), np.asarray(joints['right_hip'])
    mid_y = 0.5 * (lh[1] + rh[1])
    hip_z = 0.5 * (lh[2] + rh[2])
    # Below the hip centre but near the midline (the crotch) the pelvis still owns the surface.
    crotch = 0.25 * abs(lh[1] - rh[1])
    left = V[:, 1] >= mid_y
    seg = np.full(len(V), kin.PELVIS, dtype=np.int64)
    for is_left, hip, knee, ankle, (thigh, shank, foot) in (
            (True, lh, joints['left_knee'], joints['left_ankle'],
             (kin.LEFT_THIGH, kin.LEFT_SHANK, kin.LEFT_FOOT)),
            (False, rh, joints['right_knee'], joints['right_ankle'],
             (kin.RIGHT_THIGH, kin.RIGHT_SHANK, kin.RIGHT_FOOT))):
        side = left if is_left else ~left
        z = V[:, 2]
        below_hip = z < hip_z - np.where(np.abs(V[:, 1] - mid_y) < crotch, 0.04, 0.0)
        seg[side & below_hip] = thigh
        seg[side & (z < knee[2])] = shank
        seg[side & (z < ankle[2])] = foot
    return seg


def _vec3(where, field_name, value):
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ContractError(where, field_name, 'expected a list of 3 numbers')
    try:
        arr = np.array([float(v) for v in value])
    except (TypeError, ValueError):
        raise ContractError(where, field_name, 'expected numbers') from None
    if not np.all(np.isfinite(arr)):
        raise ContractError(where, field_name, 'non-finite value')
    return arr


def _positive(where, field_name, value, allow_zero=False):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ContractError(where, field_name, f'expected a number, got {value!r}') from None
    if isinstance(value, bool) or not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        raise ContractError(where, field_name, f'expected a positive finite number, got {value!r}')
    return x


#: PLY scalar types -> numpy (without byte order).
PLY_TYPES = {'char': 'i1', 'int8': 'i1', 'uchar': 'u1', 'uint8': 'u1', 'short': 'i2',
             'int16': 'i2', 'ushort': 'u2', 'uint16': 'u2', 'int': 'i4', 'int32': 'i4',
             'uint': 'u4', 'uint32': 'u4', 'float': 'f4', 'float32': 'f4', 'double': 'f8',
             'float64': 'f8'}


def read_ply_triangles(path):
    """Read a PLY triangle mesh directly, or return None if it needs the general reader.

    Handles what the contract describes and mesh tools write: ascii or binary (either byte
    order), a ``vertex`` element with scalar properties including ``x, y, z`` (``segment``
    kept), then a ``face`` element with one list property ``vertex_indices`` (or
    ``vertex_index``) of triangles, besides scalar properties; nothing else.  Anything else
    (other elements, polygons, a short file) returns None and :func:`read_mesh` hands the
    file to trimesh, whose import alone takes 0.5 s (the tracker node's start-up and the
    graph's pre-flight).

    Returns
    -------
    (vertices (n, 3) float64, faces (m, 3) int64, segment (n,) int64 or None) or None
    """
    with open(path, 'rb') as f:
        if f.readline().strip() != b'ply':
            return None
        fmt, elements = None, []
        while True:
            line = f.readline()
            if not line:
                return None
            words = line.decode('ascii', 'replace').split()
            if not words or words[0] in ('comment', 'obj_info'):
                continue
            if words[0] == 'end_header':
                break
            if words[0] == 'format' and len(words) >= 2:
                fmt = words[1]
            elif words[0] == 'element' and len(words) == 3:
                elements.append((words[1], int(words[2]), []))
            elif words[0] == 'property' and elements:
                elements[-1][2].append(words[1:])
            else:
                return None
        data = f.read()
    order = {'binary_little_endian': '<', 'binary_big_endian': '>', 'ascii': None}
    if fmt not in order or [e[0] for e in elements] != ['vertex', 'face']:
        return None
    (_, n_vertices, vprops), (_, n_faces, fprops) = elements
    lists = [k for k, p in enumerate(fprops) if p[0] == 'list']
    if n_vertices < 0 or n_faces < 0 or len(lists) != 1:
        return None
    li = lists[0]
    # every other property a known scalar type; the list of vertex indices with known types
    scalars = vprops + fprops[:li] + fprops[li + 1:]
    if (any(len(p) != 2 or p[0] not in PLY_TYPES for p in scalars)
            or len(fprops[li]) != 4 or fprops[li][3] not in ('vertex_indices', 'vertex_index')
            or fprops[li][1] not in PLY_TYPES or fprops[li][2] not in PLY_TYPES):
        return None
    vnames = [p[1] for p in vprops]
    if not {'x', 'y', 'z'} <= set(vnames):
        return None
    e = order[fmt]
    if e is None:
        tokens = data.split()
        nv = n_vertices * len(vprops)
        nf = n_faces * (len(fprops) + 3)
        if len(tokens) < nv + nf:
            return None
        try:
            table = np.array(tokens[:nv], dtype=np.float64).reshape(n_vertices, len(vprops))
            ftable = np.array(tokens[nv:nv + nf], dtype=np.float64).reshape(n_faces, -1)
        except ValueError:
            return None
        # as the declared type (a 'float' column is float32, as in a binary file)
        columns = {name: table[:, k].astype(PLY_TYPES[t]) for k, (t, name) in enumerate(vprops)}
        counts = ftable[:, li]
        faces = ftable[:, li + 1:li + 4]
    else:
        vdtype = np.dtype([(name, e + PLY_TYPES[t]) for t, name in vprops])
        fields = []
        for k, p in enumerate(fprops):
            if k == li:
                fields += [('count', e + PLY_TYPES[p[1]]), ('index', e + PLY_TYPES[p[2]], 3)]
            else:
                fields.append((f'p{k}', e + PLY_TYPES[p[0]]))
        fdtype = np.dtype(fields)
        if len(data) < n_vertices * vdtype.itemsize + n_faces * fdtype.itemsize:
            return None
        vtable = np.frombuffer(data, vdtype, n_vertices)
        ftable = np.frombuffer(data, fdtype, n_faces, offset=n_vertices * vdtype.itemsize)
        columns = {name: vtable[name] for name in vnames}
        counts = ftable['count']
        faces = ftable['index']
    if n_faces and not np.all(counts == 3):
        return None          # polygons: trimesh triangulates them
    vertices = np.stack([columns['x'], columns['y'], columns['z']], axis=1).astype(np.float64)
    segment = (np.asarray(columns['segment']).astype(np.int64)
               if 'segment' in columns else None)
    return vertices, np.asarray(faces).astype(np.int64).reshape(-1, 3), segment


def read_mesh(path, where=None, field_name='mesh'):
    """Read a triangle mesh without reordering its vertices.

    Parameters
    ----------
    path : str
        PLY, OBJ, STL, OFF or any format trimesh reads.

    Returns
    -------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    segment : (n,) int64 or None
        The PLY vertex property ``segment`` when present.
    """
    where = where or path
    if not os.path.isfile(path):
        raise ContractError(where, field_name, f'mesh file not found: {path}')
    direct = None
    if path.lower().endswith('.ply'):
        try:
            direct = read_ply_triangles(path)
        except (OSError, ValueError):
            direct = None      # trimesh reads it, or says what is wrong
    if direct is not None:
        vertices, faces, segment = direct
    else:
        vertices, faces, segment = _read_mesh_trimesh(path, where, field_name)
    if len(vertices) == 0 or faces.ndim != 2 or len(faces) == 0:
        raise ContractError(where, field_name, f'mesh {os.path.basename(path)} has no triangles')
    if not np.all(np.isfinite(vertices)):
        raise ContractError(where, field_name, f'mesh {os.path.basename(path)} has non-finite '
                            'vertices')
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ContractError(where, field_name, f'mesh {os.path.basename(path)} has face '
                            f'indices outside its {len(vertices)} vertices')
    return vertices, faces, segment


def _read_mesh_trimesh(path, where, field_name):
    """:func:`read_mesh` for any format trimesh reads (``process=False``: order kept)."""
    import trimesh
    try:
        mesh = trimesh.load(path, process=False, force='mesh')
    except Exception as e:  # trimesh raises many types on bad files
        raise ContractError(where, field_name, f'mesh {os.path.basename(path)} does not load: '
                            f'{type(e).__name__}: {e}') from None
    vertices = np.asarray(getattr(mesh, 'vertices', np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(mesh, 'faces', np.zeros((0, 3))), dtype=np.int64)
    segment = None
    raw = mesh.metadata.get('_ply_raw') if hasattr(mesh, 'metadata') else None
    if raw and 'vertex' in raw:
        data = raw['vertex'].get('data')
        # binary: a structured array; ascii: a dict of columns
        if isinstance(data, dict):
            names = data.keys()
        else:
            names = getattr(getattr(data, 'dtype', None), 'names', None)
        if names and 'segment' in names:
            segment = np.asarray(data['segment']).astype(np.int64).reshape(-1)
            if len(segment) != len(vertices):
                segment = None
    return vertices, faces, segment


def parse_subject(doc, where='subject.yaml', base_dir='.'):
    """Validate a subject.yaml mapping, load its mesh and build the :class:`Subject`.

    Raises
    ------
    ContractError
        Naming the file and the field that is wrong.
    """
    for key in ('mesh', 'joints', 'garment'):
        if key not in doc:
            raise ContractError(where, key, 'missing key')
    if not isinstance(doc['mesh'], str) or not doc['mesh']:
        raise ContractError(where, 'mesh', 'expected a file name')
    jd = doc['joints']
    if not isinstance(jd, dict):
        raise ContractError(where, 'joints', 'expected a mapping of joint centres')
    joints = {}
    for name in kin.JOINT_CENTRES:
        if name not in jd:
            raise ContractError(where, f'joints.{name}', 'missing key')
        joints[name] = _vec3(where, f'joints.{name}', jd[name])
    for side in ('left', 'right'):
        hip = joints[f'{side}_hip']
        for lower in ('knee', 'ankle'):
            p = joints[f'{side}_{lower}']
            if np.hypot(*(p[:2] - hip[:2])) > 0.05 or p[2] >= hip[2]:
                raise ContractError(where, f'joints.{side}_{lower}',
                                    'not below its hip centre in the rest pose')
    if joints['left_hip'][1] <= joints['right_hip'][1]:
        raise ContractError(where, 'joints.left_hip', 'left hip must have larger y than right '
                            'hip (model frame: x forward, y left, z up)')
    gd = doc['garment']
    if not isinstance(gd, dict):
        raise ContractError(where, 'garment', 'expected a mapping')
    if 'type' not in gd:
        raise ContractError(where, 'garment.type', 'missing key')
    gtype = gd['type']
    if gtype is None:
        gtype = 'none'
    if gtype not in GARMENT_TYPES:
        raise ContractError(where, 'garment.type', f'unknown garment type {gtype!r} '
                            f'(expected one of {", ".join(GARMENT_TYPES)})')
    garment = Garment(type=gtype)
    if gtype != 'none':
        for key in ('waist_height', 'length', 'waist_circumference', 'hem_circumference'):
            if key not in gd:
                raise ContractError(where, f'garment.{key}', 'missing key')
            setattr(garment, key, _positive(where, f'garment.{key}', gd[key]))
    mesh_path = os.path.join(base_dir, doc['mesh'])
    vertices, faces, segment = read_mesh(mesh_path, where=where, field_name='mesh')
    if faces.max() >= len(vertices) or faces.min() < 0:
        raise ContractError(where, 'mesh', 'face index out of range')
    from_file = segment is not None
    if from_file:
        if segment.min() < 0 or segment.max() >= len(kin.SEGMENTS):
            raise ContractError(where, 'mesh', f'vertex property segment outside 0..'
                                f'{len(kin.SEGMENTS) - 1}')
    else:
        segment = assign_segments(vertices, joints)
    return Subject(vertices=vertices, faces=faces, segment=segment, joints=joints,
                   garment=garment, mesh_file=mesh_path, segments_from_file=from_file)


def load_subject(path):
    """Load and validate subject.yaml and its mesh.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Subject
    """
    path = str(path)
    return parse_subject(read_yaml(path), where=path, base_dir=os.path.dirname(path) or '.')


def write_ply(path, vertices, faces, segment=None):
    """Write a binary little-endian PLY with an optional int32 ``segment`` vertex property.

    Parameters
    ----------
    vertices : (n, 3) float
        Written as float64 (``property double``) so rest-pose coordinates survive exactly.
    faces : (m, 3) int
    segment : (n,) int, optional
    """
    V = np.asarray(vertices, dtype='<f8')
    F = np.asarray(faces, dtype='<i4')
    fields = [('x', '<f8'), ('y', '<f8'), ('z', '<f8')]
    if segment is not None:
        fields.append(('segment', '<i4'))
    vert = np.empty(len(V), dtype=fields)
    vert['x'], vert['y'], vert['z'] = V[:, 0], V[:, 1], V[:, 2]
    if segment is not None:
        vert['segment'] = np.asarray(segment, dtype='<i4')
    face = np.empty(len(F), dtype=[('n', 'u1'), ('i', '<i4', (3,))])
    face['n'] = 3
    face['i'] = F
    header = ['ply', 'format binary_little_endian 1.0', f'element vertex {len(V)}',
              'property double x', 'property double y', 'property double z']
    if segment is not None:
        header.append('property int segment')
    header += [f'element face {len(F)}', 'property list uchar int vertex_indices', 'end_header']
    with open(path, 'wb') as f:
        f.write(('\n'.join(header) + '\n').encode('ascii'))
        f.write(vert.tobytes())
        f.write(face.tobytes())


def save_subject(subject, directory, mesh_name='subject.ply', with_segments=True):
    """Write subject.yaml and its PLY mesh into ``directory``; return the yaml path."""
    import yaml
    os.makedirs(directory, exist_ok=True)
    write_ply(os.path.join(directory, mesh_name), subject.vertices, subject.faces,
              subject.segment if with_segments else None)
    g = subject.garment
    doc = {
        'mesh': mesh_name,
        'joints': {n: [float(v) for v in subject.joints[n]] for n in kin.JOINT_CENTRES},
        'garment': {'type': g.type} if g.type == 'none' else {
            'type': g.type, 'waist_height': float(g.waist_height), 'length': float(g.length),
            'waist_circumference': float(g.waist_circumference),
            'hem_circumference': float(g.hem_circumference)},
    }
    path = os.path.join(directory, 'subject.yaml')
    with open(path, 'w') as f:
        f.write('# clothmocap subject: model frame x forward, y left, z up; metres; rest pose\n')
        yaml.safe_dump(doc, f, default_flow_style=None, sort_keys=False)
    return path
