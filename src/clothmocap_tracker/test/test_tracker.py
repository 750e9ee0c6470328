"""Projection, correspondences, initialization and the tracking loop on synthetic silhouettes."""

import math

import numpy as np
import pytest

from clothmocap_core import kinematics as kin
from clothmocap_tracker import synthetic_scene as ss
from clothmocap_tracker.correspondences import camera_correspondences, image_contour
from clothmocap_tracker.init import initialize
from clothmocap_tracker.prior import predict_prior
from clothmocap_tracker.projection import decimate, project_model, to_working
from clothmocap_tracker.tracker import (OUTCOME_DEFECT, OUTCOME_FAILED, Tracker,
                                        TrackerParams)


@pytest.fixture(scope='module')
def scene():
    # A 320x240 rig tracked at full resolution (the 640x480 default at scale 0.5, but faster).
    return ss.make_subject(), ss.make_rig(width=320, height=240, focal=310.0)


def _pose():
    th = np.zeros(kin.N_JOINTS)
    th[0], th[3], th[5], th[8] = 0.4, 0.6, -0.2, 0.1
    return ss.root_pose(0.2, -0.1, 0.8), th


def test_contour_points_project_to_their_pixels(scene):
    s, rig = scene
    M, th = _pose()
    V = s.pose(M, th)
    for cam in rig.cameras:
        view = project_model(cam, V, s.faces, s.segment, scale=0.5)
        assert len(view.contour) > 50
        uv = to_working(cam.project(view.points)[0], 0.5)
        err = np.linalg.norm(uv - view.contour, axis=1)
        assert np.median(err) < 0.05 and err.max() < 0.75
        # Segment labels: contour points below the knees belong to shanks or feet.
        low = view.points[:, 2] < 0.3
        assert np.isin(view.segment[low], (2, 3, 5, 6)).all()


def test_correspondences_vanish_at_the_true_pose(scene):
    s, rig = scene
    M, th = _pose()
    sil = ss.render(rig, s, M, th)
    V = s.pose(M, th)
    for ci, cam in enumerate(rig.cameras):
        cont = image_contour(cam, sil[cam.name], 0.5)
        view = project_model(cam, V, s.faces, s.segment, scale=0.5)
        corr = camera_correspondences(view, cont, ci)
        assert len(corr) > 100
        assert np.percentile(corr.pixel_distance, 95) <= 1.0
        dist = np.linalg.norm(np.cross(corr.points, corr.n) - corr.m, axis=1)
        assert np.median(dist) < 0.005


def test_decimate_keeps_segments_and_silhouette(scene):
    s, rig = scene
    V, F, S = decimate(s.vertices, s.faces, s.segment, 0.03)
    assert len(F) < len(s.faces) and F.max() < len(V)
    assert set(np.unique(S)) == set(range(7))


@pytest.mark.parametrize('heading_deg', [0.0, 100.0, 180.0, 250.0])
def test_initialization_finds_position_and_heading(scene, heading_deg):
    s, rig = scene
    h = math.radians(heading_deg)
    M_true = ss.root_pose(0.3, -0.25, h)
    sil = ss.render(rig, s, M_true, np.zeros(kin.N_JOINTS))
    tr = Tracker(rig, s, TrackerParams(first_iterations=15, scale=1.0))
    res = tr.track(sil, 0)
    heading = math.atan2(res.M_root[1, 0], res.M_root[0, 0])
    err = math.degrees(abs(math.remainder(heading - h, 2 * math.pi)))
    assert err < 5.0, tr.init_info
    assert np.linalg.norm(res.M_root[:2, 3] - M_true[:2, 3]) < 0.02
    assert np.abs(np.degrees(res.theta)).max() < 5.0


