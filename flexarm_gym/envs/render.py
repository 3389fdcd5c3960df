"""Draw the Flexarm into an RGB array with a small vectorized numpy rasterizer.

No pygame and no matplotlib: every shape is drawn from the distance of the pixel centres to
the shape (segments, polylines, discs, rings, convex polygons), evaluated only inside the
shape's bounding box and anti-aliased over one pixel. A 400x400 frame takes a few ms, and the
output is a deterministic function of the inputs.

Scene: a square of half-width ``1.15 (l1 + l2)`` centred on the base, x to the right and y up.
On a white background with a 0.1 m grid, the workspace circle and a base plate, the frame
shows

* link 1 as a thick dark-blue capsule from the base to the elbow,
* the forearm as a thick orange polyline through ``model.point(q, 2, s)`` at 40 arc lengths
  (its deflection optionally exaggerated by ``deflection_gain``),
* the two motor discs (dark grey, or red when the joint has an actuator fault) and the tip,
* optionally a thin grey rigid "ghost" arm at the reference (clamped) angles,
* active contacts as a green ring at the contact point and a green arrow along the force,
* optionally a progress bar of ``time / duration`` along the top edge.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["COLORS", "render_arm"]

#: RGB colours of the scene elements (tests look for them in frames).
COLORS: dict[str, tuple[int, int, int]] = {
    "background": (255, 255, 255),
    "grid": (234, 234, 234),
    "axes": (205, 205, 205),
    "workspace": (215, 215, 215),
    "base": (150, 150, 150),
    "ghost": (165, 165, 165),
    "link1": (30, 60, 140),
    "forearm": (240, 140, 20),
    "joint": (60, 60, 60),
    "joint_fault": (220, 25, 25),
    "joint_hub": (205, 205, 205),
    "tip": (20, 20, 20),
    "contact": (20, 150, 60),
    "progress_bg": (225, 225, 225),
    "progress": (70, 110, 190),
}

#: Half-width of the scene in units of the arm's reach l1 + l2.
SCENE_MARGIN = 1.15
#: Number of arc lengths at which the forearm polyline samples ``model.point``.
FOREARM_SAMPLES = 40
#: Contact arrow length per newton of force (m/N).
FORCE_SCALE = 0.1
#: Longest contact arrow, in units of the reach l1 + l2.
MAX_ARROW_LENGTH = 0.35
#: Grid spacing (m).
GRID_STEP = 0.1

# Sizes of the scene elements in units of the reach l1 + l2 (1 m for the published arm).
_LINK1_RADIUS = 0.028
_FOREARM_RADIUS = 0.017
_GHOST_RADIUS = 0.005
_JOINT1_RADIUS = 0.042
_JOINT2_RADIUS = 0.034
_HUB_RADIUS = 0.011
_TIP_RADIUS = 0.02
_CONTACT_RADIUS = 0.024
_CONTACT_WIDTH = 0.008
_ARROW_RADIUS = 0.006
_ARROW_HEAD = 0.05
_BASE_HALF = 0.07


# ---------------------------------------------------------------------------- canvas


class _Canvas:
    """A uint8 RGB image in pixel coordinates: pixel (row r, col c) has centre (x=c, y=r).

    Shapes are blended in float32 inside their bounding boxes only.
    """

    def __init__(self, background: np.ndarray, scale: float, half_width: float) -> None:
        self.img = background.copy()
        self.size = background.shape[0]
        self.scale = scale  # pixels per metre
        self.half_width = half_width

    def to_pixels(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 2) in m -> pixel coordinates (..., 2) as (col, row)."""
        points = np.asarray(points, dtype=float)
        col = (points[..., 0] + self.half_width) * self.scale - 0.5
        row = (self.half_width - points[..., 1]) * self.scale - 0.5
        return np.stack([col, row], axis=-1)

    def box(self, lo: np.ndarray, hi: np.ndarray, pad: float) -> tuple[int, int, int, int] | None:
        """Pixel box (r0, r1, c0, c1) covering [lo - pad, hi + pad], clipped; None if empty."""
        c0 = max(math.floor(lo[0] - pad), 0)
        c1 = min(math.ceil(hi[0] + pad) + 1, self.size)
        r0 = max(math.floor(lo[1] - pad), 0)
        r1 = min(math.ceil(hi[1] + pad) + 1, self.size)
        if c0 >= c1 or r0 >= r1:
            return None
        return r0, r1, c0, c1

    def blend(
        self, box: tuple[int, int, int, int], coverage: np.ndarray, color: tuple[int, int, int]
    ) -> None:
        """Alpha-blend ``color`` into ``box`` with per-pixel ``coverage`` in [0, 1]."""
        r0, r1, c0, c1 = box
        region = self.img[r0:r1, c0:c1].astype(np.float32)
        region += coverage[..., None] * (np.asarray(color, dtype=np.float32) - region)
        self.img[r0:r1, c0:c1] = np.rint(region)

    # ------------------------------------------------------------------ shapes (pixels)

    def polyline(self, pts: np.ndarray, radius: float, color: tuple[int, int, int]) -> None:
        """Draw a thick polyline with round caps and joins through pixel points ``pts`` (m, 2)."""
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        box = self.box(pts.min(axis=0), pts.max(axis=0), radius + 1.5)
        if box is None:
            return
        r0, r1, c0, c1 = box
        dist = np.full((r1 - r0, c1 - c0), np.inf, dtype=np.float32)
        if len(pts) == 1:
            pts = np.vstack([pts, pts])
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            seg = self.box(np.minimum(a, b), np.maximum(a, b), radius + 1.5)
            if seg is None:
                continue
            s0, s1, t0, t1 = seg
            xs = np.arange(t0, t1, dtype=np.float32)[None, :] - np.float32(a[0])
            ys = np.arange(s0, s1, dtype=np.float32)[:, None] - np.float32(a[1])
            dx, dy = np.float32(b[0] - a[0]), np.float32(b[1] - a[1])
            length2 = float(dx * dx + dy * dy)
            if length2 > 0:
                t = np.clip((xs * dx + ys * dy) / np.float32(length2), 0.0, 1.0)
                seg_dist = np.hypot(xs - t * dx, ys - t * dy)
            else:
                seg_dist = np.hypot(xs, ys)
            sub = dist[s0 - r0 : s1 - r0, t0 - c0 : t1 - c0]
            np.minimum(sub, seg_dist, out=sub)
        self.blend(box, np.clip(radius + 0.5 - dist, 0.0, 1.0), color)

    def disc(self, centre: np.ndarray, radius: float, color: tuple[int, int, int]) -> None:
        """Fill the disc of ``radius`` pixels at pixel point ``centre``."""
        self.annulus(centre, -np.inf, radius, color)

    def annulus(
        self, centre: np.ndarray, inner: float, outer: float, color: tuple[int, int, int]
    ) -> None:
        """Fill the pixels between radii ``inner`` and ``outer`` (pixels) around ``centre``."""
        centre = np.asarray(centre, dtype=float)
        box = self.box(centre, centre, outer + 1.5)
        if box is None:
            return
        r0, r1, c0, c1 = box
        xs = np.arange(c0, c1, dtype=np.float32)[None, :] - np.float32(centre[0])
        ys = np.arange(r0, r1, dtype=np.float32)[:, None] - np.float32(centre[1])
        rho = np.hypot(xs, ys)
        signed = rho - np.float32(outer)  # > 0 outside
        if np.isfinite(inner):
            np.maximum(signed, np.float32(inner) - rho, out=signed)
        self.blend(box, np.clip(0.5 - signed, 0.0, 1.0), color)

    def polygon(self, pts: np.ndarray, color: tuple[int, int, int]) -> None:
        """Fill the convex polygon through pixel points ``pts`` (m, 2), either orientation."""
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        box = self.box(pts.min(axis=0), pts.max(axis=0), 1.5)
        if box is None:
            return
        nxt = np.roll(pts, -1, axis=0)
        area2 = float(np.sum(pts[:, 0] * nxt[:, 1] - nxt[:, 0] * pts[:, 1]))
        if area2 == 0:
            return
        orientation = np.sign(area2)
        r0, r1, c0, c1 = box
        xs = np.arange(c0, c1, dtype=np.float32)[None, :]
        ys = np.arange(r0, r1, dtype=np.float32)[:, None]
        # Max over edges of the distance outside the edge's line: exact inside the polygon
        # (negative), a lower bound outside (enough for a one-pixel anti-aliased edge).
        signed = np.full((r1 - r0, c1 - c0), -np.inf, dtype=np.float32)
        for p, e in zip(pts, nxt - pts, strict=True):
            norm = float(np.hypot(*e))
            if norm == 0:
                continue
            nx = np.float32(orientation * e[1] / norm)
            ny = np.float32(-orientation * e[0] / norm)
            outward = (xs - np.float32(p[0])) * nx + (ys - np.float32(p[1])) * ny
            np.maximum(signed, outward, out=signed)
        self.blend(box, np.clip(0.5 - signed, 0.0, 1.0), color)

    def rect(self, r0: int, r1: int, c0: int, c1: int, color: tuple[int, int, int]) -> None:
        """Fill the axis-aligned pixel rectangle rows [r0, r1), columns [c0, c1)."""
        r0, r1 = max(r0, 0), min(r1, self.size)
        c0, c1 = max(c0, 0), min(c1, self.size)
        if r0 < r1 and c0 < c1:
            self.img[r0:r1, c0:c1] = color


