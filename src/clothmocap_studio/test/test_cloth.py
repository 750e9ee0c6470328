"""The physically simulated garments."""

import numpy as np
import pytest

from clothmocap_core import kinematics as kin
from clothmocap_studio import body, cloth, motions


@pytest.fixture(scope='module', params=['skirt', 'shorts'])
def sim_run(request):
    s = body.parametric_body()
    s.garment = body.garment_for(s, request.param)
    sim = cloth.GarmentSim(s, seed=4)
    th, M = motions.generate_motion('knee_pulling', 60, 25, s, seed=4)
    X0 = sim.reset(M[0], th[0])
    xs = [X0]
    for f in range(1, 60):
        xs.append(sim.step(M[f], th[f], 0.04, f / 25))
    return s, sim, th, M, np.array(xs)


def test_finite_and_attached(sim_run):
    s, sim, th, M, xs = sim_run
    assert np.all(np.isfinite(xs))
    T = s.transforms(M[-1], th[-1])
    band = kin.transform_points(T[kin.PELVIS], sim.pin_rest)
    np.testing.assert_allclose(xs[-1][sim.pin_idx], band, atol=1e-9)


def test_garment_hangs_and_moves(sim_run):
    s, sim, th, M, xs = sim_run
    g = s.garment
    z_low = xs[0][:, 2].min() - M[0, 2, 3]
    assert g.waist_height - g.length - 0.08 < z_low < g.waist_height - 0.6 * g.length
    free = ~sim.mesh.pinned
    # the garment responds to the knee pulling: the particles move relative to the pelvis
    rel = [kin.transform_points(np.linalg.inv(M[i]), xs[i][free]) for i in (0, 45)]
    assert np.abs(rel[1] - rel[0]).max() > 0.05


def test_little_stretch_and_penetration(sim_run):
    s, sim, th, M, xs = sim_run
    # a raised knee (hip flexion 85 deg) stretches the garment, as in the paper's knee pulling
    # (99th percentile of the structural edges; the shorts are tight on a flexed hip)
    assert sim.stretch() < (0.2 if s.garment.type == 'skirt' else 0.6)
    T = s.transforms(M[-1], th[-1])
    C = kin.transform_points(T, sim.spheres, sim.sph_seg)
    d = np.linalg.norm(xs[-1][:, None, :] - C[None], axis=2) - sim.radii[None]
    inside = np.mean(d.min(axis=1) < -0.01)
    assert inside < 0.03


def test_wind_changes_the_drape():
    s = body.parametric_body()
    s.garment = body.garment_for(s, 'skirt')
    th, M = motions.generate_motion('standing', 30, 25, s, seed=1)
    out = []
    for wind in (0.0, 2.5):
        p = cloth.ClothParams.for_garment('skirt', {'wind_speed': wind})
        sim = cloth.GarmentSim(s, p, seed=1)
        sim.reset(M[0], th[0])
        for f in range(1, 30):
            x = sim.step(M[f], th[f], 0.04, f / 25)
        out.append(x)
    assert np.abs(out[1] - out[0]).max() > 0.03


def test_collision_spheres_cover_the_legs():
    s = body.parametric_body()
    C, R, S = cloth.fit_collision_spheres(s)
    for seg in range(7):
        assert np.sum(S == seg) >= 2
    # the spheres stay inside the body's extent
    assert np.all(np.abs(C[:, 1]) + R < np.abs(s.vertices[:, 1]).max() + 0.015)
