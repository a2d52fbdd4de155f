"""Rasterization: screen-space triangles to fragments (``Fragments``), in hard and soft mode.

    fragments.py  the one Fragments type, its dense layout and the listed rows of ``compact``
    binning.py    tile binning: the implicit (triangle, tile) pair list and its edge functions
    topk.py       a per-pixel top-K over chunks of fragments (the pure-JAX path)
    kernel.py     compiled CPU kernels for the discrete steps (z-buffer, soft top-K, listing)
    hard.py       the course's hard rasterizer (z-buffer, top-left rule) and barycentrics
    soft.py       soft candidate choice (``select_soft``) and soft fragments
    coverage.py   the soft maths: coverage, depth order, fade, aggregation

Which triangle (or which K candidates) a pixel keeps is discrete and needs no gradient:
a kernel or ``topk`` chooses; the fragments' barycentrics, depths and weights are then
evaluated differentiably from the triangle ids, as nvdiffrast does.
"""

from .binning import (
    DEFAULT_TILE,
    MAX_CHUNK,
    MAX_PAIRS,
    Bins,
    bin_triangles,
    chunk_size,
    count_pairs,
    padded_size,
)
from .fragments import (
    LAYOUTS,
    LISTED_ROWS,
    Fragments,
    compact,
    count_rows,
    list_rows,
    no_fragments,
    rows_structure,
)
from .hard import barycentrics, rasterize_hard
from .soft import SoftSelection, rasterize_soft, select_soft, soft_fragments
from .topk import select_top

__all__ = [
    "DEFAULT_TILE", "MAX_CHUNK", "MAX_PAIRS", "Bins", "bin_triangles", "chunk_size", "count_pairs",
    "padded_size", "LAYOUTS", "LISTED_ROWS", "Fragments", "compact", "count_rows", "list_rows",
    "no_fragments", "rows_structure",
    "barycentrics", "rasterize_hard", "SoftSelection", "rasterize_soft", "select_soft",
    "soft_fragments", "select_top",
]  # fmt: skip