@functools.lru_cache(maxsize=16)
def _background(size: int, reach: float) -> np.ndarray:
    """White background with grid, axes, workspace circle and base plate (read-only, uint8)."""
    half_width = SCENE_MARGIN * reach
    scale = size / (2 * half_width)
    img = np.empty((size, size, 3), dtype=np.uint8)
    img[:] = COLORS["background"]
    canvas = _Canvas(img, scale, half_width)
    # Grid lines every GRID_STEP m, 1 px wide, anti-aliased; the axes through the base darker.
    centres = (np.arange(size, dtype=float) + 0.5) / scale - half_width  # world x of columns
    frac = centres / GRID_STEP
    line_dist = np.abs(frac - np.rint(frac)) * GRID_STEP * scale
    cover = np.clip(1.0 - line_dist, 0.0, 1.0).astype(np.float32)
    axis_cover = np.clip(1.5 - np.abs(centres) * scale, 0.0, 1.0).astype(np.float32)
    full = (0, size, 0, size)
    # Rows run from +y at the top, so the row profile is the column profile reversed.
    canvas.blend(full, np.maximum(cover[None, :], cover[::-1, None]), COLORS["grid"])
    canvas.blend(full, np.maximum(axis_cover[None, :], axis_cover[::-1, None]), COLORS["axes"])
    centre = canvas.to_pixels(np.zeros(2))
    canvas.annulus(centre, reach * scale - 0.6, reach * scale + 0.6, COLORS["workspace"])
    half = _BASE_HALF * reach
    plate = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    canvas.polygon(canvas.to_pixels(plate), COLORS["base"])
    out = canvas.img
    out.setflags(write=False)
    return out


