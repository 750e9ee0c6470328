"""Calibrated cameras: rig.yaml I/O, projection with plumb_bob distortion and back-projection.

Conventions (data contract): world frame z up, metres; camera frames optical (x right, y down,
z forward) as in OpenCV; ``x_cam = R @ x_world + t``.  Back-projected image points are 3D
Pluecker lines ``L = (n, m)`` with unit direction ``n`` and moment ``m = c x n`` (c: camera centre),
as in section 2.2 of the paper.
"""

from dataclasses import dataclass, field
import math
import os

import numpy as np
import yaml

from .errors import ContractError

try:  # the fixed-point undistortion as one compiled loop; the numpy form gives the same bits
    import numba
except ImportError:  # pragma: no cover
    numba = None

MAX_CAMERAS = 8


@dataclass
class Camera:
    """One calibrated pinhole camera with plumb_bob distortion.

    Attributes
    ----------
    name : str
        Camera name, e.g. ``cam0``; also its topic namespace.
    width, height : int
        Image size in pixels.
    K : (3, 3) float64
        Intrinsic matrix.
    D : (5,) float64
        Distortion ``k1, k2, p1, p2, k3``.
    R : (3, 3) float64
        Rotation world -> camera.
    t : (3,) float64
        Translation world -> camera, metres.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    t: np.ndarray

    @property
    def frame_id(self):
        """Return the optical frame name of this camera (``camK_optical_frame``)."""
        return f'{self.name}_optical_frame'

    @property
    def center(self):
        """Return the camera centre in world coordinates, (3,) float64."""
        return -self.R.T @ self.t

    def to_camera(self, X):
        """Transform world points to camera coordinates.

        Parameters
        ----------
        X : (n, 3) float
            World points.

        Returns
        -------
        (n, 3) float64
        """
        X = np.asarray(X, dtype=np.float64)
        return X @ self.R.T + self.t

    def project(self, X):
        """Project world points to distorted pixel coordinates.

        Parameters
        ----------
        X : (n, 3) float
            World points.

        Returns
        -------
        uv : (n, 2) float64
            Pixel coordinates (x right, y down; pixel centres at integers).
        depth : (n,) float64
            z in the camera frame; points with ``depth <= 0`` are behind the camera and their
            ``uv`` is meaningless.
        """
        Xc = self.to_camera(X)
        depth = Xc[:, 2]
        z = np.where(np.abs(depth) < 1e-9, 1e-9, depth)
        x = Xc[:, 0] / z
        y = Xc[:, 1] / z
        xd, yd = distort(x, y, self.D)
        K = self.K
        uv = np.empty((len(x), 2))
        uv[:, 0] = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        uv[:, 1] = K[1, 1] * yd + K[1, 2]
        return uv, depth

    def normalized(self, uv):
        """Undistort pixels to normalized image coordinates.

        Parameters
        ----------
        uv : (n, 2) float
            Distorted pixel coordinates.

        Returns
        -------
        (n, 2) float64
            ``(x, y)`` with the ray ``(x, y, 1)`` in the camera frame.
        """
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        K = self.K
        yd = (uv[:, 1] - K[1, 2]) / K[1, 1]
        xd = (uv[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        return np.stack(undistort(xd, yd, self.D), axis=1)

    def pluecker_lines(self, uv):
        """Back-project pixels to 3D Pluecker lines in the world frame.

        Parameters
        ----------
        uv : (n, 2) float
            Distorted pixel coordinates.

        Returns
        -------
        n : (n, 3) float64
            Unit directions of the rays (world frame).
        m : (n, 3) float64
            Moments ``c x n`` with ``c`` the camera centre; a point ``X`` lies on the line iff
            ``X x n - m = 0``.
        """
        xy = self.normalized(uv)
        d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ self.R
        n = d / np.linalg.norm(d, axis=1, keepdims=True)
        m = np.cross(self.center[None, :], n)
        return n, m

    def camera_info_arrays(self):
        """Return ``(K, D, R, P)`` flattened as in sensor_msgs/CameraInfo (R = I, P = [K | 0])."""
        P = np.zeros((3, 4))
        P[:, :3] = self.K
        return (self.K.reshape(-1).tolist(), self.D.reshape(-1).tolist(),
                np.eye(3).reshape(-1).tolist(), P.reshape(-1).tolist())


@dataclass
class Rig:
    """A calibrated multi-camera rig (rig.yaml)."""

    cameras: list
    frame_id: str = 'world'
    path: str = field(default='', compare=False)

    @property
    def names(self):
        """Return the camera names in rig order."""
        return [c.name for c in self.cameras]

    def camera(self, name):
        """Return the camera called ``name``."""
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(name)


def distort(x, y, D):
    """Apply plumb_bob distortion to normalized coordinates.

    Parameters
    ----------
    x, y : (n,) float64
        Undistorted normalized coordinates.
    D : (5,) float64
        ``k1, k2, p1, p2, k3``.

    Returns
    -------
    xd, yd : (n,) float64
    """
    k1, k2, p1, p2, k3 = D
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, yd


def undistort(xd, yd, D, iterations=8):
    """Invert :func:`distort` by fixed-point iteration (as OpenCV's undistortPoints).

    Parameters
    ----------
    xd, yd : (n,) float64
        Distorted normalized coordinates.
    D : (5,) float64
        ``k1, k2, p1, p2, k3``.

    Returns
    -------
    x, y : (n,) float64
    """
    k1, k2, p1, p2, k3 = D
    x = xd.copy()
    y = yd.copy()
    if not np.any(D):
        return x, y
    if _undistort_fused is not None and x.dtype == np.float64 and x.ndim == 1:
        _undistort_fused(np.ascontiguousarray(xd), np.ascontiguousarray(yd), float(k1),
                         float(k2), float(p1), float(p2), float(k3), int(iterations), x, y)
        return x, y
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        x = (xd - dx) / radial
        y = (yd - dy) / radial
    return x, y


def _undistort_py(xd, yd, k1, k2, p1, p2, k3, iterations, x, y):
    """:func:`undistort`'s iteration per point, its float64 operations in the same order."""
    for i in range(xd.shape[0]):
        xi = x[i]
        yi = y[i]
        for _ in range(iterations):
            r2 = xi * xi + yi * yi
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dx = 2.0 * p1 * xi * yi + p2 * (r2 + 2.0 * xi * xi)
            dy = p1 * (r2 + 2.0 * yi * yi) + 2.0 * p2 * xi * yi
            xi, yi = (xd[i] - dx) / radial, (yd[i] - dy) / radial
        x[i] = xi
        y[i] = yi


_undistort_fused = (numba.njit(cache=True, nogil=True)(_undistort_py) if numba is not None
                    else None)


def _numbers(where, field_name, value, length):
    if not isinstance(value, (list, tuple)):
        raise ContractError(where, field_name, f'expected a list of {length} numbers')
    if len(value) != length:
        raise ContractError(where, field_name, f'expected {length} numbers, got {len(value)}')
    try:
        arr = np.array([float(v) for v in value], dtype=np.float64)
    except (TypeError, ValueError):
        raise ContractError(where, field_name, 'expected numbers') from None
    if not np.all(np.isfinite(arr)):
        raise ContractError(where, field_name, 'non-finite value')
    return arr


def _positive_int(where, field_name, value, upper=100000):
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value != int(value) or not 0 < value <= upper:
        raise ContractError(where, field_name, f'expected a positive integer, got {value!r}')
    return int(value)


def read_yaml(path):
    """Read a YAML mapping, turning every failure into a one-line :class:`ContractError`."""
    path = str(path)
    if not os.path.isfile(path):
        raise ContractError(path, '', 'file not found')
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except yaml.YAMLError as e:
        mark = getattr(e, 'problem_mark', None)
        at = f' at line {mark.line + 1}' if mark is not None else ''
        raise ContractError(path, '', f'not valid YAML{at}') from None
    except (OSError, UnicodeDecodeError) as e:
        raise ContractError(path, '', f'cannot read: {e}') from None
    if not isinstance(doc, dict):
        raise ContractError(path, '', 'expected a YAML mapping at the top level')
    return doc


def parse_rig(doc, where='rig.yaml'):
    """Validate a rig.yaml mapping and build the :class:`Rig`.

    Raises
    ------
    ContractError
        Naming the file and the field (``cameras[2].K``) that is wrong.
    """
    frame_id = doc.get('frame_id', 'world')
    if not isinstance(frame_id, str) or not frame_id:
        raise ContractError(where, 'frame_id', 'expected a non-empty string')
    cams = doc.get('cameras')
    if cams is None:
        raise ContractError(where, 'cameras', 'missing key')
    if not isinstance(cams, list) or not 1 <= len(cams) <= MAX_CAMERAS:
        raise ContractError(where, 'cameras', f'expected a list of 1 to {MAX_CAMERAS} cameras')
    cameras = []
    for i, c in enumerate(cams):
        f = f'cameras[{i}]'
        if not isinstance(c, dict):
            raise ContractError(where, f, 'expected a mapping')
        for key in ('name', 'width', 'height', 'K', 'D', 'R', 't'):
            if key not in c:
                raise ContractError(where, f'{f}.{key}', 'missing key')
        name = c['name']
        if not isinstance(name, str) or not name.isidentifier():
            raise ContractError(where, f'{f}.name', f'expected a topic-safe name, got {name!r}')
        if name in [k.name for k in cameras]:
            raise ContractError(where, f'{f}.name', f'duplicate camera name {name!r}')
        width = _positive_int(where, f'{f}.width', c['width'])
        height = _positive_int(where, f'{f}.height', c['height'])
        K = _numbers(where, f'{f}.K', c['K'], 9).reshape(3, 3)
        if K[0, 0] <= 0 or K[1, 1] <= 0 or np.any(K[1, :1] != 0) or np.any(K[2] != [0, 0, 1]):
            raise ContractError(where, f'{f}.K', 'expected [fx, 0, cx, 0, fy, cy, 0, 0, 1], fx, fy > 0')
        D = _numbers(where, f'{f}.D', c['D'], 5)
        R = _numbers(where, f'{f}.R', c['R'], 9).reshape(3, 3)
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0:
            raise ContractError(where, f'{f}.R', 'not a rotation matrix (orthonormal, det +1)')
        t = _numbers(where, f'{f}.t', c['t'], 3)
        cameras.append(Camera(name, width, height, K, D, R, t))
    return Rig(cameras=cameras, frame_id=frame_id, path=str(where))


def load_rig(path):
    """Load and validate rig.yaml.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Rig
    """
    return parse_rig(read_yaml(path), where=str(path))


def rig_to_dict(rig):
    """Return the rig.yaml mapping of ``rig``."""
    return {
        'frame_id': rig.frame_id,
        'cameras': [{
            'name': c.name, 'width': int(c.width), 'height': int(c.height),
            'K': [float(v) for v in c.K.reshape(-1)],
            'D': [float(v) for v in c.D.reshape(-1)],
            'R': [float(v) for v in c.R.reshape(-1)],
            't': [float(v) for v in c.t.reshape(-1)],
        } for c in rig.cameras],
    }


def save_rig(rig, path):
    """Write ``rig`` as rig.yaml to ``path``."""
    with open(path, 'w') as f:
        f.write('# clothmocap rig: world frame z up, metres; x_cam = R * x_world + t (optical)\n')
        yaml.safe_dump(rig_to_dict(rig), f, default_flow_style=None, sort_keys=False)


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    """Return ``(R, t)`` of an optical camera at ``eye`` looking at ``target``.

    Parameters
    ----------
    eye, target : (3,) float
        World points.

    Returns
    -------
    R : (3, 3) float64
        World -> camera rotation (rows: camera x right, y down, z forward in world coordinates).
    t : (3,) float64
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye
