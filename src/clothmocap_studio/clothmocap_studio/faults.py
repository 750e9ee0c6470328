"""Deliberate capture faults (the paper's Fig. 7: frames stored completely wrong).

Manifest ``faults`` mapping, every entry optional::

    faults:
      corrupt:                       # images stored wrong (torn, shifted, garbage blocks)
        - {camera: cam2, frames: [57, 58, 121]}   # explicit frames, or
        - {camera: cam1, count: 3}                # seeded frames after the standing start
      dark:                          # a camera going dark (lens cap, power loss)
        - {camera: cam3, start: 80, frames: 20}
      drop:                          # an image missing (no image_raw message)
        - {camera: cam0, frames: [40]}
      duplicate:                     # an image (and its camera_info) written twice
        - {camera: cam1, frames: [90]}

The ground-truth mask of a faulted image stays the true mask.  ``faults.yaml`` of the sequence
lists every faulted (camera, frame, stamp, kind).
"""

import zlib

import numpy as np

from clothmocap_core.errors import ContractError

KINDS = ('corrupt', 'dark', 'drop', 'duplicate')


def plan(spec, cameras, frames, standing_frames, seed, where='manifest'):
    """Resolve a manifest ``faults`` mapping to ``{(camera, frame): (kind, variant)}``."""
    spec = spec or {}
    if not isinstance(spec, dict):
        raise ContractError(where, 'faults', 'expected a mapping')
    rng = np.random.default_rng(seed + 777)
    out = {}
    for kind, entries in spec.items():
        if kind not in KINDS:
            raise ContractError(where, f'faults.{kind}', f'unknown fault kind (known: '
                                f'{", ".join(KINDS)})')
        if not isinstance(entries, list):
            raise ContractError(where, f'faults.{kind}', 'expected a list')
        for i, e in enumerate(entries):
            f = f'faults.{kind}[{i}]'
            if not isinstance(e, dict) or e.get('camera') not in cameras:
                raise ContractError(where, f'{f}.camera', f'expected one of {", ".join(cameras)}')
            cam = e['camera']
            if kind == 'dark':
                start, n = e.get('start'), e.get('frames', 20)
                if start is None:
                    start = int(rng.integers(standing_frames,
                                             max(frames - n, standing_frames + 1)))
                if not isinstance(start, int) or not isinstance(n, int) or start < 0 or n < 1:
                    raise ContractError(where, f, 'expected integers start >= 0, frames >= 1')
                fl = list(range(start, min(start + n, frames)))
            elif 'frames' in e:
                fl = e['frames']
                if not isinstance(fl, list) or not all(isinstance(x, int) for x in fl):
                    raise ContractError(where, f'{f}.frames', 'expected a list of frame indices')
            else:
                n = e.get('count', 3)
                if not isinstance(n, int) or n < 1:
                    raise ContractError(where, f'{f}.count', 'expected a positive integer')
                pool = np.arange(standing_frames + 1, frames)
                fl = sorted(int(x) for x in rng.choice(pool, size=min(n, len(pool)),
                                                       replace=False))
            for fr in fl:
                if not 0 <= fr < frames:
                    raise ContractError(where, f'{f}.frames', f'frame {fr} outside 0 .. '
                                        f'{frames - 1}')
                out[(cam, int(fr))] = (kind, int(rng.integers(0, 3)))
    return out


def dropped(plan_, cam, frame):
    """Return whether the image of ``cam`` at ``frame`` is left out."""
    return plan_.get((cam, frame), ('',))[0] == 'drop'


def duplicated(plan_, cam, frame):
    """Return whether the image of ``cam`` at ``frame`` is written twice."""
    return plan_.get((cam, frame), ('',))[0] == 'duplicate'


def apply(plan_, cam, frame, img, history):
    """Return the image as captured, with the planned fault applied.

    Parameters
    ----------
    img : (H, W, 3) uint8
        The correct image.
    history : list of (H, W, 3) uint8
        Earlier correct images of this camera (a corrupted frame may show stale content).
    """
    kind, variant = plan_.get((cam, frame), ('', 0))
    if kind == 'dark':
        rng = np.random.default_rng(frame * 131 + 7)
        dark = (img.astype(np.float32) * 0.03 + rng.normal(3, 1.5, img.shape))
        return np.clip(dark, 0, 255).astype(np.uint8)
    if kind != 'corrupt':
        return img
    rng = np.random.default_rng(frame * 977 + zlib.crc32(cam.encode()))
    H, W = img.shape[:2]
    out = img.copy()
    if variant == 0:
        # torn frame: from a random row on, stale content from an earlier frame, shifted
        row = int(rng.integers(H // 5, 3 * H // 4))
        src = history[0] if history else img
        out[row:] = np.roll(src[row:], int(rng.integers(W // 8, W // 2)), axis=1)
        out[row:row + 3] = 255
    elif variant == 1:
        # lost line sync: every row shifted by a growing offset, channels swapped
        shift = np.cumsum(rng.integers(0, 4, H))
        for y in range(H):
            out[y] = np.roll(img[y], int(shift[y] % W), axis=0)
        out = out[..., ::-1].copy()
    else:
        # garbage blocks
        for _ in range(int(rng.integers(6, 14))):
            y, x = int(rng.integers(0, H - 40)), int(rng.integers(0, W - 40))
            h, w = int(rng.integers(20, H // 3)), int(rng.integers(40, W // 2))
            out[y:y + h, x:x + w] = rng.integers(0, 256, (min(h, H - y), min(w, W - x), 3),
                                                 dtype=np.uint8)
    return out


def listing(plan_, stamps):
    """Return the faults as a list of dicts (camera, frame, stamp, kind), sorted by frame."""
    return [{'camera': cam, 'frame': fr, 'stamp': int(stamps[fr]), 'kind': kind}
            for (cam, fr), (kind, _) in sorted(plan_.items(), key=lambda kv: (kv[0][1],
                                                                             kv[0][0]))]
