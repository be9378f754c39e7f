"""Gaussian targets and keypoint decoding: peak placement, argmax / soft-argmax round trips, PCK."""

from __future__ import annotations

import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from training.heatmaps import (decode_argmax, decode_soft_argmax, gaussian_targets, pixel_error_summary,
                               pixel_errors)


def test_target_peaks_at_keypoint_pixel_centre():
    t = gaussian_targets(torch.tensor([[10.0, 5.0]]), 20, 30, sigma_px=2.0)[0]
    assert t.shape == (20, 30)
    assert float(t[5, 10]) == 1.0  # pixel [row 5, col 10] has its centre at (u, v) = (10, 5)
    assert math.isclose(float(t[5, 12]), math.exp(-4 / 8), rel_tol=1e-5)  # 2 px away, sigma 2
    assert float(t.max()) == float(t[5, 10])


@settings(max_examples=40, deadline=None)
@given(u=st.floats(12.0, 47.0), v=st.floats(12.0, 27.0), sigma=st.floats(1.0, 3.0))
def test_argmax_and_soft_argmax_round_trip(u, v, sigma):
    uv = torch.tensor([[u, v]])
    heat = gaussian_targets(uv, 40, 60, sigma)
    logits = torch.logit(heat.clamp(1e-6, 1 - 1e-6))
    am = decode_argmax(logits)[0]
    assert abs(float(am[0]) - round(u)) <= 1 and abs(float(am[1]) - round(v)) <= 1
    assert float(pixel_errors(am[None], uv)[0]) <= math.sqrt(0.5) + 1e-6  # within half a pixel per axis
    # soft-argmax over log-probabilities of a Gaussian recovers the sub-pixel centre (window inside the image)
    soft = decode_soft_argmax(torch.log(heat.clamp(min=1e-30)), window_px=int(3 * sigma) + 2)[0]
    assert float(pixel_errors(soft[None], uv)[0]) < 0.05


def test_decoding_is_per_sample_in_a_batch():
    uv = torch.tensor([[5.0, 7.0], [50.0, 30.0], [20.0, 3.0]])
    logits = gaussian_targets(uv, 40, 60, 2.0)
    assert torch.equal(decode_argmax(logits), uv)


def test_pixel_error_summary_and_pck():
    s = pixel_error_summary(torch.tensor([1.0, 4.0, 6.0, 12.0, 30.0]))
    assert s["n"] == 5 and s["px_err_median"] == 6.0 and math.isclose(s["px_err_mean"], 10.6)
    assert (s["pck@5"], s["pck@10"], s["pck@20"]) == (0.4, 0.6, 0.8)
