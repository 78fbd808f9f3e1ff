"""``projective-servo tag``: the printable tag (PDF at its size, PNG with its resolution) and the shipped one."""
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from PIL import Image

from projective_servo.cli import main
from projective_servo.commands.tag import A4_MM, tag_modules, tag_page
from projective_servo.tags import TagDetector

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / 'doc' / 'tags' / 'apriltag_36h11_id0_50mm'


def test_png_has_its_print_size_and_is_detected_at_its_corners(tmp_path):
    out = tmp_path / 'tag.png'
    assert main(['tag', '--id', '7', '--size-mm', '40', '--dpi', '300', '--out', str(out)]) == 0
    with Image.open(out) as im:
        dpi = im.info['dpi'][0]
    gray = (matplotlib.image.imread(out)[..., 0] * 255).round().astype(np.uint8)
    modules = tag_modules('apriltag_36h11', 7).shape[0]
    module_px = gray.shape[0] // (modules + 2)
    assert gray.shape[0] == module_px * (modules + 2)
    black_px = modules * module_px
    assert black_px / dpi * 25.4 == pytest.approx(40.0, rel=1e-6)      # the black square prints 40 mm wide
    a, b = module_px - 0.5, module_px + black_px - 0.5
    found = TagDetector('apriltag_36h11', [7]).detect(gray)
    np.testing.assert_allclose(found, [[a, a], [b, a], [b, b], [a, b]], atol=0.05)


def test_pdf_page_puts_the_black_square_at_its_size():
    fig = tag_page('apriltag_36h11', 3, 62.5)
    ax = fig.axes[0]
    assert tuple(fig.get_size_inches() * 25.4) == pytest.approx(A4_MM)
    assert ax.get_xlim() == (0, A4_MM[0]) and ax.get_ylim() == (0, A4_MM[1])   # axes units = mm on the page
    black = ax.patches[0].get_path().vertices
    assert black[:, 0].max() - black[:, 0].min() == pytest.approx(62.5)
    assert black[:, 1].max() - black[:, 1].min() == pytest.approx(62.5)
    assert (black[:, 0].min() + black[:, 0].max()) / 2 == pytest.approx(A4_MM[0] / 2)
    # the filled path holds exactly the black modules of the tag
    assert len(black) == 5 * int(tag_modules('apriltag_36h11', 3).sum())


def test_the_shipped_tag_is_what_the_command_writes(tmp_path):
    png, pdf = tmp_path / 'tag.png', tmp_path / 'tag.pdf'
    assert main(['tag', '--id', '0', '--size-mm', '50', '--out', str(pdf), '--out', str(png)]) == 0
    np.testing.assert_array_equal(matplotlib.image.imread(png), matplotlib.image.imread(SHIPPED.with_suffix('.png')))
    assert pdf.read_bytes()[:5] == b'%PDF-' and SHIPPED.with_suffix('.pdf').read_bytes()[:5] == b'%PDF-'
    assert abs(pdf.stat().st_size - SHIPPED.with_suffix('.pdf').stat().st_size) < 200


@pytest.mark.parametrize('argv, match', [
    (['--size-mm', '500'], 'size-mm'), (['--dpi', '10'], 'dpi'), (['--id', '9999'], 'not in apriltag_36h11')])
def test_bad_arguments_are_named(tmp_path, capsys, argv, match):
    assert main(['tag', *argv, '--out', str(tmp_path / 't.png')]) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / 't.png').exists()


def test_other_files_are_refused(tmp_path, capsys):
    assert main(['tag', '--out', str(tmp_path / 't.svg')]) == 2
    assert '.pdf or .png' in capsys.readouterr().err
