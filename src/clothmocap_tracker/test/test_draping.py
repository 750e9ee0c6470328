"""Tests of the body distance and the kinematic cloth draping (paper section 3)."""

import os
import sys

import numpy as np
import pytest

from clothmocap_core import kinematics as kin
from clothmocap_tracker.body import BodySurface
from clothmocap_tracker.draping import ClothState, DrapingParams, KinematicGarment, \
    string_pivots

# The import mode is importlib (see pytest.ini): the synthetic body helper is imported by path.
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _cloth_body import make_subject, pose_transforms  # noqa: E402


@pytest.fixture(scope='module')
def skirt():
    s = make_subject('skirt')
    return s, BodySurface(s), KinematicGarment(s)


@pytest.fixture(scope='module')
def shorts():
    s = make_subject('shorts')
    return s, BodySurface(s), KinematicGarment(s)


def _edge_ratio(state):
    g = state.rest_grid
    E = g.edges
    L = np.linalg.norm(state.vertices[E[:, 1]] - state.vertices[E[:, 0]], axis=1)
    return L / g.rest_length, g.n_ring_edges


# ----------------------------------------------------------------------------- body surface
def test_body_distance_matches_exact_mesh_distance(skirt):
    trimesh = pytest.importorskip('trimesh')
    s, body, _ = skirt
    body.update(pose_transforms(s))
    rng = np.random.default_rng(1)
    P = rng.uniform([-0.3, -0.3, 0.4], [0.3, 0.3, 1.15], (6000, 3))
    d = body.signed_distance(P)
    P = P[np.abs(d) < 0.03][:1500]
    mesh = trimesh.Trimesh(s.vertices, s.faces, process=False)
    exact = np.min([-trimesh.proximity.signed_distance(part, P)
                    for part in mesh.split(only_watertight=False)], axis=0)
    near = np.abs(exact) < 0.02
    err = np.abs(body.signed_distance(P) - exact)[near]
    assert near.sum() > 300
    assert err.max() < 0.003 and err.mean() < 0.001


def test_body_moves_with_segments(skirt):
    s, body, _ = skirt
    body.update(pose_transforms(s))
    # Points around the left thigh, below the pelvis.
    # Points around the outer half of the left thigh (nearer to it than to the right one).
    phi = np.linspace(-0.5 * np.pi, 0.5 * np.pi, 16) + 0.5 * np.pi
    X = np.stack([0.085 * np.cos(phi), 0.09 + 0.085 * np.sin(phi), np.full(16, 0.62)],
                 axis=1)
    d_rest = body.signed_distance(X)
    T = pose_transforms(s, left_hip_flexion=60, left_hip_abduction=10)
    body.update(T)
    Xp = kin.transform_points(T[kin.LEFT_THIGH], X)
    np.testing.assert_allclose(body.signed_distance(Xp), d_rest, atol=1e-4)
    pts, nrm, seg = body.closest(Xp)
    assert np.all(seg == kin.LEFT_THIGH)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-6)
    assert np.abs(body.signed_distance(pts)).max() < 0.002
    # The normal points from the surface to the outside point.
    assert np.all(np.einsum('ij,ij->i', Xp - pts, nrm) > 0)


def test_body_update_rejects_bad_shape(skirt):
    with pytest.raises(ValueError, match='T'):
        skirt[1].update(np.eye(4))


# ------------------------------------------------------------------------------ the grid
def test_skirt_grid_and_outward_faces(skirt):
    s, _, g = skirt
    p = DrapingParams()
    assert g.garment_type == 'skirt'
    assert g.grid.n_particles == p.rings * p.columns
    st = g.rest_state(pose_transforms(s))
    V, F = st.vertices, st.faces
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    c = V[F].mean(axis=1)
    radial = c - np.array([0.0, 0.0, 0.0])
    radial[:, 2] = 0.0
    assert np.all(np.einsum('ij,ij->i', n, radial) > 0)
    # Every particle is on some triangle and the hem hangs length below the waistband.
    assert len(np.unique(F)) == len(V)
    np.testing.assert_allclose(V[:, 2].max() - V[:, 2].min(), s.garment.length, atol=1e-9)