def test_initialize_without_refinement_reports_hull(scene):
    s, rig = scene
    sil = ss.render(rig, s, ss.root_pose(-0.4, 0.3, 2.0), np.zeros(kin.N_JOINTS))
    M, th, info = initialize(rig, s, sil)
    assert info['hull_points'] > 20
    assert np.linalg.norm(M[:2, 3] - (-0.4, 0.3)) < 0.05
    empty = {c.name: np.zeros((c.height, c.width), np.uint8) for c in rig.cameras}
    M, th, info = initialize(rig, s, empty)
    assert M is None


def _track(rig, s, n, params=None, corrupt=None, missing=None):
    M, th = ss.walk(n, fps=30.0)
    tr = Tracker(rig, s, params or TrackerParams(scale=1.0))
    out = []
    for i in range(n):
        sil = ss.render(rig, s, M[i], th[i])
        if corrupt and i in corrupt:
            rng = np.random.default_rng(i)
            sil['cam1'] = (rng.random(sil['cam1'].shape) < 0.3).astype(np.uint8) * 255
        if missing and i in missing:
            sil['cam2'] = None
        out.append(tr.track(sil, 1000 * i))
    return M, th, out, tr


def test_tracking_a_walk_follows_the_joints(scene):
    s, rig = scene
    M, th, out, tr = _track(rig, s, 24)
    est = np.array([r.theta for r in out])
    err = np.degrees(est - th)
    knees = err[:, [3, 8]]
    assert np.sqrt(np.mean(knees ** 2)) < 6.0
    assert np.sqrt(np.mean(err[:, [0, 5]] ** 2)) < 6.0
    pel = s.joints['pelvis']
    pos = np.array([r.M_root[:3, :3] @ pel + r.M_root[:3, 3] for r in out])
    true = np.array([m[:3, :3] @ pel + m[:3, 3] for m in M])
    assert np.sqrt(np.mean(np.sum((pos - true) ** 2, axis=1))) < 0.02
    lo, hi = tr.lower, tr.upper
    assert np.all(est >= lo - 1e-12) and np.all(est <= hi + 1e-12)
    priors = tr.predict_priors()
    assert set(priors) == set(rig.names) and all(p.any() for p in priors.values())


def test_garbage_and_missing_cameras_do_not_derail(scene):
    s, rig = scene
    M, th, out, _ = _track(rig, s, 20, corrupt={8, 9}, missing=set(range(12, 16)))
    assert 'cam1' in out[8].dropped and 'cam1' in out[9].dropped
    assert 'cam2' not in out[13].cameras and len(out[13].cameras) == 3
    est = np.array([r.theta for r in out])
    assert np.all(np.isfinite(est))
    assert np.sqrt(np.mean(np.degrees(est - th)[:, [3, 8]] ** 2)) < 7.0


def test_no_silhouette_is_a_defect_with_finite_pose(scene):
    s, rig = scene
    tr = Tracker(rig, s)
    res = tr.track({c.name: None for c in rig.cameras}, 5)
    assert res.outcome == OUTCOME_DEFECT and np.all(np.isfinite(res.M_root))
    assert tr.defects == 1
    res = tr.track({c.name: np.zeros((c.height, c.width), np.uint8) for c in rig.cameras}, 6)
    assert res.outcome in (OUTCOME_DEFECT, OUTCOME_FAILED) and res.reason


def test_predict_prior_is_the_model_silhouette(scene):
    s, rig = scene
    M, th = _pose()
    sil = ss.render(rig, s, M, th)
    for i, cam in enumerate(rig.cameras):
        prior = predict_prior(s, rig, i, M, th)
        assert prior.dtype == np.uint8 and prior.shape == (cam.height, cam.width)
        assert np.array_equal(prior > 0, sil[cam.name] > 0)


