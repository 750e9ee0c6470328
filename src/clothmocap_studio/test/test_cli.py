"""The studio command line: validation errors, refusal to overwrite, contact sheets."""

import os
import subprocess
import sys

import cv2
import pytest

from clothmocap_studio import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(
    [os.path.join(ROOT, '..', 'clothmocap_core'), ROOT, os.environ.get('PYTHONPATH', '')]))


def run_cli(*args):
    return subprocess.run([sys.executable, '-m', 'clothmocap_studio.cli', 'studio', *args],
                          capture_output=True, text=True, env=ENV, timeout=120)


@pytest.mark.parametrize('text,field', [
    ('frames: 5\n', 'frames'),
    ('motion: {type: dancing}\n', 'motion.type'),
    ('motion: {type: walking, standing_frames: 3}\n', 'motion.standing_frames'),
    ('garment: {type: kilt}\n', 'garment.type'),
    ('fps: 0\n', 'fps'),
    ('colour: red\n', 'colour'),
    ('rig: {cameras: 9}\n', 'rig.cameras'),
    ('rig: {lens: wide}\n', 'rig.lens'),
    ('subject: {height: 4.0}\n', 'subject.height'),
    ('subject: {model: robot}\n', 'subject.model'),
    ('faults: {corrupt: [{camera: cam7, count: 2}]}\n', 'faults.corrupt[0].camera'),
    ('faults: {melt: []}\n', 'faults.melt'),
    ('storage: zip\n', 'storage'),
    ('render: {encoding: yuv422}\n', 'render.encoding'),
    ('[1, 2\n', 'not valid YAML'),
])
def test_bad_manifest_exits_2_with_one_line(tmp_path, capsys, text, field):
    m = tmp_path / 'bad.yaml'
    m.write_text(text)
    assert cli.main(['studio', 'generate', str(m), str(tmp_path / 'out')]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1
    assert str(m) in lines[0] and field in lines[0]
    assert not (tmp_path / 'out').exists()


def test_bad_manifest_in_a_process_has_no_traceback(tmp_path):
    m = tmp_path / 'bad.yaml'
    m.write_text('rig: {cameras: 9}\n')
    r = run_cli('generate', str(m), str(tmp_path / 'out'))
    assert r.returncode == 2 and 'Traceback' not in r.stderr
    assert r.stderr.strip() == f'error: {m}: rig.cameras: expected an integer 1 .. 8'


def test_missing_manifest(tmp_path, capsys):
    assert cli.main(['studio', 'generate', str(tmp_path / 'nope.yaml'), str(tmp_path / 'o')]) == 2
    err = capsys.readouterr().err
    assert 'nope.yaml' in err and 'not found' in err


def test_refuses_non_empty_out_dir(tmp_path):
    m = tmp_path / 'ok.yaml'
    m.write_text('frames: 12\nmotion: {type: walking, standing_frames: 10}\n')
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'keep.txt').write_text('x')
    assert cli.main(['studio', 'generate', str(m), str(out)]) == 2
    assert (out / 'keep.txt').exists()


def test_contact_sheet(small_seq, tmp_path):
    seq, _ = small_seq
    out = str(tmp_path / 'sheet.png')
    assert cli.main(['studio', 'contact-sheet', seq, '--frame', '5', '--out', out]) == 0
    img = cv2.imread(out)
    assert img.shape == (240, 320, 3)  # 2 x 2 tiles of 320x240 at scale 0.5
    assert cli.main(['studio', 'contact-sheet', seq, '--frame', '99', '--out', out]) == 2
    assert cli.main(['studio', 'contact-sheet', str(tmp_path / 'none'), '--frame', '0',
                     '--out', out]) == 2


def test_suite_validates_every_manifest_first(tmp_path):
    (tmp_path / 'a.yaml').write_text('frames: 12\nmotion: {type: walking, standing_frames: 10}\n')
    (tmp_path / 'b.yaml').write_text('frames: abc\n')
    assert cli.main(['studio', 'suite', str(tmp_path)]) == 2
    assert not (tmp_path / 'a').exists()


def test_repository_manifests_are_valid():
    from clothmocap_studio.sequence import Manifest
    bags = os.path.join(ROOT, '..', '..', 'bags')
    names = sorted(f for f in os.listdir(bags) if f.endswith('.yaml'))
    assert len(names) == 8
    for f in names:
        m = Manifest.load(os.path.join(bags, f))
        assert 150 <= m.frames <= 240 and m.fps in (25, 30)
    untuned = [f for f in os.listdir(os.path.join(bags, 'untuned')) if f.endswith('.yaml')]
    assert 2 <= len(untuned) <= 4
    for f in untuned:
        Manifest.load(os.path.join(bags, 'untuned', f))
