"""Tests of the numpy arm renderer (flexarm_gym.envs.render)."""

from __future__ import annotations

import numpy as np
import pytest

from flexarm_gym.envs.render import COLORS, SCENE_MARGIN, render_arm

SIZE = 400


class StandInModel:
    """Minimal object with the interface render_arm uses: l1, l2, n_modes, point(q, link, s)."""

    def __init__(self, l1: float = 0.3, l2: float = 0.7, n_modes: int = 2) -> None:
        self.l1, self.l2, self.n_modes = l1, l2, n_modes

    def point(self, q, link, s):
        q = np.asarray(q, dtype=float)
        s = np.asarray(s, dtype=float)
        th1 = q[0]
        if link == 1:
            return np.stack([s * np.cos(th1), s * np.sin(th1)], axis=-1)
        a = th1 + q[1]
        xi = s / self.l2
        phi = np.stack(
            [(-1) ** k * np.sin((k + 1) * np.pi * xi / 2) for k in range(self.n_modes)], axis=-1
        )
        w = phi @ q[2:]
        return np.stack(
            [
                self.l1 * np.cos(th1) + s * np.cos(a) - w * np.sin(a),
                self.l1 * np.sin(th1) + s * np.sin(a) + w * np.cos(a),
            ],
            axis=-1,
        )


@pytest.fixture(params=["published", "stand-in"])
def model(request):
    if request.param == "stand-in":
        return StandInModel()
    try:
        from flexarm_gym.dynamics.model import FlexarmModel
    except ImportError as exc:  # pragma: no cover - only while beam.py is being written
        pytest.skip(f"FlexarmModel not importable: {exc}")
    return FlexarmModel()


def q0(model, *deltas: float) -> np.ndarray:
    q = np.zeros(2 + model.n_modes)
    q[2 : 2 + len(deltas)] = deltas
    return q


def pixel(model, point, size: int = SIZE) -> tuple[int, int]:
    """(row, col) of the pixel whose centre is nearest to a world point."""
    half = SCENE_MARGIN * (model.l1 + model.l2)
    scale = size / (2 * half)
    x, y = point
    return int(round((half - y) * scale - 0.5)), int(round((x + half) * scale - 0.5))


def mask(img: np.ndarray, name: str) -> np.ndarray:
    return np.all(img == np.array(COLORS[name], dtype=np.uint8), axis=-1)


def reddish(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 150) & (g < 80) & (b < 80)