def test_skirt_is_tracked_through_the_cloth(scene):
    """Silhouettes of body + draped skirt: the cloth model beats fitting the body alone."""
    pytest.importorskip('clothmocap_tracker.draping')
    from clothmocap_tracker.draping import DrapingParams
    from clothmocap_tracker.prior import model_mesh
    _, rig = scene
    s = ss.make_subject('skirt')
    M, th = ss.walk(14, fps=30.0)
    sils = []
    for i in range(len(M)):
        V, F = model_mesh(s, M[i], th[i])
        garment = (V[len(s.vertices):], F[len(s.faces):] - len(s.vertices))
        sils.append(ss.render(rig, s, M[i], th[i], extra=garment))
    err = {}
    for cloth in (True, False):
        # The images show the plain kinematic drape (model_mesh): model that same garment.
        tr = Tracker(rig, s, TrackerParams(scale=1.0, use_cloth=cloth,
                                           draping=DrapingParams(hem_flare=0.0)))
        out = [tr.track(sil, i) for i, sil in enumerate(sils)]
        if cloth:
            assert all(r.cloth is not None and len(r.cloth.vertices) for r in out)
            assert out[-1].cloth.segment.max() < 7
        est = np.array([r.theta for r in out])
        err[cloth] = np.sqrt(np.mean(np.degrees(est - th)[:, [0, 3, 5, 8]] ** 2))
    assert err[True] < 6.0 and err[True] < err[False]


def _floor_discs(centres, radius, n=24):
    """Flat discs on the floor (z = 2 mm) around ``centres`` (k, 2): a contact shadow mesh."""
    ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    V, F = [], []
    for k, (x, y) in enumerate(centres):
        V.append(np.c_[np.r_[x, x + radius * np.cos(ang)], np.r_[y, y + radius * np.sin(ang)],
                       np.full(n + 1, 0.002)])
        o = k * (n + 1)
        F.append([(o, o + 1 + i, o + 1 + (i + 1) % n) for i in range(n)])
    return np.vstack(V), np.vstack(F)


def test_foot_weight_resists_a_contact_shadow(scene):
    """A shadow blob around the feet in every view bends the legs less with foot_sigma_px."""
    s, rig = scene
    M = ss.root_pose(0.1, -0.1, 0.5)
    th = np.zeros(kin.N_JOINTS)
    th[0], th[3], th[5], th[8] = 0.35, 0.5, 0.1, 0.2
    V = s.pose(M, th)
    feet = [V[s.segment == seg][:, :2].mean(axis=0) for seg in (kin.LEFT_FOOT, kin.RIGHT_FOOT)]
    views = {'clean': ss.render(rig, s, M, th),
             'shadow': ss.render(rig, s, M, th, extra=_floor_discs(feet, 0.2))}
    grown = [(views['shadow'][c] > 0).sum() - (views['clean'][c] > 0).sum() for c in rig.names]
    assert min(grown) > 200
    err = {}
    for name, sil in views.items():
        for sigma in (0.0, 6.0):
            # The ankle prior is gated by foot_sigma_px too: off, to see the weight alone.
            tr = Tracker(rig, s, TrackerParams(scale=1.0, foot_sigma_px=sigma, ankle_neutral=0.0))
            tr.reset(initial=(M, th))
            for i in range(4):
                res = tr.track(sil, 1000 * i)
            e = np.degrees(res.theta - th)[[0, 1, 2, 3, 5, 6, 7, 8]]   # hips and knees
            err[name, sigma] = np.sqrt(np.mean(e ** 2))
    assert err['clean', 6.0] < 0.5 and err['clean', 0.0] < 0.5
    assert err['shadow', 0.0] > 2.0            # the shadow does pull the legs
    assert err['shadow', 6.0] < 0.85 * err['shadow', 0.0]