# ---------------------------------------------------------------------------- validation


def _vector(name: str, value: Any, length: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"render_arm: {name} must be numeric, got {value!r}") from exc
    if arr.shape != (length,):
        raise ValueError(f"render_arm: {name} must have shape ({length},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"render_arm: {name} must be finite, got {arr}")
    return arr


def _finite_scalar(name: str, value: Any) -> float:
    if isinstance(value, bool | np.bool_):
        raise ValueError(f"render_arm: {name} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"render_arm: {name} must be a number, got {value!r}") from exc
    if not np.isfinite(x):
        raise ValueError(f"render_arm: {name} must be finite, got {value!r}")
    return x


def _check_contacts(
    contacts: Sequence[tuple[int, float, np.ndarray]], model: Any
) -> list[tuple[int, float, np.ndarray]]:
    checked = []
    for i, contact in enumerate(contacts):
        try:
            link, s, force = contact
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"render_arm: contacts[{i}] must be (link, s, force), got {contact!r}"
            ) from exc
        if isinstance(link, bool | np.bool_) or link not in (1, 2):
            raise ValueError(f"render_arm: contacts[{i}] link must be 1 or 2, got {link!r}")
        s = _finite_scalar(f"contacts[{i}] arc length s", s)
        length = model.l1 if link == 1 else model.l2
        if not 0 <= s <= length * (1 + 1e-12):
            raise ValueError(
                f"render_arm: contacts[{i}] arc length s on link {link} must lie in "
                f"[0, {length}] m, got {s!r}"
            )
        checked.append((int(link), min(s, length), _vector(f"contacts[{i}] force", force, 2)))
    return checked


# ---------------------------------------------------------------------------- rendering


def render_arm(
    model: Any,
    q: np.ndarray,
    *,
    reference_angles: np.ndarray | None = None,
    contacts: Sequence[tuple[int, float, np.ndarray]] = (),
    faulty_joints: np.ndarray | Sequence[bool] = (False, False),
    deflection_gain: float = 1.0,
    size: int = 400,
    time: float | None = None,
    duration: float | None = None,
) -> np.ndarray:
    """Draw the arm in configuration ``q`` as an RGB image.

    The scene is the square of half-width ``1.15 (l1 + l2)`` centred on the base, y up. Link 1
    is drawn from the base to ``p1 = l1 (cos th1, sin th1)``; the forearm through
    ``model.point(q', 2, s)`` at 40 arc lengths, where ``q'`` has the mode amplitudes scaled by
    ``deflection_gain``, i.e. the drawn forearm is ``p1 + R(th1 + th2) (s, gain w(s))``.

    Args:
        model: The arm model (a ``FlexarmModel``, or any object with ``l1``, ``l2``,
            ``n_modes`` and ``point(q, link, s)``).
        q: Generalized coordinates ``(theta1, theta2, delta_1 .. delta_n)``, shape (2 + n,).
        reference_angles: Clamped-angle reference (theta1, theta2) (rad), shape (2,): draws a
            thin grey rigid ghost arm at those angles. None draws no ghost.
        contacts: Active contacts as ``(link, s, F)``: link 1 or 2, arc length s (m) on it and
            the world-frame force F (N), shape (2,), on the robot. Each contact is marked with
            a ring at the point and an arrow along F of ``FORCE_SCALE`` m per N, at most
            ``MAX_ARROW_LENGTH (l1 + l2)`` long. Forearm contacts sit on the drawn (possibly
            exaggerated) forearm.
        faulty_joints: Two flags: a joint with an active actuator fault has its motor disc
            drawn red instead of dark grey.
        deflection_gain: Factor (>= 0) on the forearm deflection, for visibility; 1 is true
            scale, 0 draws the undeformed forearm.
        size: Image width and height in pixels, an int >= 64.
        time: Current time (s); with ``duration`` it draws a progress bar of
            ``time / duration`` along the top edge (no text is drawn).
        duration: Episode duration (s), > 0; ignored without ``time``.

    Returns:
        The frame, shape (size, size, 3), dtype uint8.

    Raises:
        ValueError: If ``q`` does not have shape (2 + n,) or is not finite, ``size`` is not an
            int >= 64, ``reference_angles`` or ``faulty_joints`` do not have two entries,
            ``deflection_gain``, ``time`` or ``duration`` are not finite (or the gain is
            negative, the duration not positive), or a contact has a link other than 1 or 2,
            an arc length off its link, or a force that is not a finite (2,) vector.
    """
    if isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 64:
        raise ValueError(f"render_arm: size must be an int >= 64, got {size!r}")
    size = int(size)
    n_modes = int(model.n_modes)
    q = _vector("q", q, 2 + n_modes)
    if reference_angles is not None:
        reference_angles = _vector("reference_angles", reference_angles, 2)
    faults = np.asarray(faulty_joints)
    if faults.shape != (2,):
        raise ValueError(f"render_arm: faulty_joints must have 2 entries, got {faulty_joints!r}")
    faults = faults.astype(bool)
    gain = _finite_scalar("deflection_gain", deflection_gain)
    if gain < 0:
        raise ValueError(f"render_arm: deflection_gain must be >= 0, got {deflection_gain!r}")
    progress = None
    if time is not None:
        t = _finite_scalar("time", time)
        if duration is not None:
            d = _finite_scalar("duration", duration)
            if d <= 0:
                raise ValueError(f"render_arm: duration must be > 0, got {duration!r}")
            progress = min(max(t / d, 0.0), 1.0)
    checked_contacts = _check_contacts(contacts, model)

    l1, l2 = float(model.l1), float(model.l2)
    reach = l1 + l2
    half_width = SCENE_MARGIN * reach
    scale = size / (2 * half_width)
    canvas = _Canvas(_background(size, reach), scale, half_width)
    px = scale * reach  # pixels per unit of the size constants

    q_draw = q.copy()
    q_draw[2:] *= gain

    if reference_angles is not None:
        r1, r2 = reference_angles
        elbow = l1 * np.array([np.cos(r1), np.sin(r1)])
        tip = elbow + l2 * np.array([np.cos(r1 + r2), np.sin(r1 + r2)])
        ghost = canvas.to_pixels(np.stack([np.zeros(2), elbow, tip]))
        canvas.polyline(ghost, _GHOST_RADIUS * px, COLORS["ghost"])

    base = np.zeros(2)
    p1 = l1 * np.array([np.cos(q[0]), np.sin(q[0])])
    canvas.polyline(canvas.to_pixels(np.stack([base, p1])), _LINK1_RADIUS * px, COLORS["link1"])

    s = np.linspace(0.0, l2, FOREARM_SAMPLES)
    forearm = np.asarray(model.point(q_draw, 2, s), dtype=float).reshape(-1, 2)
    forearm_px = canvas.to_pixels(forearm)
    canvas.polyline(forearm_px, _FOREARM_RADIUS * px, COLORS["forearm"])

    for centre, radius, faulty in (
        (base, _JOINT1_RADIUS, faults[0]),
        (p1, _JOINT2_RADIUS, faults[1]),
    ):
        c = canvas.to_pixels(centre)
        canvas.disc(c, radius * px, COLORS["joint_fault" if faulty else "joint"])
        canvas.disc(c, _HUB_RADIUS * px, COLORS["joint_hub"])
    canvas.disc(forearm_px[-1], _TIP_RADIUS * px, COLORS["tip"])

    for link, s_contact, force in checked_contacts:
        point = np.asarray(model.point(q_draw, link, s_contact), dtype=float).reshape(2)
        ring = _CONTACT_RADIUS * px
        width = _CONTACT_WIDTH * px
        canvas.annulus(
            canvas.to_pixels(point), ring - width / 2, ring + width / 2, COLORS["contact"]
        )
        magnitude = float(np.hypot(*force))
        if magnitude == 0:
            continue
        direction = force / magnitude
        length = min(FORCE_SCALE * magnitude, MAX_ARROW_LENGTH * reach)
        head = min(_ARROW_HEAD * reach, 0.5 * length)
        tip = point + length * direction
        neck = tip - head * direction
        normal = np.array([-direction[1], direction[0]])
        canvas.polyline(
            canvas.to_pixels(np.stack([point, neck])), _ARROW_RADIUS * px, COLORS["contact"]
        )
        triangle = np.stack([tip, neck + 0.5 * head * normal, neck - 0.5 * head * normal])
        canvas.polygon(canvas.to_pixels(triangle), COLORS["contact"])

    if progress is not None:
        height = max(3, size // 100)
        canvas.rect(0, height, 0, size, COLORS["progress_bg"])
        canvas.rect(0, height, 0, int(round(progress * size)), COLORS["progress"])

    return canvas.img
