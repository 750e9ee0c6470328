"""Tests of the wind model of the kinematic cloth draping (paper section 3)."""

import os
import sys

import numpy as np
import pytest

from clothmocap_tracker.body import BodySurface
from clothmocap_tracker.draping import _tails, KinematicGarment, string_pivots
from clothmocap_tracker.wind import apply_wind, Wind, wind_samples

# The import mode is importlib (see pytest.ini): the synthetic body helper is imported by path.
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _cloth_body import make_subject, pose_transforms  # noqa: E402


@pytest.fixture(scope='module', params=['skirt', 'shorts'])
def draped(request):
    s = make_subject(request.param)
    body = BodySurface(s)
    g = KinematicGarment(s)
    T = pose_transforms(s)
    return s, body, g, T, g.drape(T, body)


@pytest.mark.parametrize('direction', [(1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0),
                                       (0.6, -0.8, 0.0)])
def test_wind_rotates_free_points_downwind(draped, direction):
    s, body, g, T, calm = draped
    wind = Wind(np.array(direction), 0.3)
    blown = apply_wind(calm, wind, body)
    d = blown.vertices - calm.vertices
    along = d @ wind.direction
    moved = np.linalg.norm(d, axis=1) > 1e-9
    assert moved.sum() > 50
    # Downwind: a rotation about a horizontal axis through a fixed point above.
    assert np.all(along[moved] > 0)
    # A string hanging straight down is lifted.
    piv = string_pivots(g.grid, calm.fixed)
    off = calm.vertices - calm.vertices[piv]
    hanging = moved & (np.hypot(off[:, 0], off[:, 1]) < 1e-6) & ~blown.fixed
    assert hanging.sum() > 10
    assert np.all(d[hanging, 2] > 0)
    # No sideways motion (the axis is perpendicular to the wind), except where a particle that
    # touched the body was pushed out along the surface normal.
    side = np.cross([0.0, 0.0, 1.0], wind.direction)
    np.testing.assert_allclose((d @ side)[~blown.fixed], 0.0, atol=1e-9)
    # The calm cloth and the fixed points stay.
    assert blown.calm is calm and blown.wind is wind
    assert np.all(blown.vertices[calm.fixed] == calm.vertices[calm.fixed])


def test_wind_force_is_the_rotation_angle(draped):
    s, body, g, T, calm = draped
    wind = Wind(np.array([1.0, 0.0, 0.0]), 0.25)
    blown = apply_wind(calm, wind, body)
    piv = string_pivots(g.grid, calm.fixed)
    # On strings that did not touch the body the particles of the tail (below the lowest
    # fixed point; those between two fixed points stay) turned by the wind force about it.
    S = g.grid.strings
    touched = ((blown.fixed & ~calm.fixed)[S] & (S >= 0)).any(axis=1)
    untouched = np.zeros(len(piv), dtype=bool)
    rows = S[~touched]
    untouched[rows[rows >= 0]] = True
    tails = _tails(g.grid, calm.fixed)
    free = untouched & tails
    # Fixed points and particles held between two of them do not move.
    assert np.all(blown.vertices[~tails] == calm.vertices[~tails])
    assert free.sum() > 20
    a = calm.vertices[free] - calm.vertices[piv[free]]
    b = blown.vertices[free] - blown.vertices[piv[free]]
    side = np.cross([0.0, 0.0, 1.0], wind.direction)
    a -= np.outer(a @ side, side)
    b -= np.outer(b @ side, side)
    arm = np.linalg.norm(a, axis=1) > 0.01
    assert arm.sum() > 20
    a, b = a[arm], b[arm]
    cos = np.einsum('ij,ij->i', a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    np.testing.assert_allclose(np.arccos(np.clip(cos, -1, 1)), wind.force, atol=1e-6)


def test_wind_stops_at_the_body(draped):
    s, body, g, T, calm = draped
    # A strong wind from behind blows the back of the cloth onto the legs.
    blown = apply_wind(calm, Wind(np.array([1.0, 0.0, 0.0]), 1.2), body)
    sd = body.signed_distance(blown.vertices)
    assert sd[~g.grid.top].min() > 0.0
    new_contacts = blown.fixed & ~calm.fixed
    assert new_contacts.sum() > 5
    assert sd[new_contacts].max() < g.params.contact_threshold + 1e-6
    # Without the body in the way the same particles would have gone further.
    piv = string_pivots(g.grid, calm.fixed)
    turned = np.linalg.norm(blown.vertices - calm.vertices, axis=1)
    reach = 2 * np.sin(0.6) * np.linalg.norm(calm.vertices - calm.vertices[piv], axis=1)
    stopped = new_contacts & (reach > 0.05)
    assert np.all(turned[stopped] < reach[stopped] - 1e-3)


def test_calm_and_drape_with_wind(draped):
    s, body, g, T, calm = draped
    assert apply_wind(calm, None, body) is calm
    assert apply_wind(calm, Wind(np.array([1.0, 0.0, 0.0]), 0.0), body) is calm
    wind = Wind(np.array([0.0, -1.0, 0.0]), 0.2)
    st = g.drape(T, body, wind=wind)
    np.testing.assert_allclose(st.vertices, apply_wind(calm, wind, body).vertices)
    # A warm start continues from the calm cloth, not from the blown one.
    warm = g.drape(T, body, previous=st)
    again = g.drape(T, body, previous=calm)
    np.testing.assert_allclose(warm.vertices, again.vertices)


def test_wind_samples_and_validation():
    cands = wind_samples(8, (0.1, 0.2))
    assert len(cands) == 17 and cands[0].force == 0.0
    for w in cands:
        assert abs(np.linalg.norm(w.direction) - 1.0) < 1e-12 and w.direction[2] == 0.0
    dirs = np.array([w.direction for w in cands[1::2]])
    assert len(np.unique(np.round(dirs, 6), axis=0)) == 8
    w = Wind([2.0, 0.0, 1.0], 0.1)
    np.testing.assert_allclose(w.direction, [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match='direction'):
        Wind([0.0, 0.0, 1.0], 0.1)
    with pytest.raises(ValueError, match='force'):
        Wind([1.0, 0.0, 0.0], 2.0)