def test_predicted_tilt_prior_holds_the_pelvis_while_a_thigh_lifts(scene):
    """Where the silhouettes' torso only echoes the prediction, a lifted thigh tilts the pelvis.

    The torso above the hips is drawn where the tracker predicted it (an ambiguous top that
    the shape prior holds); legs and hips are at the truth, the left thigh and knee lifting
    by 70 and 90 deg.  Without ``predicted_tilt_weight`` the solve shares the lift out as
    pelvis tilt plus both hips (the right hip, truly still, bends with the tilt).
    """
    from clothmocap_core.raster import silhouette
    s, rig = scene
    rest = s.pose(np.eye(4), np.zeros(kin.N_JOINTS))
    top = (s.segment == kin.PELVIS) & (rest[:, 2] > s.joints['left_hip'][2] + 0.03)
    torso = top[s.faces].all(axis=1)
    M = ss.root_pose(0.1, -0.1, 0.5)
    lift = np.clip((np.arange(16) - 4) / 8.0, 0.0, 1.0)
    th = np.zeros((16, kin.N_JOINTS))
    th[:, 0], th[:, 3] = math.radians(70) * lift, math.radians(90) * lift
    tilt, right_hip = {}, {}
    for weight in (0.0, 5e-3):
        tr = Tracker(rig, s, TrackerParams(scale=1.0, predicted_tilt_weight=weight))
        tr.reset(initial=(M, th[0]))
        tilts = []
        for i in range(len(th)):
            Mp, thp = tr._prediction() if tr.history else (M, th[0])
            V = np.concatenate([s.pose(M, th[i]), s.pose(Mp, thp)])
            F = np.concatenate([s.faces[~torso], s.faces[torso] + len(s.vertices)])
            res = tr.track({c.name: silhouette(c, V, F) for c in rig.cameras}, 1000 * i)
            tilts.append(math.degrees(math.acos(min(1.0, res.M_root[:3, 2] @ M[:3, 2]))))
        tilt[weight] = max(tilts)
        right_hip[weight] = abs(math.degrees(res.theta[5]))
    assert tilt[0.0] > 4.0 and right_hip[0.0] > 3.0     # the drift the prior is for
    assert tilt[5e-3] < 0.5 * tilt[0.0] and right_hip[5e-3] < 2.0


def test_knee_extension_prior_is_one_sided(scene):
    """``knee_extension_weight`` pulls a hyperextended knee toward 0 and leaves a bent one.

    Silhouettes drawn with both knees at -5 deg (the limit, where the knee-pulling standing
    start drifts to) or bent 30 deg, tracked from the true pose.
    """
    s, rig = scene
    M = ss.root_pose(0.1, -0.1, 0.5)
    knees = [kin.JOINT_NAMES.index(f'{side}_knee_flexion') for side in ('left', 'right')]
    hips = [kin.JOINT_NAMES.index(f'{side}_hip_flexion') for side in ('left', 'right')]
    est = {}
    for knee_deg in (-5.0, 30.0):
        th = np.zeros(kin.N_JOINTS)
        th[hips] = 0.2, 0.1
        th[knees] = math.radians(knee_deg)
        sil = ss.render(rig, s, M, th)
        for weight in (0.0, 1e-3):
            tr = Tracker(rig, s, TrackerParams(scale=1.0, knee_extension_weight=weight))
            tr.reset(initial=(M, th))
            for i in range(3):
                res = tr.track(sil, 1000 * i)
            est[knee_deg, weight] = np.degrees(res.theta[knees])
    assert np.allclose(est[-5.0, 0.0], -5.0, atol=0.3)
    assert (est[-5.0, 1e-3] > -5.0 + 1.0).all()          # pulled toward 0
    assert np.allclose(est[30.0, 0.0], 30.0, atol=1.5)
    assert np.allclose(est[30.0, 1e-3], est[30.0, 0.0], atol=1e-9)   # untouched


