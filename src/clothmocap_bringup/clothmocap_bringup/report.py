"""
The report of a run (``<dir>/report/``), written from the output bag (no rclpy import).

- ``metrics.json`` (only when the input bag has ground truth): per joint the RMS, mean and
  maximum absolute error in degrees; root position (m) and orientation (deg) errors; silhouette
  IoU per camera against the ground-truth masks; the tracker's outcomes;
- ``angles.png``: hip and knee flexion angles against the ground truth over time (as the
  paper's Fig. 9), ``errors.png``: the per-frame errors of those joints;
- ``overlay_<k>.png``: the projected body (blue) and cloth mesh (orange) over the four camera
  images of a few frames (as the paper's Fig. 6), drawn always;
- ``summary.md`` and ``index.html`` linking all of them.

The ground truth is read here and nowhere else in the graph.
"""

import html
import json
import os

import numpy as np

from . import bagio

#: Joints drawn in the angle plots: (name, title).
PLOT_JOINTS = (
    ('left_hip_flexion', 'left hip flexion'), ('right_hip_flexion', 'right hip flexion'),
    ('left_knee_flexion', 'left knee flexion'), ('right_knee_flexion', 'right knee flexion'))
BODY_RGB = (60, 120, 255)
CLOTH_RGB = (255, 150, 30)


def _quat_matrix(q):
    from clothmocap_core.kinematics import matrix_from_quaternion
    return matrix_from_quaternion([q.x, q.y, q.z, q.w])


def read_estimates(out_bag):
    """
    Read the run's estimates from its output bag.

    Returns
    -------
    dict
        ``stamps`` (F,) int64 of the joint states; ``theta`` (F, N_JOINTS) float64 in contract
        order (NaN where a joint is absent); ``M_root`` dict stamp -> (4, 4) float64;
        ``cloth`` dict stamp -> (vertices (n, 3) float64, triangles (m, 3) int64);
        ``status`` dict stamp -> (outcome, reason).
    """
    from clothmocap_core.kinematics import JOINT_NAMES
    msgs = bagio.read_messages(out_bag, ['/joint_states', '/root_pose', '/cloth_mesh',
                                         bagio.STATUS_TOPIC])
    stamps, theta = [], []
    for _, m in msgs.get('/joint_states', []):
        th = np.full(len(JOINT_NAMES), np.nan)
        for name, pos in zip(m.name, m.position):
            if name in JOINT_NAMES:
                th[JOINT_NAMES.index(name)] = pos
        stamps.append(bagio.stamp_of(m))
        theta.append(th)
    roots = {}
    for _, m in msgs.get('/root_pose', []):
        M = np.eye(4)
        M[:3, :3] = _quat_matrix(m.pose.orientation)
        p = m.pose.position
        M[:3, 3] = [p.x, p.y, p.z]
        roots[bagio.stamp_of(m)] = M
    cloth = {}
    for _, m in msgs.get('/cloth_mesh', []):
        V = np.array([[p.x, p.y, p.z] for p in m.vertices], dtype=np.float64).reshape(-1, 3)
        F = np.array([t.vertex_indices for t in m.triangles], dtype=np.int64).reshape(-1, 3)
        cloth[bagio.stamp_of(m)] = (V, F)
    status = {bagio.stamp_of(m): (int(m.outcome), m.reason)
              for _, m in msgs.get(bagio.STATUS_TOPIC, [])}
    return {'stamps': np.array(stamps, dtype=np.int64),
            'theta': np.array(theta).reshape(-1, len(JOINT_NAMES)),
            'M_root': roots, 'cloth': cloth, 'status': status}


