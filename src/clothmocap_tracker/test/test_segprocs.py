"""The refinement segmenters in worker processes give what the segmenters give here."""

import dataclasses

import numpy as np
import pytest

from clothmocap_segmentation.levelset import LevelSetParams, Segmenter
from clothmocap_tracker import segprocs

pytestmark = pytest.mark.skipif(not segprocs.available(), reason='needs os.memfd_create')


def _frames(n, h=96, w=128, seed=0):
    """A disc moving over a textured background: (image, prior) per frame."""
    rng = np.random.default_rng(seed)
    tiles = rng.integers(40, 200, size=(h // 8 + 1, w // 8 + 1, 3))
    bg = np.kron(tiles, np.ones((8, 8, 1)))[:h, :w]
    yy, xx = np.mgrid[:h, :w]
    out = []
    for k in range(n):
        disc = (yy - 48) ** 2 + (xx - 40 - 4 * k) ** 2 < 24 ** 2
        img = np.where(disc[..., None], np.array([210.0, 60.0, 50.0]), bg)
        img = np.clip(img + rng.normal(0, 5, img.shape), 0, 255).astype(np.uint8)
        prior = np.roll(disc, 3, axis=1).astype(np.uint8) * 255
        out.append((img, prior))
    return out


def _params():
    return dataclasses.replace(LevelSetParams(), scale=1.0, prior_lambda=0.2)


def test_masks_and_data_terms_equal_those_of_segmenters_here():
    cams = [('a', 128, 96), ('b', 128, 96), ('c', 128, 96)]
    here = {n: Segmenter(w, h, _params()) for n, w, h in cams}
    procs = segprocs.SegmenterProcesses(cams, _params(), processes=2)
    try:
        assert len(procs.workers) == 2
        seqs = {n: _frames(6, seed=i) for i, (n, _, _) in enumerate(cams)}
        for k in range(6):
            procs.new_frame()
            images = {n: seqs[n][k][0] for n in here}
            if k == 2:
                images['b'] = images['b'].mean(axis=2).astype(np.uint8)   # a mono camera
            maps = procs.submit_data_terms(images, 4)
            expect = {n: here[n].data_term(images[n], 4) for n in here}
            got = maps()
            assert set(got) == {n for n, m in expect.items() if m is not None}
            for n in got:
                np.testing.assert_array_equal(got[n], expect[n])
            for r in range(2):          # two rounds on the same images, as the loop does
                priors = {n: seqs[n][k][1] for n in here}
                priors['c'] = priors['c'] > 0 if r else None    # bool prior; none
                jobs = [(n, images[n], priors[n]) for n in here]
                masks = procs.segment(jobs)
                for (n, image, prior), mask in zip(jobs, masks):
                    np.testing.assert_array_equal(mask, here[n].segment(image, prior))
                assert masks[0].any()
    finally:
        procs.close()


def test_bad_input_is_rejected_and_the_segmenter_goes_on():
    frames = _frames(3)
    procs = segprocs.SegmenterProcesses([('a', 128, 96)], _params())
    here = Segmenter(128, 96, _params())
    try:
        img, prior = frames[0]
        np.testing.assert_array_equal(procs.segment([('a', img, prior)])[0],
                                      here.segment(img, prior))
        bad = img.astype(np.float32)
        bad[5, 5, 1] = np.nan
        with pytest.raises(ValueError):
            here.segment(bad, prior)
        assert procs.segment([('a', bad, prior)]) == [None]                  # non-finite
        assert procs.segment([('a', img[:50], prior)]) == [None]             # wrong size
        assert procs.segment([('a', img, prior[:, :60])]) == [None]          # wrong prior
        for img, prior in frames[1:]:
            np.testing.assert_array_equal(procs.segment([('a', img, prior)])[0],
                                          here.segment(img, prior))
    finally:
        procs.close()


def test_a_dead_worker_is_reported_and_close_ends_them_all():
    procs = segprocs.SegmenterProcesses([('a', 128, 96), ('b', 128, 96)], _params(), 2)
    pids = [w.proc for w in procs.workers]
    img, prior = _frames(1)[0]
    procs.segment([('a', img, prior), ('b', img, prior)])
    pids[1].kill()
    pids[1].wait()
    with pytest.raises(segprocs.WorkerError, match='ended'):
        procs.segment([('a', img, prior), ('b', img, prior)])
    procs.close()
    assert all(p.poll() is not None for p in pids)
