"""Write a fiducial tag to print: a PDF page (vector, exact size) and/or a PNG (with its print resolution).

``projective-servo tag --id 0 --size-mm 50 --out tag0.pdf`` writes AprilTag 36h11 tag 0 whose
black square is 50 mm wide when the page is printed at 100 % (no "fit to page"), on an A4 page
with a white quiet zone of one module around it, a cut line, and the family, id and size written
below; ``--out tag0.png`` writes the tag and its quiet zone as an image of ``--dpi`` dots per inch
(stored in the PNG, so that an image program prints it at its size). The tracker tracks it with
``detector: tags``, ``tag_family``, ``tag_ids`` (doc/real_arm.md); its corners are the features
``4 id + 0..3`` (top left, top right, bottom right, bottom left as printed).

The tags shipped in ``doc/tags/`` were written with ``projective-servo tag --id 0 --size-mm 50
--out doc/tags/apriltag_36h11_id0_50mm.pdf --out doc/tags/apriltag_36h11_id0_50mm.png``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

HELP = 'write a fiducial tag to print (PDF at its exact size, or PNG with its print resolution)'

__all__ = ['HELP', 'add_arguments', 'run', 'tag_modules', 'tag_page']

A4_MM = (210.0, 297.0)
MM_PER_INCH = 25.4


def add_arguments(parser) -> None:
    from ..tags import DEFAULT_FAMILY, TAG_FAMILIES
    parser.add_argument('--family', default=DEFAULT_FAMILY, choices=sorted(TAG_FAMILIES), help='tag family')
    parser.add_argument('--id', type=int, default=0, dest='tag_id', help='tag number in the family (default 0)')
    parser.add_argument('--size-mm', type=float, default=50.0,
                        help="side of the tag's black square when printed, mm (default 50)")
    parser.add_argument('--dpi', type=int, default=600, help='PNG resolution, dots per inch (default 600)')
    parser.add_argument('--out', type=Path, action='append', required=True, metavar='FILE.pdf|FILE.png',
                        help='file to write (.pdf or .png); may be given twice')


def tag_modules(family: str, tag_id: int) -> np.ndarray:
    """The tag's modules (M, M) bool, True = black, border included (one pixel per module)."""
    from ..tags import tag_image
    return tag_image(family, tag_id, module_px=1, quiet_modules=0) < 128


def tag_page(family: str, tag_id: int, size_mm: float):
    """A matplotlib Figure of an A4 page with the tag centred, its black square ``size_mm`` wide.

    The black modules are one filled path (no seams between modules in a PDF viewer or printer).
    Axes units are millimetres on the page, origin at the bottom left.
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import PathPatch, Rectangle
    from matplotlib.path import Path as MplPath

    black = tag_modules(family, tag_id)
    m = black.shape[0]
    module = size_mm / m
    x0, y0 = (A4_MM[0] - size_mm) / 2, (A4_MM[1] - size_mm) / 2 + 20.0
    vertices, codes = [], []
    for row, col in zip(*np.nonzero(black)):
        left, top = x0 + col * module, y0 + size_mm - row * module
        vertices += [(left, top), (left + module, top), (left + module, top - module), (left, top - module),
                     (left, top)]
        codes += [MplPath.MOVETO, MplPath.LINETO, MplPath.LINETO, MplPath.LINETO, MplPath.CLOSEPOLY]
    fig = Figure(figsize=(A4_MM[0] / MM_PER_INCH, A4_MM[1] / MM_PER_INCH))
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, A4_MM[0])
    ax.set_ylim(0, A4_MM[1])
    ax.set_axis_off()
    ax.add_patch(PathPatch(MplPath(vertices, codes), facecolor='black', edgecolor='none', linewidth=0))
    ax.add_patch(Rectangle((x0 - module, y0 - module), size_mm + 2 * module, size_mm + 2 * module, fill=False,
                           edgecolor='0.6', linewidth=0.3, linestyle=(0, (2, 2))))      # cut line: the quiet zone
    ax.text(A4_MM[0] / 2, y0 - module - 8, f'{family}  id {tag_id}  black square {size_mm:g} mm  '
            f'(features {4 * tag_id}..{4 * tag_id + 3})', ha='center', va='top', fontsize=9)
    ax.text(A4_MM[0] / 2, y0 - module - 14, 'print at 100 % (actual size), then check the black square '
            'with a ruler; keep the white margin', ha='center', va='top', fontsize=7, color='0.3')
    ax.add_patch(Rectangle((x0, 25), 100, 2, facecolor='black', edgecolor='none'))   # a 100 mm scale bar
    ax.text(x0, 29, '100 mm', fontsize=7, va='bottom')
    return fig


def _png(family: str, tag_id: int, size_mm: float, dpi: int) -> np.ndarray:
    """The tag with a one-module quiet zone at ``dpi`` (H, W) uint8 (module edges on whole pixels)."""
    from ..tags import tag_image
    m = tag_modules(family, tag_id).shape[0]
    module_px = max(1, round(size_mm / m / MM_PER_INCH * dpi))
    return tag_image(family, tag_id, module_px=module_px, quiet_modules=1)


def run(args) -> int:
    from ..errors import InputError
    if not 1.0 <= args.size_mm <= 180.0:
        raise InputError(f'--size-mm {args.size_mm:g}: expected 1 to 180 mm (the tag and its margin fit on A4)')
    if not 72 <= args.dpi <= 2400:
        raise InputError(f'--dpi {args.dpi}: expected 72 to 2400')
    for out in args.out:
        if out.suffix.lower() not in ('.pdf', '.png'):
            raise InputError(f'--out {out}: expected a .pdf or .png file')
    for out in args.out:
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.suffix.lower() == '.pdf':
            tag_page(args.family, args.tag_id, args.size_mm).savefig(out, format='pdf',
                                                                      metadata={'CreationDate': None})
        else:
            import matplotlib.image
            img = _png(args.family, args.tag_id, args.size_mm, args.dpi)
            m = tag_modules(args.family, args.tag_id).shape[0]
            dpi = img.shape[0] / (m + 2) * (m / args.size_mm) * MM_PER_INCH    # the size the modules really have
            matplotlib.image.imsave(out, img, cmap='gray', vmin=0, vmax=255, dpi=dpi)
        print(f'wrote {out}')
    return 0