def test_shorts_grid_has_pelvis_part_and_two_legs(shorts):
    s, _, g = shorts
    names = [b.name for b in g.grid.blocks]
    assert names == ['pelvis', 'left_leg', 'right_leg']
    assert [b.segment for b in g.grid.blocks] == [kin.PELVIS, kin.LEFT_THIGH, kin.RIGHT_THIGH]
    st = g.rest_state(pose_transforms(s))
    leg = g.grid.blocks[1]
    opening = st.vertices[leg.index(leg.rings - 1, 0):leg.index(leg.rings - 1, 0) + leg.columns]
    per = np.linalg.norm(opening - np.roll(opening, 1, axis=0), axis=1).sum()
    np.testing.assert_allclose(per, s.garment.hem_circumference, rtol=0.01)
    np.testing.assert_allclose(opening[:, 2], s.garment.waist_height - s.garment.length,
                               atol=1e-6)


def test_no_garment_and_bad_measures():
    s = make_subject('none')
    g = KinematicGarment(s)
    assert g.garment_type == 'none' and g.grid.n_particles == 0
    st = g.drape(pose_transforms(s), BodySurface(s))
    assert st.vertices.shape == (0, 3) and st.faces.shape == (0, 3)
    with pytest.raises(ValueError, match='garment.length'):
        KinematicGarment(make_subject('skirt', length=-0.1))
    with pytest.raises(ValueError, match='thickness'):
        DrapingParams(thickness=0.02, contact_threshold=0.01)


# ------------------------------------------------------------------------------ draping
def test_initial_state_is_lowered_from_the_waistband(skirt):
    s, _, g = skirt
    st = g.initial_state(pose_transforms(s))
    assert np.all(st.fixed == g.grid.top)
    # Strings stick out horizontally at waistband height.
    np.testing.assert_allclose(st.vertices[:, 2], s.garment.waist_height, atol=1e-9)


@pytest.mark.parametrize('pose, strict', [({}, True),
                                          ({'left_hip_flexion': 30, 'right_hip_flexion': -15},
                                           False)])
def test_drape_keeps_fixed_points_on_body_and_grid_spacing(skirt, pose, strict):
    s, body, g = skirt
    p = g.params
    T = pose_transforms(s, **pose)
    st = g.drape(T, body)
    assert isinstance(st, ClothState)
    sd = body.signed_distance(st.vertices)
    free_or_contact = ~g.grid.top
    contact = st.fixed & free_or_contact
    assert contact.sum() > 100
    # Fixed points lie on the body: within the contact threshold, not inside.
    assert sd[contact].max() < p.contact_threshold + 1e-6
    assert sd[free_or_contact].min() > 0.0
    # Free particles do not touch the body.
    assert np.all(sd[~st.fixed] > p.thickness - 1e-3)
    ratio, nr = _edge_ratio(st)
    E = g.grid.edges
    has_free = ~(st.fixed[E[:, 0]] & st.fixed[E[:, 1]])
    limit = 1.0 + p.stretch_tolerance + 0.01
    if strict:
        # Rotations keep the strings; re-constraining keeps the rings within the tolerance.
        assert ratio[nr:].max() < limit
        assert ratio[:nr][has_free[:nr]].max() < limit
    else:
        # A thigh lifting the front cannot always be spanned within the tolerance: the
        # re-constraining leaves only a few edges stretched, none far.
        unconstrained = g.drape(T, body, iterations=p.iterations)
        g.params.reconstrain_sweeps, sweeps = 0, g.params.reconstrain_sweeps
        try:
            raw = g.drape(T, body)
        finally:
            g.params.reconstrain_sweeps = sweeps
        np.testing.assert_allclose(unconstrained.vertices, st.vertices)
        raw_ratio, _ = _edge_ratio(raw)
        over = (ratio > limit) & has_free
        assert over.mean() < 0.05
        assert over.sum() < 0.5 * ((raw_ratio > limit) & has_free).sum()
        assert ratio[has_free].max() < 1.35


