"""Shape prior images: the projected model silhouette the segmentation uses as ``Phi0``.

Paper section 4: the segmentation energy has a shape term pulling the level set toward the
silhouette of the projected surface mesh (body plus draped garment) at the tracker's estimate.
"""

import numpy as np

from clothmocap_core.raster import silhouette


def model_mesh(subject, root_pose, joint_angles, garment=None, body=None, wind=None):
    """Return the posed body plus (kinematically draped) garment.

    Parameters
    ----------
    subject : clothmocap_core.subject.Subject
    root_pose : (4, 4) float
    joint_angles : (N_JOINTS,) float
    garment : draping.KinematicGarment, optional
        Built from the subject when its garment type is not ``'none'`` and the draping module
        is available.
    body : body.BodySurface, optional
    wind : wind.Wind, optional

    Returns
    -------
    vertices : (n, 3) float64
        World frame.
    faces : (m, 3) int64
    """
    M = np.asarray(root_pose, dtype=np.float64)
    th = np.asarray(joint_angles, dtype=np.float64)
    V = subject.pose(M, th)
    F = subject.faces
    if subject.garment.type == 'none':
        return V, F
    try:
        from . import body as bodymod
        from . import draping
        from . import wind as windmod
    except ImportError:
        return V, F
    T = subject.transforms(M, th)
    body = body or bodymod.BodySurface(subject)
    body.update(T)
    garment = garment or draping.KinematicGarment(subject)
    state = garment.drape(T, body, previous=None, wind=None)   # a cold, full drape
    if wind is not None and getattr(wind, 'force', 0.0) > 0:
        state = windmod.apply_wind(state, wind, body)
    F = np.concatenate([F, np.asarray(state.faces) + len(V)])
    V = np.concatenate([V, state.vertices])
    return V, F


def predict_prior(subject, rig, camera_index, root_pose, joint_angles, scale=1.0,
                  garment=None, body=None, wind=None):
    """Return the shape prior image of one camera for a given pose.

    Parameters
    ----------
    subject : clothmocap_core.subject.Subject
    rig : clothmocap_core.rig.Rig
    camera_index : int
    root_pose : (4, 4) float
        Model -> world.
    joint_angles : (N_JOINTS,) float
        Radians, contract order.
    scale : float
        Image scale (1.0: the camera's resolution).
    garment, body, wind
        See :func:`model_mesh` (reuse them across calls for speed).

    Returns
    -------
    (h, w) uint8
        255 where the projected model (body + draped garment) covers the pixel, else 0.
    """
    V, F = model_mesh(subject, root_pose, joint_angles, garment, body, wind)
    return silhouette(rig.cameras[camera_index], V, F, scale=scale)
