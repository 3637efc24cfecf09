"""The plan: a top view of a diff as an SVG picture, for people who would rather look.

The map after ``to`` is drawn from above (x to the right, y up, metres to scale): every
object as its gravity-aligned box turned by its yaw, the unchanged ones in grey; the
changes in colour with their labels: ``missing`` red and dashed where the object was,
``new`` green, ``moved`` blue with an arrow from where it was, ``unobserved`` grey and
dotted with a question mark (the patrol did not look there). The ``to`` session's camera
path is a thin line, so that a reader sees where the robot went; a legend with the
contract's counts and a one-metre scale bar close it. Built from the same rows as the
diff document (``app.domain.diff.ChangeRows``), so the picture and the JSON always agree.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from xml.sax.saxutils import escape, quoteattr

import numpy as np
from numpy.typing import NDArray

from app.domain.diff import ChangeRows
from app.domain.geometric_objects import is_latent
from app.domain.map_state import MapState

FloatArray = NDArray[np.float64]

WIDTH_PX = 960
MARGIN_M = 0.6
LEGEND_PX = 150
MAX_PX_PER_M = 120.0
LABELLED_AREA_M2 = 0.5  # unchanged objects this large are named (furniture: where is what)
STYLE = {
    "unchanged": 'fill="#e6e6e6" stroke="#9a9a9a" stroke-width="1"',
    "missing": 'fill="#fde0dd" stroke="#d7301f" stroke-width="2.5" stroke-dasharray="6 4"',
    "new": 'fill="#a1d99b" stroke="#238b45" stroke-width="2.5"',
    "moved": 'fill="#c6dbef" stroke="#2171b5" stroke-width="2.5"',
    "moved-from": 'fill="none" stroke="#2171b5" stroke-width="1.5" stroke-dasharray="3 3"',
    "unobserved": 'fill="#f7f7f7" stroke="#737373" stroke-width="1.5" stroke-dasharray="2 3"',
}
TEXT = {"missing": "#d7301f", "new": "#238b45", "moved": "#2171b5", "unobserved": "#525252"}


@dataclass(frozen=True)
class View:
    """Map metres to picture pixels: x to the right, y up (SVG's y grows downwards)."""

    x0: float
    y1: float
    scale: float

    def px(self, x: float, y: float) -> tuple[float, float]:
        return (x - self.x0) * self.scale, (self.y1 - y) * self.scale


def _view(points: FloatArray) -> tuple[View, float, float]:
    """A view that holds ``points`` (K, 2) with a margin, and the drawing's size in px."""
    if len(points) == 0:
        points = np.zeros((1, 2))
    low = points.min(axis=0) - MARGIN_M
    high = points.max(axis=0) + MARGIN_M
    extent = np.maximum(high - low, 1.0)
    scale = min((WIDTH_PX - LEGEND_PX) / float(extent[0]), MAX_PX_PER_M)
    return View(float(low[0]), float(low[1] + extent[1]), scale), \
        float(extent[0]) * scale, float(extent[1]) * scale


def _box(view: View, position: FloatArray, size: FloatArray, yaw: float, style: str) -> str:
    cx, cy = view.px(float(position[0]), float(position[1]))
    w, h = float(size[0]) * view.scale, float(size[1]) * view.scale
    # y is flipped, so a turn by +yaw in the map is a turn by -yaw on the picture
    return (f'<rect x="{-w / 2:.1f}" y="{-h / 2:.1f}" width="{w:.1f}" height="{h:.1f}" '
            f'transform="translate({cx:.1f} {cy:.1f}) rotate({-math.degrees(yaw):.1f})" '
            f'{style}/>')


def _label(view: View, position: FloatArray, size: FloatArray, text: str, colour: str) -> str:
    cx, cy = view.px(float(position[0]), float(position[1]))
    below = cy + 0.5 * float(max(size[0], size[1])) * view.scale + 13
    return (f'<text x="{cx:.1f}" y="{below:.1f}" text-anchor="middle" fill="{colour}" '
            f'font-size="12" font-weight="600">{escape(text)}</text>')


def _objects(state: MapState, rows: NDArray[np.int64], kind: str, view: View,
             caption: str = "{}") -> Iterator[str]:
    """One group per object, ``class`` its kind and ``data-object`` its id, so that the
    picture can be styled and checked against the diff document."""
    for i in rows.tolist():
        label = str(state.label[i])
        inner = [_box(view, state.position[i], state.size[i], float(state.yaw[i]), STYLE[kind])]
        if kind in TEXT:
            inner.append(_label(view, state.position[i], state.size[i], caption.format(label),
                                TEXT[kind]))
        elif float(state.size[i, 0] * state.size[i, 1]) >= LABELLED_AREA_M2:
            cx, cy = view.px(float(state.position[i, 0]), float(state.position[i, 1]))
            inner.append(f'<text x="{cx:.1f}" y="{cy + 4:.1f}" text-anchor="middle" '
                         f'fill="#8c8c8c" font-size="10">{escape(label)}</text>')
        yield (f'<g class="{kind}" data-object="{int(state.number[i])}" '
               f'data-label={quoteattr(label)}>{"".join(inner)}</g>')


def _arrows(r: ChangeRows, view: View) -> Iterator[str]:
    for i, j in zip(r.moved.tolist(), r.moved_to.tolist(), strict=True):
        x1, y1 = view.px(*map(float, r.before.position[i, :2]))
        x2, y2 = view.px(*map(float, r.after.position[j, :2]))
        yield (f'<line x1="{x1:.1f}" y1="{y1:.1f}" x2="{x2:.1f}" y2="{y2:.1f}" '
               'stroke="#2171b5" stroke-width="2" marker-end="url(#arrow)"/>')


def _path(path: FloatArray, view: View) -> Iterator[str]:
    if len(path) < 2:
        return
    points = " ".join("{:.1f},{:.1f}".format(*view.px(float(x), float(y))) for x, y in path)
    yield (f'<polyline points="{points}" fill="none" stroke="#9ecae1" stroke-width="1.5" '
           'stroke-linejoin="round"/>')
    sx, sy = view.px(float(path[0, 0]), float(path[0, 1]))
    yield f'<circle cx="{sx:.1f}" cy="{sy:.1f}" r="4" fill="#6baed6"/>'


def _legend(x: float, counts: dict[str, int]) -> Iterator[str]:
    entries = [("missing", "missing"), ("new", "new"), ("moved", "moved"),
               ("unobserved", "not checked"), ("unchanged", "unchanged")]
    for n, (kind, name) in enumerate(entries):
        y = 40 + 26 * n
        yield (f'<rect x="{x:.1f}" y="{y - 12}" width="18" height="14" '
               f'{STYLE[kind]}/>')
        yield (f'<text x="{x + 26:.1f}" y="{y}" font-size="13">'
               f'{escape(name)} ({counts.get(kind, 0)})</text>')
    y = 40 + 26 * len(entries)
    yield (f'<line x1="{x:.1f}" y1="{y}" x2="{x + 18:.1f}" y2="{y}" stroke="#9ecae1" '
           'stroke-width="1.5"/>')
    yield f'<text x="{x + 26:.1f}" y="{y + 4}" font-size="13">robot path</text>'


def plan_svg(r: ChangeRows, *, title: str, path: FloatArray | None = None) -> str:
    """The picture of a diff's rows: the map after ``to`` with its changes marked, the
    ``to`` session's camera path (``path`` (F, 2) x, y), a legend and a scale bar."""
    after, before = r.after, r.before
    shown = np.flatnonzero(after.present & ~is_latent(after))
    changed = np.zeros(len(after), bool)
    changed[r.new] = changed[r.moved_to] = True
    # a missing or unobserved object may still be in the map after `to`: drawn once, as such
    changed |= np.isin(after.number, before.number[np.concatenate([r.missing, r.unobserved])])
    unchanged = shown[~changed[shown]]
    gone = np.concatenate([r.missing, r.unobserved, r.moved])
    corners = [after.position[shown, :2] + s * after.size[shown, :2] / 2 for s in (-1, 1)]
    corners += [before.position[gone, :2] + s * before.size[gone, :2] / 2 for s in (-1, 1)]
    route = np.zeros((0, 2)) if path is None else np.asarray(path, float)[:, :2]
    view, width, height = _view(np.concatenate([*corners, route]))
    legend_x = width + 20
    total_w, total_h = width + LEGEND_PX + 10, max(height, 220.0) + 40

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{total_w:.0f}" '
        f'height="{total_h:.0f}" viewBox="0 0 {total_w:.0f} {total_h:.0f}" '
        'font-family="sans-serif">',
        f"<title>{escape(title)}</title>",
        '<defs><marker id="arrow" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="7" '
        'markerHeight="7" orient="auto-start-reverse"><path d="M 0 0 L 10 5 L 0 10 z" '
        'fill="#2171b5"/></marker></defs>',
        f'<rect width="{total_w:.0f}" height="{total_h:.0f}" fill="white"/>',
        f'<text x="10" y="22" font-size="15" font-weight="600">{escape(title)}</text>',
        '<g transform="translate(0 30)">',
        f'<rect width="{width:.1f}" height="{height:.1f}" fill="#fcfcfc" stroke="#d9d9d9"/>',
        *_path(route, view),
        *_objects(after, unchanged, "unchanged", view),
        *_objects(before, r.unobserved, "unobserved", view, "{}?"),
        *_objects(before, r.moved, "moved-from", view),
        *_arrows(r, view),
        *_objects(after, r.moved_to, "moved", view),
        *_objects(before, r.missing, "missing", view),
        *_objects(after, r.new, "new", view),
        *_legend(legend_x, {**r.counts}),
        *_scale_bar(view, height),
        "</g>",
        "</svg>",
    ]
    return "\n".join(parts) + "\n"


def _scale_bar(view: View, height: float) -> Iterator[str]:
    length = view.scale  # one metre
    y = height - 12
    yield (f'<line x1="12" y1="{y:.1f}" x2="{12 + length:.1f}" y2="{y:.1f}" stroke="#333" '
           'stroke-width="3"/>')
    yield f'<text x="12" y="{y - 6:.1f}" font-size="11">1 m</text>'


def title_of(site: str, from_name: str | None, to_name: str | None) -> str:
    """``site: from → to`` with the sessions' names (or 'the empty map')."""
    return f"{site}: {from_name or 'the empty map'} → {to_name or '?'}"