def test_rest_drape_hangs_from_the_hips(skirt):
    s, body, g = skirt
    st = g.drape(pose_transforms(s), body)
    b = g.grid.blocks[0]
    hem = st.vertices[b.index(b.rings - 1, 0):]
    # The hem hangs a string length below the waistband (slightly less: the hips bulge).
    assert np.all(hem[:, 2] < s.garment.waist_height - 0.9 * s.garment.length)
    # Below its lowest fixed point each string hangs vertically.
    piv = string_pivots(g.grid, st.fixed)
    free = ~st.fixed
    off = st.vertices[free] - st.vertices[piv[free]]
    assert np.hypot(off[:, 0], off[:, 1]).max() < 0.01
    # Every string touches the body below the waistband (on the hips), then hangs.
    S = g.grid.strings
    assert np.all(st.fixed[S[:, 1:]].any(axis=1))
    assert not np.any(st.fixed[S[:, -1]])


def test_flexed_hip_lifts_the_front_and_stays_outside_the_thigh(skirt):
    s, body, g = skirt
    rest = g.drape(pose_transforms(s), body)
    T = pose_transforms(s, left_hip_flexion=60)
    st = g.drape(T, body)
    b = g.grid.blocks[0]
    hem0 = rest.vertices[b.index(b.rings - 1, 0):]
    hem = st.vertices[b.index(b.rings - 1, 0):]
    front_left = (hem0[:, 0] > 0.05) & (hem0[:, 1] > 0.0)
    assert hem[front_left, 2].max() > hem0[:, 2].max() + 0.1
    assert hem[front_left, 0].max() > 0.25
    # Nothing inside the body; particles near the thigh are outside it.
    sd = body.signed_distance(st.vertices)
    assert sd[~g.grid.top].min() > 0.0
    _, _, seg = body.closest(st.vertices)
    on_thigh = st.fixed & (seg == kin.LEFT_THIGH)
    assert on_thigh.sum() > 10
    assert np.all(st.segment[on_thigh] == kin.LEFT_THIGH)
    # Particles hanging from the thigh move with it.
    hanging = (~st.fixed) & (st.segment == kin.LEFT_THIGH)
    assert hanging.sum() > 0


def test_warm_start_matches_cold_drape(skirt):
    s, body, g = skirt
    T0 = pose_transforms(s, left_hip_flexion=20)
    T1 = pose_transforms(s, left_hip_flexion=24)
    cold0 = g.drape(T0, body)
    same = g.drape(T0, body, previous=cold0)
    assert np.abs(same.vertices - cold0.vertices).max() < 0.01
    warm1 = g.drape(T1, body, previous=cold0)
    cold1 = g.drape(T1, body)
    dev = np.linalg.norm(warm1.vertices - cold1.vertices, axis=1)
    assert dev.mean() < 0.01 and np.percentile(dev, 95) < 0.03


def test_warm_start_stays_valid_when_the_thigh_drops(skirt):
    s, body, g = skirt
    p = g.params
    st = g.drape(pose_transforms(s, left_hip_flexion=40), body)
    for deg in (32, 24, 16, 8, 0, 0, 0):
        st = g.drape(pose_transforms(s, left_hip_flexion=deg), body, previous=st)
    sd = body.signed_distance(st.vertices)
    assert sd[~g.grid.top].min() > 0.0
    assert sd[st.fixed & ~g.grid.top].max() < p.contact_threshold + 1e-6
    # Continuing keeps some memory of the lifted front (cloth left lying on the thigh), so
    # it stays near, not at, the cold drape of the rest pose.
    cold = g.drape(pose_transforms(s), body)
    dev = np.linalg.norm(st.vertices - cold.vertices, axis=1)
    assert dev.mean() < 0.03


