"""The in-frame Fig. 5 loop: re-segmenting with the current estimate corrects lagging silhouettes."""

import numpy as np

from clothmocap_core import kinematics as kin
from clothmocap_tracker import synthetic_scene as ss
from clothmocap_tracker.inframe import InFrameLoop
from clothmocap_tracker.tracker import Tracker, TrackerParams


def _images(rig, masks, rng):
    """Colour images of the silhouettes: a red person on a textured grey-green background."""
    out = {}
    for cam in rig.cameras:
        h, w = cam.height, cam.width
        tiles = rng.integers(60, 200, size=(h // 8 + 1, w // 8 + 1, 3))
        bg = np.kron(tiles, np.ones((8, 8, 1)))[:h, :w] * np.array([0.6, 1.0, 0.7])
        img = np.where(masks[cam.name][..., None] > 0, np.array([210.0, 50.0, 40.0]), bg)
        out[cam.name] = np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)
    return out


def _lagging(masks, dx):
    """The first round's silhouettes: the truth shifted sideways (a prior that lags)."""
    return {n: np.roll(m, dx, axis=1) for n, m in masks.items()}


def _run(rounds, rig, subject, frames, workers=2, poses=None, processes=0, kill_after=None):
    tr = Tracker(rig, subject, TrackerParams(scale=1.0, use_cloth=False))
    M0, th0 = frames[0][0], frames[0][1]
    tr.reset(initial=(M0, th0))
    loop = InFrameLoop(tr, rounds=rounds, workers=workers, processes=processes)
    assert (loop._procs is not None) == (processes > 0), loop.process_error
    rng = np.random.default_rng(3)
    errs = []
    for k, (M, th) in enumerate(frames):
        if k == kill_after:
            loop._procs.workers[0].proc.kill()
        truth = ss.render(rig, subject, M, th)
        res = loop.track(_lagging(truth, 0 if k == 0 else 7), k * 40_000_000,
                         images=_images(rig, truth, rng))
        assert res.frame_index == k and tr.frame_index == k + 1
        if poses is not None:
            poses.append((res.M_root.copy(), res.theta.copy()))
        pel = subject.joints['pelvis']
        errs.append(np.linalg.norm((res.M_root[:3, :3] @ pel + res.M_root[:3, 3])
                                   - (M[:3, :3] @ pel + M[:3, 3])))
    if kill_after is not None:
        assert loop._procs is None and 'ended' in loop.process_error
    loop.close()
    return np.array(errs), tr


def test_refinement_rounds_correct_lagging_silhouettes():
    subject = ss.make_subject()
    rig = ss.make_rig(width=320, height=240, focal=310.0)
    M, th = ss.walk(6)
    frames = list(zip(M, th))
    plain, _ = _run(0, rig, subject, frames)
    refined, tr = _run(2, rig, subject, frames)
    # One update of the track per frame, whatever the rounds.
    assert len(tr.history) <= 3 and tr.frame_index == len(frames)
    # The 7 px lag (about 8 cm at 3.6 m) pulls the plain pass off; the rounds recover the pose.
    assert plain[1:].mean() > 0.03
    assert refined[1:].mean() < 0.5 * plain[1:].mean()


def _walk_scene(n):
    """(subject, rig, frames) of ``n`` frames of the synthetic walk."""
    M, th = ss.walk(n)
    return ss.make_subject(), ss.make_rig(width=320, height=240, focal=310.0), list(zip(M, th))


def test_refinement_threads_do_not_change_the_estimates():
    subject, rig, frames = _walk_scene(4)
    serial, threaded = [], []
    _run(2, rig, subject, frames, workers=1, poses=serial)
    _run(2, rig, subject, frames, workers=3, poses=threaded)
    for (Ma, tha), (Mb, thb) in zip(serial, threaded):
        np.testing.assert_array_equal(Ma, Mb)
        np.testing.assert_array_equal(tha, thb)


def test_refinement_processes_do_not_change_the_estimates():
    subject, rig, frames = _walk_scene(4)
    here, there = [], []
    _run(2, rig, subject, frames, workers=2, poses=here)
    _run(2, rig, subject, frames, workers=2, poses=there, processes=2)
    assert len(there) == len(frames)
    for (Ma, tha), (Mb, thb) in zip(here, there):
        np.testing.assert_array_equal(Ma, Mb)
        np.testing.assert_array_equal(tha, thb)


def test_a_dead_refinement_process_is_replaced_by_segmenting_here():
    subject, rig, frames = _walk_scene(4)
    errs, tr = _run(2, rig, subject, frames, processes=2, kill_after=2)
    # Every frame tracked; the frames after the loss with fresh (cold) segmenters.
    assert tr.frame_index == len(frames) and np.all(np.isfinite(errs))


def _trial_params_seen(garment='none', **loop_options):
    """Return (passes, wind_samples) of every registration of 3 frames through the loop."""
    subject = ss.make_subject(garment)
    rig = ss.make_rig(width=320, height=240, focal=310.0)
    M, th = ss.walk(3)
    tr = Tracker(rig, subject, TrackerParams(scale=1.0, use_cloth=garment != 'none',
                                             passes=2))
    tr.reset(initial=(M[0], th[0]))
    params = tr.params
    seen = []
    track = tr.track

    def recording(*args, **kwargs):
        res = track(*args, **kwargs)
        p = kwargs.get('params') or tr.params
        seen.append((p.passes, p.wind_samples))
        return res
    tr.track = recording
    loop_options.setdefault('skip_fraction', 0.0)   # every round registers new masks
    loop = InFrameLoop(tr, rounds=2, workers=1, **loop_options)
    rng = np.random.default_rng(5)
    for k in range(3):
        truth = ss.render(rig, subject, M[k], th[k])
        loop.track(truth, k * 40_000_000, images=_images(rig, truth, rng))
    assert tr.params is params
    return seen


def test_trial_registrations_use_trial_passes():
    # The first frame starts the track (a plain pass); then per frame two trial registrations
    # with one pass (the default) and the frame's own with the tracker's two.
    w = TrackerParams().wind_samples
    assert InFrameLoop.TRIAL_PASSES == 1
    assert _trial_params_seen(trial_wind=True) == [(2, w)] + [(1, w), (1, w), (2, w)] * 2
    assert _trial_params_seen(trial_passes=None, trial_wind=True) == [(2, w)] * 7
    assert _trial_params_seen(trial_passes=0, trial_wind=True) == [(2, w)] * 7
    # A trial may become the frame's result once steady: it runs the tracker's passes then.
    assert _trial_params_seen(trial_wind=True, steady_deg=1e-6) == [(2, w)] * 7


def test_trial_registrations_keep_the_wind_unless_trial_wind():
    # Without trial_wind only the frame's own registration searches the wind.
    w = TrackerParams().wind_samples
    assert w > 0
    full = {'trial_passes': None}
    assert _trial_params_seen('skirt', trial_wind=False, **full) == [(2, w)] + [
        (2, 0), (2, 0), (2, w)] * 2
    assert _trial_params_seen('skirt', trial_wind=True, **full) == [(2, w)] * 7
    # A trial may become the frame's result once steady: it searches the wind then.
    assert _trial_params_seen('skirt', trial_wind=False, steady_deg=1e-6) == [(2, w)] * 7
    # Without a garment there is no wind: the trials are the tracker's own registrations.
    assert _trial_params_seen(trial_wind=False, **full) == [(2, w)] * 7
    # With the default one-pass trials.
    assert _trial_params_seen('skirt', trial_wind=False) == [(2, w)] + [
        (1, 0), (1, 0), (2, w)] * 2


def test_rounds_stop_once_steady():
    subject = ss.make_subject()
    rig = ss.make_rig(width=320, height=240, focal=310.0)
    M, th = ss.walk(4)

    def run(steady_deg, lag):
        tr = Tracker(rig, subject, TrackerParams(scale=1.0, use_cloth=False))
        tr.reset(initial=(M[0], th[0]))
        loop = InFrameLoop(tr, rounds=2, workers=1, steady_deg=steady_deg, steady_mm=20.0)
        rng = np.random.default_rng(7)
        for k in range(4):
            truth = ss.render(rig, subject, M[k], th[k])
            res = loop.track(_lagging(truth, 0 if k == 0 else lag), k * 40_000_000,
                             images=_images(rig, truth, rng))
            assert tr.frame_index == k + 1 and np.isfinite(res.theta).all()
        return list(loop.rounds_done)
    # Silhouettes that already agree with the model: the second round's registration does
    # not move it, and it is the frame's result (2 registrations instead of 3).
    assert run(5.0, 0) == [2, 2, 2]
    # Off, or a lag the rounds still correct: every round.
    assert run(0.0, 0) == [3, 3, 3]
    assert run(1e-6, 7) == [3, 3, 3]


def _leg_scene(**loop_options):
    """A tracker and loop that followed a still subject for five frames (a static camera)."""
    subject = ss.make_subject()
    rig = ss.make_rig(width=320, height=240, focal=310.0)
    M0, th0 = ss.root_pose(0.1, 0.0, 0.3), np.zeros(kin.N_JOINTS)
    tr = Tracker(rig, subject, TrackerParams(scale=1.0, use_cloth=False))
    tr.reset(initial=(M0, th0))
    loop = InFrameLoop(tr, rounds=2, **loop_options)
    still = ss.render(rig, subject, M0, th0)
    for k in range(5):
        res = loop.track(still, k * 40_000_000, images=_studio(rig, still))
        assert k == 0 or res.cameras == rig.names     # every refined silhouette usable
    return rig, subject, tr, loop, M0, th0, still


def _studio(rig, masks):
    """:func:`_images` on the same background every frame (one static camera each)."""
    return _images(rig, masks, np.random.default_rng(3))


def _lifted(rig, subject, M0, th0, still):
    """The right knee pulled up faster than the prior: truth, and silhouettes that show the
    lifted leg and keep the shank where the model still is (held by the lagging prior)."""
    hip = kin.JOINT_NAMES.index('right_hip_flexion')
    knee = kin.JOINT_NAMES.index('right_knee_flexion')
    lift = th0.copy()
    lift[hip], lift[knee] = np.radians(50.0), np.radians(70.0)
    truth = ss.render(rig, subject, M0, lift)
    return lift, hip, knee, truth, {n: np.maximum(still[n], truth[n]) for n in still}


def test_leg_search_lifts_the_leg_the_silhouettes_left_behind():
    rig, subject, tr, loop, M0, th0, still = _leg_scene()
    lift, hip, knee, truth, ghost = _lifted(rig, subject, M0, th0, still)
    images = _studio(rig, truth)
    state = tr.state()
    res = tr.track(ghost, 5 * 40_000_000)
    assert np.degrees(abs(res.theta[knee] - lift[knee])) > 40.0     # the stuck minimum
    after = tr.state()
    found = loop._leg_search(res, ghost, loop.data_term_maps(images), state,
                             loop.trial_params())
    assert found is not None
    better, label = found
    assert label.startswith('right hip +')
    assert np.degrees(abs(better.theta[hip] - lift[hip])) < 12.0
    assert np.degrees(abs(better.theta[knee] - lift[knee])) < 12.0
    # The tracker is left as after the frame's registration.
    assert tr.frame_index == after['frame_index']
    assert np.array_equal(tr.history[-1][1], after['history'][-1][1])


def test_leg_search_keeps_a_fit_that_explains_the_images():
    rig, subject, tr, loop, M0, th0, still = _leg_scene()
    state = tr.state()
    res = tr.track(still, 5 * 40_000_000)
    n = len(loop.unexplained)
    maps = loop.data_term_maps(_studio(rig, still))
    assert len(maps) == len(rig.cameras)
    assert loop._leg_search(res, still, maps, state, loop.trial_params()) is None
    assert len(loop.unexplained) == min(n + 1, loop.unexplained.maxlen)
    # Switched off, the loop never searches.
    off = InFrameLoop(tr, rounds=2, leg_search=False)
    tr.restore(state)
    off.track(still, 5 * 40_000_000, images=_studio(rig, still))
    assert not off.leg_replaced and not off.unexplained
    assert off.leg_counts == {'searched': 0, 'replaced': 0}


def test_the_frame_is_registered_from_the_leg_the_images_show():
    # Through InFrameLoop.track (the data terms on the worker thread): the later rounds and the
    # frame's own registration start from the hypothesis, and the status says so.
    finals = {}
    for on in (True, False):
        rig, subject, tr, loop, M0, th0, still = _leg_scene(leg_search=on, workers=2)
        lift, hip, knee, truth, ghost = _lifted(rig, subject, M0, th0, still)
        res = loop.track(ghost, 5 * 40_000_000, images=_studio(rig, truth))
        loop.close()
        finals[on] = np.degrees(np.abs(res.theta[[hip, knee]] - lift[[hip, knee]]))
        if on:
            assert loop.leg_counts == {'searched': 1, 'replaced': 1}
            assert list(loop.leg_replaced) == [res.frame_index]
            assert 'registered from a leg hypothesis (right hip +' in res.reason
            assert res.timings['leg_search'] > 0
        else:
            assert 'leg hypothesis' not in res.reason
    assert finals[True].max() < 8.0 and finals[False].max() > 25.0


def test_cameras_whose_prior_stands_still_are_not_segmented_again():
    # Round 2 segments a camera again only if its prior moved by at least skip_fraction of
    # its area since round 1; otherwise round 1's silhouette is what the final registration
    # sees.
    subject = ss.make_subject()
    rig = ss.make_rig(width=320, height=240, focal=310.0)
    M, th = ss.walk(3)
    counts = {}
    for fraction in (0.0, 1.0):
        tr = Tracker(rig, subject, TrackerParams(scale=1.0, use_cloth=False))
        tr.reset(initial=(M[0], th[0]))
        loop = InFrameLoop(tr, rounds=2, workers=1, leg_search=False, skip_fraction=fraction,
                           processes=0)        # _segment (counted here) runs in this process
        calls = []
        segment = loop._segment
        loop._segment = lambda cam, image, prior: calls.append(cam.name) or segment(
            cam, image, prior)
        for k in range(3):
            truth = ss.render(rig, subject, M[k], th[k])
            # The same background in every frame (a static camera).
            images = _images(rig, truth, np.random.default_rng(3))
            res = loop.track(_lagging(truth, 0 if k == 0 else 7), k * 40_000_000,
                             images=images)
            assert np.all(np.isfinite(res.theta)) and 'silhouette' not in res.reason
        counts[fraction] = (len(calls), loop.skipped)
    n = len(rig.cameras)
    # Frame 0 starts the track from the initial pose; frames 1 and 2 run two rounds each.
    assert counts[0.0] == (2 * 2 * n, 0)
    # Any prior differs from the last one by less than its whole area: round 2 skips all.
    assert counts[1.0] == (2 * n, 2 * n)
    # A prior moved by 7 px is not steady at 0.8 %; off (the default) none is.
    tr = Tracker(rig, subject, TrackerParams(scale=1.0, use_cloth=False))
    assert not InFrameLoop(tr)._prior_steady(np.full((240, 320), 255, np.uint8),
                                             np.full((240, 320), 255, np.uint8))
    loop = InFrameLoop(tr, skip_fraction=0.008)
    moved = np.zeros((240, 320), np.uint8)
    moved[100:140, 100:140] = 255
    assert not loop._prior_steady(moved, np.roll(moved, 7, axis=1))
    assert loop._prior_steady(moved, moved.copy())
    assert not loop._prior_steady(None, moved)


def test_stillness_tells_a_still_subject_from_a_moving_one():
    subject = ss.make_subject()
    rig = ss.make_rig(width=320, height=240, focal=310.0)
    M0, th0 = ss.root_pose(0.1, 0.0, 0.3), np.zeros(kin.N_JOINTS)
    tr = Tracker(rig, subject, TrackerParams(scale=1.0, use_cloth=False))
    loop = InFrameLoop(tr, rounds=2, workers=1, processes=0)
    still = ss.render(rig, subject, M0, th0)
    rng = np.random.default_rng(7)
    background = _studio(rig, {n: np.zeros_like(m) for n, m in still.items()})

    def shot(masks, gain=1.0):
        # The person over the same background, fresh sensor noise, a global exposure gain.
        out = {}
        for n, m in masks.items():
            img = np.where(m[..., None] > 0, np.array([210.0, 50.0, 40.0]), background[n])
            img = gain * img + rng.normal(0.0, 3.0, img.shape)
            out[n] = np.clip(img, 0, 255).astype(np.uint8)
        return out
    assert loop.stillness(shot(still), still) == 0.0            # no last frame yet
    assert loop.stillness(shot(still), still) == 1.0            # the same scene, new noise
    assert loop.stillness(shot(still, gain=1.15), still) == 1.0  # and brighter
    knee = kin.JOINT_NAMES.index('right_knee_flexion')
    bent = th0.copy()
    bent[knee] = np.radians(25.0)
    moved = ss.render(rig, subject, M0, bent)
    assert loop.stillness(shot(moved), moved) == 0.0            # a knee bent 25 deg
    # A camera without its image does not count; without any, nothing is still.
    images = shot(moved)
    images[rig.names[0]] = None
    assert loop.stillness(images, moved) == 1.0
    assert loop.stillness({n: None for n in rig.names}, moved) == 0.0


def test_stillness_holds_the_pose_the_images_kept():
    # The images say nothing moved, the silhouettes show the right knee bent (a segmentation
    # that drifted): the stillness prior keeps the tracked pose, without it the fit follows.
    subject = ss.make_subject()
    rig = ss.make_rig(width=320, height=240, focal=310.0)
    M0, th0 = ss.root_pose(0.1, 0.0, 0.3), np.zeros(kin.N_JOINTS)
    knee = kin.JOINT_NAMES.index('right_knee_flexion')
    bent = th0.copy()
    bent[knee] = np.radians(20.0)
    drifted = ss.render(rig, subject, M0, bent)
    out = {}
    for weight in (0.0, 4.0):
        tr = Tracker(rig, subject, TrackerParams(scale=1.0, use_cloth=False,
                                                 still_weight=weight))
        tr.reset(initial=(M0, th0))
        tr.track(ss.render(rig, subject, M0, th0), 0)
        tr.stillness = 1.0
        res = tr.track(drifted, 40_000_000)
        out[weight] = np.degrees(res.theta[knee])
    assert out[0.0] > 15.0          # 17.8 deg
    assert out[4.0] < 2.0           # 0.2 deg


def test_leg_search_leaves_out_a_camera_without_a_silhouette():
    # A dark camera's segmentation is flagged and comes out empty; its data term (of a dark
    # image) must not score the leg hypotheses (it made the search replace registrations
    # with wrong ones during tests/test_faults.py's dark frames).
    rig, subject, tr, loop, M0, th0, still = _leg_scene(workers=1)
    seen = []
    search = loop._leg_search

    def recording(res, masks, maps, state, trial):
        seen.append(sorted(maps))
        return search(res, masks, maps, state, trial)
    loop._leg_search = recording
    masks = dict(still)
    dark = rig.names[1]
    masks[dark] = np.zeros_like(masks[dark])
    loop.track(masks, 5 * 40_000_000, images=_studio(rig, still))
    assert seen == [sorted(n for n in rig.names if n != dark)]