def rotation_angle_deg(Ra, Rb):
    """Return the angle of ``Ra^T Rb`` in degrees, (...,) for (..., 3, 3) inputs."""
    Rd = np.einsum('...ji,...jk->...ik', Ra, Rb)
    c = (np.trace(Rd, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def joint_errors(est, gt, point=None):
    """
    Match estimates and ground truth by stamp and compute the errors.

    Parameters
    ----------
    est, gt : dict
        ``stamps``, ``theta`` (F, N) and ``M_root`` (estimates: stamp -> (4, 4); ground
        truth: (F, 4, 4)).
    point : (3,) array_like or None
        Where the root position error is measured, in root coordinates: the subject's pelvis
        joint (as the tracking benchmark and the issue measure it), or None for the root
        frame's origin.

    Returns
    -------
    dict
        ``stamps`` (F,) of the frames with both; ``theta_est``, ``theta_gt`` (F, N) rad;
        ``err_deg`` (F, N); ``root_pos_err`` (F,) m; ``root_rot_err_deg`` (F,);
        ``missing`` stamps of ground-truth frames without an estimate.
    """
    index = {int(t): i for i, t in enumerate(est['stamps'])}
    rows, gt_rows, missing = [], [], []
    for j, t in enumerate(gt['stamps']):
        i = index.get(int(t))
        if i is None:
            missing.append(int(t))
        else:
            rows.append(i)
            gt_rows.append(j)
    th_e = est['theta'][rows]
    th_g = gt['theta'][gt_rows]
    stamps = gt['stamps'][gt_rows]
    p = np.zeros(3) if point is None else np.asarray(point, float)
    pos, rot = [], []
    for t, j in zip(stamps, gt_rows):
        M = est['M_root'].get(int(t))
        G = gt['M_root'][j]
        if M is None:
            pos.append(np.nan)
            rot.append(np.nan)
        else:
            pos.append(np.linalg.norm((M[:3, :3] - G[:3, :3]) @ p + M[:3, 3] - G[:3, 3]))
            rot.append(float(rotation_angle_deg(M[:3, :3], G[:3, :3])))
    return {'stamps': stamps, 'theta_est': th_e, 'theta_gt': th_g,
            'err_deg': np.degrees(th_e - th_g), 'root_pos_err': np.array(pos),
            'root_rot_err_deg': np.array(rot), 'missing': missing}


def _stats(x):
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return None
    return {'rms': float(np.sqrt(np.mean(x ** 2))), 'mean_abs': float(np.mean(np.abs(x))),
            'max_abs': float(np.max(np.abs(x))), 'frames': int(len(x))}


def iou(a, b):
    """Return the IoU of two boolean masks (1.0 if both are empty)."""
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


def silhouette_iou(seq_bag, out_bag, rig):
    """
    Return per camera the IoU of each recorded silhouette with the ground-truth mask.

    Returns
    -------
    dict of str to list of (int, float)
        Camera -> [(stamp, IoU)] for the frames that have both.
    """
    from clothmocap_core.sequence import iter_frames
    gt = iter_frames(seq_bag, rig, topics=('ground_truth/mask',))
    est = iter_frames(out_bag, rig, topics=('silhouette',))
    result = {c: [] for c in rig.names}
    gt_item = next(gt, None)
    for t, frame in est:
        while gt_item is not None and gt_item[0] < t:
            gt_item = next(gt, None)
        if gt_item is None:
            break
        if gt_item[0] != t:
            continue
        for c in rig.names:
            m = frame.get((c, 'silhouette'))
            g = gt_item[1].get((c, 'ground_truth/mask'))
            if m is not None and g is not None and m.shape == g.shape:
                result[c].append((int(t), float(iou(m > 127, g > 127))))
    return result


def compute_metrics(seq_dir, out_dir, sequence, est):
    """Return the metrics dict (ground truth required) and the matched errors."""
    from clothmocap_core.kinematics import JOINT_NAMES
    from clothmocap_core.sequence import read_ground_truth
    seq_bag = os.path.join(seq_dir, 'bag')
    gt = read_ground_truth(seq_bag)
    errs = joint_errors(est, gt, point=sequence.subject.joints['pelvis'])
    joints = {}
    for k, name in enumerate(JOINT_NAMES):
        s = _stats(errs['err_deg'][:, k]) if len(errs['err_deg']) else None
        if s is not None:
            joints[name] = s
    hk = [n for n in JOINT_NAMES if 'ankle' not in n]
    all_hk = errs['err_deg'][:, [JOINT_NAMES.index(n) for n in hk]] \
        if len(errs['err_deg']) else np.zeros((0, 8))
    metrics = {
        'frames_ground_truth': int(len(gt['stamps'])),
        'frames_evaluated': int(len(errs['stamps'])),
        'frames_without_estimate': len(errs['missing']),
        'joints_deg': joints,
        'hip_knee_deg': _stats(all_hk.reshape(-1)),
        'root_position_m': _stats(errs['root_pos_err']),
        'root_orientation_deg': _stats(errs['root_rot_err_deg']),
    }
    if sequence.bag.has_masks:
        per_cam = silhouette_iou(seq_bag, os.path.join(out_dir, 'bag'), sequence.rig)
        metrics['silhouette_iou'] = {
            c: {'mean': float(np.mean([v for _, v in vals])),
                'min': float(np.min([v for _, v in vals])),
                'median': float(np.median([v for _, v in vals])), 'frames': len(vals)}
            for c, vals in per_cam.items() if vals}
    outcomes = {}
    for outcome, _ in est['status'].values():
        outcomes[str(outcome)] = outcomes.get(str(outcome), 0) + 1
    metrics['tracking_outcomes'] = outcomes
    return metrics, errs, gt


def plot_angles(errs, gt, est, path_angles, path_errors):
    """Write the hip/knee angle plot (estimate vs ground truth) and the error plot."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from clothmocap_core.kinematics import JOINT_NAMES
    t0 = gt['stamps'][0] if len(gt['stamps']) else 0
    tg = (gt['stamps'] - t0) / 1e9
    te = (est['stamps'] - t0) / 1e9
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
    for ax, (name, title) in zip(axes.reshape(-1), PLOT_JOINTS):
        k = JOINT_NAMES.index(name)
        ax.plot(tg, np.degrees(gt['theta'][:, k]), color='0.2', lw=2.0, label='ground truth')
        ax.plot(te, np.degrees(est['theta'][:, k]), color='tab:red', lw=1.2, ls='--',
                label='clothmocap')
        ax.set_title(title)
        ax.set_ylabel('deg')
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel('time (s)')
    axes[0, 0].legend(loc='best', fontsize=8)
    fig.tight_layout()
    fig.savefig(path_angles, dpi=100)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(11, 3.5))
    ts = (errs['stamps'] - t0) / 1e9
    for name, title in PLOT_JOINTS:
        ax.plot(ts, np.abs(errs['err_deg'][:, JOINT_NAMES.index(name)]), lw=1.0, label=title)
    ax.set_xlabel('time (s)')
    ax.set_ylabel('|error| (deg)')
    ax.grid(alpha=0.3)
    ax.legend(loc='upper right', fontsize=8, ncol=4)
    fig.tight_layout()
    fig.savefig(path_errors, dpi=100)
    plt.close(fig)


def _tint(img, mask, rgb, alpha):
    out = img.astype(np.float32)
    m = mask > 0
    out[m] = (1 - alpha) * out[m] + alpha * np.asarray(rgb, np.float32)
    return out


def overlay_image(image, camera, body_vertices, body_faces, cloth=None):
    """
    Draw the projected body and cloth translucently over one camera image.

    Parameters
    ----------
    image : (h, w, 3) uint8 RGB (or (h, w) mono)
    camera : clothmocap_core.rig.Camera
    body_vertices : (n, 3) float64
        Posed body, world frame.
    body_faces : (m, 3) int64
    cloth : (vertices (k, 3), triangles (l, 3)) or None

    Returns
    -------
    (h, w, 3) uint8 RGB
    """
    import cv2
    from clothmocap_core.raster import rasterize
    img = image if image.ndim == 3 else np.repeat(image[:, :, None], 3, axis=2)
    h, w = img.shape[:2]
    uv, depth = camera.project(body_vertices)
    body = rasterize(uv, depth, body_faces, w, h)
    out = _tint(img, body, BODY_RGB, 0.45)
    layers = [(body, BODY_RGB)]
    if cloth is not None and len(cloth[0]) and len(cloth[1]):
        cuv, cdepth = camera.project(cloth[0])
        cmask = rasterize(cuv, cdepth, cloth[1], w, h)
        out = _tint(out, cmask, CLOTH_RGB, 0.5)
        layers.append((cmask, CLOTH_RGB))
    out = np.clip(out, 0, 255).astype(np.uint8)
    for mask, rgb in layers:
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, tuple(int(c) for c in rgb), 1, cv2.LINE_AA)
    return out


def write_overlays(seq_dir, sequence, est, report_dir, count=4):
    """Write ``overlay_<k>.png`` for ``count`` frames spread over the run; return the names."""
    import cv2
    from clothmocap_core.sequence import iter_frames
    stamps = [int(t) for t in est['stamps'] if int(t) in est['M_root']]
    if not stamps:
        return []
    picks = sorted(set(stamps[int(round(i))] for i in
                       np.linspace(0, len(stamps) - 1, min(count, len(stamps)))))
    index = {int(t): i for i, t in enumerate(est['stamps'])}
    subject = sequence.subject
    rig = sequence.rig
    written = []
    wanted = set(picks)
    for t, frame in iter_frames(os.path.join(seq_dir, 'bag'), rig):
        if t not in wanted:
            continue
        theta = np.nan_to_num(est['theta'][index[t]])
        body = subject.pose(est['M_root'][t], theta)
        tiles = []
        for cam in rig.cameras:
            img = frame.get((cam.name, 'image_raw'))
            if img is None:
                img = np.zeros((cam.height, cam.width, 3), np.uint8)
            tile = overlay_image(img, cam, body, subject.faces, est['cloth'].get(t))
            label = f'{cam.name}  frame {sequence.bag.stamps.tolist().index(t)}' \
                if t in sequence.bag.stamps else cam.name
            cv2.putText(tile, label, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255),
                        2, cv2.LINE_AA)
            tiles.append(tile)
        cols = 2 if len(tiles) > 1 else 1
        rows = (len(tiles) + cols - 1) // cols
        h = max(x.shape[0] for x in tiles)
        w = max(x.shape[1] for x in tiles)
        sheet = np.zeros((rows * h, cols * w, 3), np.uint8)
        for i, tile in enumerate(tiles):
            r, c = divmod(i, cols)
            sheet[r * h:r * h + tile.shape[0], c * w:c * w + tile.shape[1]] = tile
        name = f'overlay_{len(written)}.png'
        cv2.imwrite(os.path.join(report_dir, name), sheet[:, :, ::-1])
        written.append((name, t))
        if len(written) == len(picks):
            break
    return written


OUTCOME_NAMES = {'0': 'ok', '1': 'doubtful', '2': 'reinitialized', '3': 'failed',
                 '4': 'defect'}


def accuracy_line(metrics):
    """Return a one-line accuracy summary from ``metrics`` (or '' without ground truth)."""
    if not metrics:
        return ''
    hk = metrics.get('hip_knee_deg')
    parts = []
    if hk:
        parts.append(f'hip/knee RMS {hk["rms"]:.1f} deg (max {hk["max_abs"]:.1f})')
    rp = metrics.get('root_position_m')
    if rp:
        parts.append(f'root position RMS {100 * rp["rms"]:.1f} cm')
    ro = metrics.get('root_orientation_deg')
    if ro:
        parts.append(f'root orientation RMS {ro["rms"]:.1f} deg')
    iou_ = metrics.get('silhouette_iou')
    if iou_:
        parts.append('silhouette IoU ' + ' '.join(f'{c} {v["mean"]:.3f}'
                                                  for c, v in iou_.items()))
    parts.append(f'{metrics["frames_evaluated"]}/{metrics["frames_ground_truth"]} frames')
    return '; '.join(parts)


def _summary_markdown(seq_dir, out_dir, metrics, overlays, run_summary, plots):
    lines = ['# clothmocap run report', '',
             f'- sequence: `{seq_dir}`', f'- output bag: `{os.path.join(out_dir, "bag")}`',
             f'- logs: `{os.path.join(out_dir, "logs")}`']
    if run_summary:
        s = run_summary
        lines.append(f'- mode: {s.get("mode")}, frames {s.get("frames_done")}/'
                     f'{s.get("frames_total")}, wall {s.get("wall_s", 0):.1f} s, '
                     f'start-up {s.get("startup_s", 0):.1f} s')
        lines.append('- outcomes: ' + ', '.join(f'{k} {v}' for k, v in
                                                s.get('outcomes', {}).items()))
        if s.get('interrupted'):
            lines.append(f'- interrupted by {s["interrupted"]}')
    lines.append('')
    if metrics:
        lines += ['## Accuracy against the ground truth', '', accuracy_line(metrics), '',
                  '| joint | RMS (deg) | mean abs (deg) | max abs (deg) | frames |',
                  '| --- | --- | --- | --- | --- |']
        for name, st in metrics['joints_deg'].items():
            lines.append(f'| {name} | {st["rms"]:.2f} | {st["mean_abs"]:.2f} | '
                         f'{st["max_abs"]:.2f} | {st["frames"]} |')
        rp, ro = metrics.get('root_position_m'), metrics.get('root_orientation_deg')
        lines.append('')
        if rp:
            lines.append(f'Root position error: RMS {rp["rms"] * 100:.2f} cm, max '
                         f'{rp["max_abs"] * 100:.2f} cm.')
        if ro:
            lines.append(f'Root orientation error: RMS {ro["rms"]:.2f} deg, max '
                         f'{ro["max_abs"]:.2f} deg.')
        if metrics.get('silhouette_iou'):
            lines += ['', '| camera | mean IoU | median | min | frames |',
                      '| --- | --- | --- | --- | --- |']
            for c, v in metrics['silhouette_iou'].items():
                lines.append(f'| {c} | {v["mean"]:.3f} | {v["median"]:.3f} | {v["min"]:.3f} '
                             f'| {v["frames"]} |')
        lines += ['', 'Metrics as JSON: [metrics.json](metrics.json)', '']
        for name, title in plots:
            lines += [f'### {title}', '', f'![{title}]({name})', '']
    else:
        lines += ['No ground truth in the input bag: no accuracy figures.', '']
    lines += ['## Projected body (blue) and cloth (orange) over the camera images', '']
    for name, t in overlays:
        lines += [f'![stamp {t}]({name})', '']
    return '\n'.join(lines)


def _summary_html(markdown_text):
    """Render the summary's markdown as HTML (headings, lists, tables, images only)."""
    out = ['<!DOCTYPE html><html><head><meta charset="utf-8"><title>clothmocap report'
           '</title><style>body{font-family:sans-serif;max-width:1400px;margin:2em auto}'
           'table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 8px}'
           'img{max-width:100%}</style></head><body>']
    in_table = False
    for line in markdown_text.splitlines():
        if line.startswith('|'):
            cells = [c.strip() for c in line.strip('|').split('|')]
            if set(''.join(cells)) <= set('- '):
                continue
            if not in_table:
                out.append('<table>')
                in_table = True
                out.append('<tr>' + ''.join(f'<th>{html.escape(c)}</th>' for c in cells)
                           + '</tr>')
                continue
            out.append('<tr>' + ''.join(f'<td>{html.escape(c)}</td>' for c in cells)
                       + '</tr>')
            continue
        if in_table:
            out.append('</table>')
            in_table = False
        if line.startswith('#'):
            level = len(line) - len(line.lstrip('#'))
            out.append(f'<h{level}>{html.escape(line.lstrip("#").strip())}</h{level}>')
        elif line.startswith('!['):
            alt, src = line[2:].split('](')
            out.append(f'<p><img src="{html.escape(src.rstrip(")"))}" '
                       f'alt="{html.escape(alt)}"></p>')
        elif line.startswith('- '):
            out.append(f'<li>{html.escape(line[2:])}</li>')
        elif line.strip():
            out.append(f'<p>{html.escape(line)}</p>')
    if in_table:
        out.append('</table>')
    out.append('<p><a href="metrics.json">metrics.json</a></p></body></html>')
    return '\n'.join(out)


def write_report(seq_dir, out_dir, sequence=None, run_summary=None, overlays=4):
    """
    Write ``<out_dir>/report/``; return a dict with the paths and the accuracy line.

    Parameters
    ----------
    seq_dir : str
        The input sequence.
    out_dir : str
        The run's output directory (holding ``bag/``).
    sequence : clothmocap_core.sequence.Sequence, optional
        Already loaded (else loaded here).
    run_summary : dict, optional
        The run's summary, quoted in summary.md.
    """
    from clothmocap_core.sequence import load_sequence
    if sequence is None:
        sequence = load_sequence(seq_dir, check_images=False)
    report_dir = os.path.join(out_dir, 'report')
    os.makedirs(report_dir, exist_ok=True)
    est = read_estimates(os.path.join(out_dir, 'bag'))
    metrics = None
    plots = []
    result = {'dir': report_dir}
    if sequence.bag.has_ground_truth and len(est['stamps']):
        metrics, errs, gt = compute_metrics(seq_dir, out_dir, sequence, est)
        with open(os.path.join(report_dir, 'metrics.json'), 'w') as f:
            json.dump(metrics, f, indent=2)
        plot_angles(errs, gt, est, os.path.join(report_dir, 'angles.png'),
                    os.path.join(report_dir, 'errors.png'))
        plots = [('angles.png', 'Hip and knee flexion against the ground truth (Fig. 9)'),
                 ('errors.png', 'Per-frame hip and knee errors')]
        result['metrics'] = os.path.join(report_dir, 'metrics.json')
        result['accuracy_line'] = accuracy_line(metrics)
        result['metrics_data'] = {k: metrics[k] for k in ('hip_knee_deg', 'root_position_m',
                                                          'root_orientation_deg')}
    written = write_overlays(seq_dir, sequence, est, report_dir, count=overlays)
    text = _summary_markdown(seq_dir, out_dir, metrics, written, run_summary, plots)
    with open(os.path.join(report_dir, 'summary.md'), 'w') as f:
        f.write(text + '\n')
    with open(os.path.join(report_dir, 'index.html'), 'w') as f:
        f.write(_summary_html(text))
    result['summary'] = os.path.join(report_dir, 'summary.md')
    result['html'] = os.path.join(report_dir, 'index.html')
    result['overlays'] = [os.path.join(report_dir, n) for n, _ in written]
    return result


def cmd_report(args):
    """``clothmocap report SEQ OUT``: (re)write the report; return the exit status."""
    import sys
    from clothmocap_core.errors import ContractError
    from clothmocap_core.sequence import load_sequence
    try:
        sequence = load_sequence(args.seq, check_images=False)
        if not os.path.isfile(os.path.join(args.out, 'bag', 'metadata.yaml')):
            raise ContractError(os.path.join(args.out, 'bag'), '', 'no output bag (run first)')
    except ContractError as e:
        print(str(e), file=sys.stderr)
        return 2
    summary = None
    path = os.path.join(args.out, 'run.json')
    if os.path.isfile(path):
        with open(path) as f:
            summary = json.load(f)
    result = write_report(args.seq, args.out, sequence, run_summary=summary)
    if result.get('accuracy_line'):
        print(f'accuracy: {result["accuracy_line"]}')
    print(f'report: {result["summary"]}')
    return 0