def greenish(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (g > r + 60) & (g > b + 40)


def near(img_mask: np.ndarray, rc: tuple[int, int], radius: int) -> np.ndarray:
    r, c = rc
    return img_mask[max(r - radius, 0) : r + radius + 1, max(c - radius, 0) : c + radius + 1]


def test_shape_dtype_and_size(model):
    img = render_arm(model, q0(model))
    assert img.shape == (SIZE, SIZE, 3)
    assert img.dtype == np.uint8
    small = render_arm(model, q0(model), size=128)
    assert small.shape == (128, 128, 3)
    assert small.dtype == np.uint8


def test_deterministic_and_does_not_mutate_inputs(model):
    q = q0(model, 0.03, -0.01)
    q[:2] = (0.4, -0.7)
    q_copy = q.copy()
    kwargs = dict(
        reference_angles=np.array([0.3, -0.6]),
        contacts=[(2, 0.4, np.array([1.0, 2.0])), (1, 0.1, np.array([-1.0, 0.0]))],
        faulty_joints=(True, False),
        deflection_gain=3.0,
        time=1.0,
        duration=4.0,
    )
    a = render_arm(model, q, **kwargs)
    b = render_arm(model, q, **kwargs)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(q, q_copy)
    a[:] = 0  # the returned frame is the caller's: the next one is unaffected
    np.testing.assert_array_equal(render_arm(model, q, **kwargs), b)


def test_arm_pixels_move_with_q(model):
    a = render_arm(model, q0(model))
    q = q0(model)
    q[:2] = (0.8, -0.5)
    b = render_arm(model, q)
    assert not np.array_equal(mask(a, "forearm"), mask(b, "forearm"))
    assert not np.array_equal(mask(a, "link1"), mask(b, "link1"))


def test_straight_arm_along_x_then_y(model):
    l1, l2 = model.l1, model.l2
    img = render_arm(model, q0(model))
    fore, link1 = mask(img, "forearm"), mask(img, "link1")
    for frac in (0.3, 0.5, 0.8):
        assert fore[pixel(model, (l1 + frac * l2, 0.0))]
        assert not fore[pixel(model, (0.0, l1 + frac * l2))]
    assert link1[pixel(model, (0.6 * l1, 0.0))]

    q = q0(model)
    q[0] = np.pi / 2
    img = render_arm(model, q)
    fore, link1 = mask(img, "forearm"), mask(img, "link1")
    for frac in (0.3, 0.5, 0.8):
        assert fore[pixel(model, (0.0, l1 + frac * l2))]
        assert not fore[pixel(model, (l1 + frac * l2, 0.0))]
    assert link1[pixel(model, (0.0, 0.6 * l1))]


@pytest.mark.parametrize("joint", [0, 1])
def test_faulty_joint_is_red(model, joint):
    q = q0(model)
    q[:2] = (0.5, 0.4)
    joints = [(0.0, 0.0), (model.l1 * np.cos(0.5), model.l1 * np.sin(0.5))]
    healthy = render_arm(model, q)
    assert not reddish(healthy).any()
    faults = [False, False]
    faults[joint] = True
    img = render_arm(model, q, faulty_joints=np.array(faults))
    red = reddish(img)
    assert near(red, pixel(model, joints[joint]), 10).sum() > 20
    assert not near(red, pixel(model, joints[1 - joint]), 10).any()


def test_contact_arrow(model):
    q = q0(model)
    q[:2] = (0.3, 0.6)
    s = 0.5 * model.l2
    plain = render_arm(model, q)
    assert not greenish(plain).any()
    force = np.array([0.0, -2.0])
    ring_only = render_arm(model, q, contacts=[(2, s, np.zeros(2))])
    arrow = render_arm(model, q, contacts=[(2, s, force)])
    assert greenish(ring_only).sum() > 0
    assert greenish(arrow).sum() > greenish(ring_only).sum() + 30
    # The shaft runs from the contact point along F (0.1 m per N).
    p = np.asarray(model.point(q, 2, s)).reshape(2)
    assert mask(arrow, "contact")[pixel(model, p + np.array([0.0, -0.1]))]
    assert not greenish(arrow)[pixel(model, p + np.array([0.0, 0.1]))]
    # Arrows are clipped: a huge force draws the same arrow as a large one in its direction.
    big = render_arm(model, q, contacts=[(2, s, 1e3 * force)])
    huge = render_arm(model, q, contacts=[(2, s, 1e6 * force)])
    np.testing.assert_array_equal(big, huge)  # exact: F along an axis, so F / |F| is exact
    # Contacts on link 1 work too.
    on_link1 = render_arm(model, q, contacts=[(1, 0.5 * model.l1, np.array([1.0, 0.0]))])
    assert greenish(on_link1).sum() > 30


def test_contact_marker_sits_on_exaggerated_forearm(model):
    q = q0(model, 0.03)
    s = 0.8 * model.l2
    gain = 4.0
    img = render_arm(model, q, contacts=[(2, s, np.zeros(2))], deflection_gain=gain)
    rows, cols = np.nonzero(greenish(img))
    drawn = q.copy()
    drawn[2:] *= gain
    r, c = pixel(model, np.asarray(model.point(drawn, 2, s)).reshape(2))
    assert abs(rows.mean() - r) < 1.5
    assert abs(cols.mean() - c) < 1.5


def test_deflection_moves_forearm_only(model):
    straight = render_arm(model, q0(model))
    bent = render_arm(model, q0(model, 0.05))
    np.testing.assert_array_equal(mask(straight, "link1"), mask(bent, "link1"))
    assert not np.array_equal(mask(straight, "forearm"), mask(bent, "forearm"))
    assert (mask(straight, "forearm") ^ mask(bent, "forearm")).sum() > 50


def test_deflection_gain_scales_modes(model):
    # Exact by construction: 0.03125 * 2 = 0.0625 and 0 * x = 0 exactly (powers of two).
    np.testing.assert_array_equal(
        render_arm(model, q0(model, 0.03125), deflection_gain=2.0),
        render_arm(model, q0(model, 0.0625)),
    )
    np.testing.assert_array_equal(
        render_arm(model, q0(model, 0.05, 0.02), deflection_gain=0.0),
        render_arm(model, q0(model)),
    )


def test_reference_ghost_is_grey(model):
    q = q0(model)
    q[:2] = (-1.0, 0.5)
    plain = render_arm(model, q)
    ghost = render_arm(model, q, reference_angles=np.array([1.2, 0.8]))
    changed = np.any(plain != ghost, axis=-1)
    assert changed.sum() > 100
    px = ghost[changed].astype(int)
    assert np.all(px[:, 0] == px[:, 1]) and np.all(px[:, 1] == px[:, 2])


def test_progress_bar(model):
    q = q0(model)
    plain = render_arm(model, q)
    np.testing.assert_array_equal(render_arm(model, q, time=1.0), plain)  # no duration: no bar
    img = render_arm(model, q, time=1.0, duration=4.0)
    top = img[0]
    assert np.all(top[: SIZE // 4 - 1] == COLORS["progress"])
    assert np.all(top[SIZE // 4 + 1 :] == COLORS["progress_bg"])
    np.testing.assert_array_equal(img[20:], plain[20:])


def test_any_number_of_modes():
    model = StandInModel(n_modes=3)
    img = render_arm(model, np.array([0.2, 0.3, 0.01, 0.0, -0.01]))
    assert img.shape == (SIZE, SIZE, 3)
    with pytest.raises(ValueError, match="q"):
        render_arm(model, np.zeros(4))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(q=np.zeros(3)), r"q must have shape \(4,\)"),
        (dict(q=np.zeros((1, 4))), r"q must have shape \(4,\)"),
        (dict(q=np.array([0.0, np.nan, 0.0, 0.0])), "q must be finite"),
        (dict(q="abc"), "q must be numeric"),
        (dict(size=32), "size must be an int >= 64, got 32"),
        (dict(size=400.0), "size must be an int >= 64, got 400.0"),
        (dict(size=True), "size must be an int >= 64"),
        (dict(reference_angles=np.zeros(3)), "reference_angles must have shape"),
        (dict(reference_angles=np.array([0.0, np.inf])), "reference_angles must be finite"),
        (dict(faulty_joints=(True,)), "faulty_joints must have 2 entries"),
        (dict(deflection_gain=np.nan), "deflection_gain must be finite"),
        (dict(deflection_gain=-1.0), "deflection_gain must be >= 0"),
        (dict(time=np.nan, duration=1.0), "time must be finite"),
        (dict(time=0.5, duration=0.0), "duration must be > 0"),
        (dict(contacts=[(3, 0.1, np.zeros(2))]), "contacts.0. link must be 1 or 2, got 3"),
        (dict(contacts=[(0, 0.1, np.zeros(2))]), "link must be 1 or 2, got 0"),
        (dict(contacts=[(True, 0.1, np.zeros(2))]), "link must be 1 or 2, got True"),
        (dict(contacts=[(1, 0.5, np.zeros(2))]), "arc length s on link 1 must lie in"),
        (dict(contacts=[(2, -0.1, np.zeros(2))]), "arc length s on link 2 must lie in"),
        (dict(contacts=[(2, np.nan, np.zeros(2))]), "arc length s must be finite"),
        (dict(contacts=[(2, 0.1, np.zeros(3))]), r"force must have shape \(2,\)"),
        (dict(contacts=[(2, 0.1, np.array([1.0, np.nan]))]), "force must be finite"),
        (dict(contacts=[(2, 0.1)]), r"contacts\[0\] must be \(link, s, force\)"),
    ],
)
def test_bad_inputs_raise(kwargs, match):
    model = StandInModel()
    kwargs = dict(kwargs)
    q = kwargs.pop("q", np.zeros(4))
    with pytest.raises(ValueError, match=match):
        render_arm(model, q, **kwargs)