def test_carry_moves_particles_with_their_segment(skirt):
    s, body, g = skirt
    T0 = pose_transforms(s, left_hip_flexion=30)
    st = g.drape(T0, body)
    M = kin.pose_from_rt(kin.rodrigues([0, 0, 1], 0.3), [0.1, -0.2, 0.05])
    T1 = np.einsum('ij,sjk->sik', M, T0)
    moved = g.carry(st, T0, T1, hang=False)
    np.testing.assert_allclose(moved.vertices, kin.transform_points(M, st.vertices),
                               atol=1e-12)
    assert moved.transforms is not st.transforms
    # A whole-body motion leaves a warm drape where it was, relative to the body.
    warm = g.drape(T1, body, previous=st)
    dev = np.linalg.norm(warm.vertices - moved.vertices, axis=1)
    assert dev.mean() < 0.003 and dev.max() < 0.02
    # Hanging tails keep their world offset to the fixed point they hang from; the rest moves
    # rigidly.
    hung = g.carry(st, T0, T1)
    piv = string_pivots(g.grid, st.fixed)
    tail = ~st.fixed & (np.abs(hung.vertices - moved.vertices).max(axis=1) > 1e-9)
    assert tail.sum() > 100
    np.testing.assert_allclose(hung.vertices[tail] - hung.vertices[piv[tail]],
                               st.vertices[tail] - st.vertices[piv[tail]], atol=1e-12)
    np.testing.assert_allclose(hung.vertices[st.fixed], moved.vertices[st.fixed], atol=1e-12)


def test_shorts_follow_the_legs(shorts):
    s, body, g = shorts
    T = pose_transforms(s, left_hip_flexion=60)
    st = g.drape(T, body)
    sd = body.signed_distance(st.vertices)
    assert sd[~g.grid.top].min() > 0.0
    leg = g.grid.blocks[1]
    idx = np.arange(leg.start, leg.start + leg.size)
    knee = kin.transform_points(T[kin.LEFT_THIGH], s.joints['left_knee'][None])[0]
    hip = s.joints['left_hip']
    # The leg's particles lie forward of the hip, towards the flexed knee.
    assert st.vertices[idx, 0].mean() > hip[0] + 0.05
    assert knee[0] > 0.3
    assert np.all(st.segment[idx][g.grid.top[idx]] == kin.LEFT_THIGH)
    ratio, nr = _edge_ratio(g.drape(pose_transforms(s), body))
    assert ratio[nr:].max() < 1.0 + g.params.stretch_tolerance + 0.01


def test_hem_flare_widens_the_hem_to_its_measure(skirt):
    """With ``hem_flare`` the hanging tails swing out until the hem has its measured length."""
    from clothmocap_tracker.draping import DrapingParams
    s, body, g = skirt
    T = pose_transforms(s)
    plain = g.drape(T, body)
    flared_g = KinematicGarment(s, DrapingParams(hem_flare=1.0))
    flared = flared_g.drape(T, body)
    b = g.grid.blocks[0]

    def hem_perimeter(st):
        ring = st.vertices[b.index(b.rings - 1, 0):b.index(b.rings - 1, 0) + b.columns]
        return np.sum(np.linalg.norm(ring - np.roll(ring, 1, axis=0), axis=1))

    target = s.garment.hem_circumference
    assert hem_perimeter(plain) < 0.95 * target
    assert abs(hem_perimeter(flared) - target) < 0.05 * target
    # Fixed points and string lengths stay; nothing enters the body.
    assert np.array_equal(flared.fixed, plain.fixed)
    np.testing.assert_allclose(flared.vertices[plain.fixed], plain.vertices[plain.fixed])
    e = g.grid.edges[g.grid.n_ring_edges:]
    np.testing.assert_allclose(np.linalg.norm(flared.vertices[e[:, 1]] - flared.vertices[e[:, 0]],
                                              axis=1),
                               np.linalg.norm(plain.vertices[e[:, 1]] - plain.vertices[e[:, 0]],
                                              axis=1), atol=1e-9)
    assert body.signed_distance(flared.vertices).min() > 0.0