def test_lost_track_is_recovered_and_reported(scene):
    """A track thrown off (wrong place, heading turned) is re-initialized, not kept."""
    from clothmocap_tracker.tracker import OUTCOME_REINITIALIZED
    s, rig = scene
    M, th = ss.walk(12, fps=30.0)
    tr = Tracker(rig, s, TrackerParams(scale=1.0))
    out = []
    for i in range(len(M)):
        if i == 6:
            # Lose the track: the last estimate 0.4 m off and turned by 180 degrees.
            wrong = ss.root_pose(0.4, 0.3, math.pi) @ tr.history[-1][0]
            tr.history = [(wrong, tr.history[-1][1].copy())]
        out.append(tr.track(ss.render(rig, s, M[i], th[i]), i))
    assert out[6].outcome == OUTCOME_REINITIALIZED
    assert 'track lost' in out[6].reason and 're-initialized from' in out[6].reason
    pel = np.asarray(s.joints['pelvis'])
    for r, m in zip(out[6:], M[6:]):
        err = np.linalg.norm(r.M_root[:3, :3] @ pel + r.M_root[:3, 3] - m[:3, :3] @ pel
                             - m[:3, 3])
        assert err < 0.03
        yaw = np.degrees(np.linalg.norm(kin.log_rotation(r.M_root[:3, :3] @ m[:3, :3].T)))
        assert yaw < 8.0
    assert all(r.outcome != OUTCOME_REINITIALIZED for r in out[7:])


def test_box_like_silhouettes_do_not_initialize(scene):
    """Filled rectangles (a segmentation at its initial box) defer the standing start."""
    s, rig = scene
    tr = Tracker(rig, s, TrackerParams(scale=1.0))
    boxes = {}
    for c in rig.cameras:
        m = np.zeros((c.height, c.width), np.uint8)
        m[40:200, 100:220] = 255
        boxes[c.name] = m
    res = tr.track(boxes, 0)
    assert not tr.initialized and 'initialization deferred' in res.reason
    assert np.all(np.isfinite(res.M_root))
    M, th = ss.root_pose(0.1, 0.0, 0.5), np.zeros(kin.N_JOINTS)
    res = tr.track(ss.render(rig, s, M, th), 1)
    assert tr.initialized
    pel = np.asarray(s.joints['pelvis'])
    assert np.linalg.norm(res.M_root[:3, :3] @ pel + res.M_root[:3, 3]
                          - (M[:3, :3] @ pel + M[:3, 3])) < 0.03


def test_ankle_prior_holds_only_an_unseen_foot(scene):
    """``ankle_neutral`` brings an ankle the silhouettes do not show to 0, and leaves a seen one.

    Silhouettes drawn at ankles of 15 deg, tracked from ankles at 25 deg for three frames:
    with the feet cut off the silhouettes (a shoe the colour of the floor) the ankles stay
    wherever the legs' contours leave them, and only the prior brings them to 0; with the
    feet in view the prior, gated by how much of the feet the images lack where the last
    registration ended, is off.
    """
    s, rig = scene
    M = ss.root_pose(0.1, -0.1, 0.5)
    ankles = [kin.JOINT_NAMES.index(f'{side}_ankle_flexion') for side in ('left', 'right')]
    th = np.zeros(kin.N_JOINTS)
    th[ankles] = math.radians(15.0)
    start = th.copy()
    start[ankles] = math.radians(25.0)
    sil = ss.render(rig, s, M, th)
    # The same silhouettes without the feet's faces.
    on_feet = np.isin(s.segment, [kin.LEFT_FOOT, kin.RIGHT_FOOT])
    F = s.faces[~on_feet[s.faces].any(axis=1)]
    V = s.pose(M, th)
    feetless = {c.name: ss.silhouette(c, V, F) for c in rig.cameras}
    weight = TrackerParams().ankle_neutral
    assert weight > 0
    est = {}
    for feet in ('seen', 'cut'):
        for w in (0.0, weight):
            tr = Tracker(rig, s, TrackerParams(scale=1.0, ankle_neutral=w))
            tr.reset(initial=(M, start))
            for i in range(3):
                res = tr.track(sil if feet == 'seen' else feetless, 1000 * i)
            est[feet, w] = np.degrees(res.theta[ankles])
    assert (est['cut', 0.0] > 4.0).all()                # nothing pulls them toward 0
    assert (np.abs(est['cut', weight]) < 1.0).all()     # the prior does
    assert (est['seen', 0.0] > 8.0).all()
    assert np.allclose(est['seen', weight], est['seen', 0.0], atol=0.05)
