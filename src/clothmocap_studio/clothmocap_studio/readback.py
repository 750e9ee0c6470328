"""Read a sequence's bag back (tests, contact sheets, benchmarks); mcap and sqlite3 bags.

Images are decoded to numpy with rosbags (no rclpy needed).
"""

import os

import numpy as np

from clothmocap_core.errors import ContractError


def image_to_rgb(msg):
    """Decode a sensor_msgs/Image (rgb8, bgr8, mono8) to an (H, W, 3) or (H, W) uint8 array."""
    data = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data,
                         dtype=np.uint8)
    h, w, step = msg.height, msg.width, msg.step
    if msg.encoding in ('rgb8', 'bgr8'):
        img = data.reshape(h, step)[:, :3 * w].reshape(h, w, 3)
        return img[..., ::-1] if msg.encoding == 'bgr8' else img
    if msg.encoding == 'mono8':
        return data.reshape(h, step)[:, :w]
    raise ValueError(f'unsupported encoding {msg.encoding!r}')


def stamp_ns(header):
    """Return a header stamp in nanoseconds."""
    return int(header.stamp.sec) * 10 ** 9 + int(header.stamp.nanosec)


def open_reader(seq):
    """Return a rosbags AnyReader on ``<seq>/bag`` (not yet opened)."""
    from rosbags.highlevel import AnyReader
    path = os.path.join(seq, 'bag')
    if not os.path.isfile(os.path.join(path, 'metadata.yaml')):
        raise ContractError(path, 'metadata.yaml', 'not a rosbag2 bag')
    from pathlib import Path
    return AnyReader([Path(path)])


def read_frame(seq, frame, topics_suffix='image_raw'):
    """Return ``{camera: image}`` of the ``frame``-th distinct stamp of ``<seq>/bag``.

    Parameters
    ----------
    seq : str
        Sequence directory.
    frame : int
        Index into the sorted distinct stamps of the image topics.
    topics_suffix : str
        ``image_raw`` or ``ground_truth/mask``.
    """
    with open_reader(seq) as r:
        conns = [c for c in r.connections if c.topic.endswith('/' + topics_suffix)
                 and c.topic.count('/') == topics_suffix.count('/') + 2]
        if not conns:
            raise ContractError(seq, 'bag', f'no */{topics_suffix} topics')
        stamps = sorted({t for _, t, _ in r.messages(connections=conns[:1])})
        if not 0 <= frame < len(stamps):
            raise ContractError(seq, 'frame', f'{frame} outside 0 .. {len(stamps) - 1}')
        want = stamps[frame]
        out = {}
        for c, t, raw in r.messages(connections=conns, start=want, stop=want + 1):
            msg = r.deserialize(raw, c.msgtype)
            out[c.topic.split('/')[1]] = image_to_rgb(msg)
        return dict(sorted(out.items()))


def contact_sheet(images, labels=None, scale=0.5, cols=2):
    """Tile camera images into one RGB sheet with labels.

    Parameters
    ----------
    images : list of (H, W, 3) uint8
    labels : list of str, optional
    scale : float
    cols : int

    Returns
    -------
    (rows * h, cols * w, 3) uint8
    """
    import cv2
    tiles = []
    for i, img in enumerate(images):
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        t = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        if labels:
            (tw, th), _ = cv2.getTextSize(labels[i], cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
            cv2.rectangle(t, (4, 4), (12 + tw, 12 + th), (0, 0, 0), -1)
            cv2.putText(t, labels[i], (8, 8 + th), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(t)
    h, w = tiles[0].shape[:2]
    rows = (len(tiles) + cols - 1) // cols
    sheet = np.zeros((rows * h, cols * w, 3), dtype=np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        sheet[r * h:r * h + t.shape[0], c * w:c * w + t.shape[1]] = t
    return sheet


def write_contact_sheet(seq, frame, out, scale=0.5, with_masks=False):
    """Write a PNG contact sheet of all camera views of one frame; return its path."""
    import cv2
    imgs = read_frame(seq, frame)
    labels = [f'{k}  frame {frame}' for k in imgs]
    images = list(imgs.values())
    if with_masks:
        masks = read_frame(seq, frame, 'ground_truth/mask')
        images = [_overlay(images[i], masks[k]) for i, k in enumerate(imgs)]
    sheet = contact_sheet(images, labels, scale=scale)
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    if not cv2.imwrite(out, cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise ContractError(out, '', 'cannot write the image')
    return out


def _overlay(img, mask):
    import cv2
    out = np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img.copy()
    cnt, _ = cv2.findContours((mask > 127).astype(np.uint8), cv2.RETR_EXTERNAL,
                              cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, cnt, -1, (0, 255, 0), 1)
    return out
