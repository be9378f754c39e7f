"""Image-plane geometry (pixel <-> plane <-> click ray), overlay drawing and cloud placement."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from annotator.overlay import ImagePlane, Marker, display_scale, draw_overlay, highlight, initial_view, place_cloud
from tests.annotator.conftest import camera_calibrations

sizes = st.tuples(st.integers(8, 2000), st.integers(8, 2000))


@settings(max_examples=200, deadline=None)
@given(sizes, st.floats(0, 1), st.floats(0, 1), st.tuples(*[st.floats(-3, 3)] * 2), st.floats(0.2, 10))
def test_click_ray_round_trip(size, fu, fv, offset, dist):
    """Any ray through the plane point of pixel (u, v), from any camera in front, gives back (u, v)."""
    plane = ImagePlane(*size)
    u, v = fu * (plane.width - 1), fv * (plane.height - 1)
    x, y = plane.pixel_to_local(u, v)
    origin = np.array([x + offset[0], y + offset[1], -dist])
    uv = plane.ray_to_pixel(origin, np.array([x, y, 0.0]) - origin)
    assert uv is not None and np.allclose(uv, (u, v), atol=1e-6)
    assert plane.contains(*uv)


def test_pixel_convention_edges_and_misses():
    plane = ImagePlane(160, 120)
    # Pixel centre (0, 0) is half a pixel in from the image's top-left corner.
    x0, y0 = plane.pixel_to_local(-0.5, -0.5)
    assert np.allclose((x0, y0), (-plane.render_width / 2, -0.5))
    assert np.allclose(plane.pixel_to_local(159.5, 119.5), (plane.render_width / 2, 0.5))
    assert plane.ray_to_pixel((0, 0, -1), (1, 0, 0)) is None  # parallel to the plane
    assert plane.ray_to_pixel((0, 0, -1), (0, 0, -1)) is None  # pointing away
    assert not plane.contains(-0.6, 10) and not plane.contains(10, 119.5)
    assert plane.clamp(-5, 500) == (-0.5, 119.5 - 1e-6)


def test_overlay_draws_at_the_keypoint():
    rgb = np.zeros((120, 160, 3), np.uint8)
    out = draw_overlay(rgb, [Marker(40.0, 30.0, 1, True, False)], radius_px=5)
    k = display_scale(160)
    assert out.shape == (120 * k, 160 * k, 3) and rgb.max() == 0  # input untouched
    cy, cx = int((30.5) * k - 0.5), int((40.5) * k - 0.5)
    assert out[cy, cx].any()  # cross at the centre
    ring = out[cy - 5 * k - 2: cy - 5 * k + 3, cx]  # ring at the mask radius above the centre
    assert ring.any()
    assert not out[10, 10].any()


def test_cloud_placement_and_highlight():
    front = camera_calibrations()[0]
    plane = ImagePlane(160, 120)
    # Points on the table plane under the camera: 0.825 m away.
    xyz = np.array([[0.55, 0.0, 0.625], [0.60, 0.1, 0.625], [0.50, -0.1, 0.625]])
    pl = place_cloud(xyz, front, plane)
    node = pl.to_node(xyz)
    assert node.dtype == np.float32 and np.allclose(node[0], 0.0, atol=1e-3)  # optical axis -> centre
    assert pl.offset[0] > plane.render_width / 2  # beside the image, not over it
    assert np.isclose(pl.scale, front.intrinsics.fy / (front.intrinsics.height * 0.825), rtol=1e-3)
    rgb = np.full((3, 3), 7, np.uint8)
    hl = highlight(rgb, np.array([False, True, False]))
    assert hl[1].tolist() == [255, 0, 0] and hl[0].tolist() == [7, 7, 7] and rgb[1].tolist() == [7, 7, 7]


def test_initial_view_fits_narrow_canvases_further_away():
    near, _ = initial_view("Both", canvas_aspect=2.0)
    far, look = initial_view("Both", canvas_aspect=0.9)
    assert far[2] < near[2] < 0 and look[2] == 0.0
    img, _ = initial_view("Image", canvas_aspect=1.6)
    assert img[0] == 0.0 and img[2] > near[2]
