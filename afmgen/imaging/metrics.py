"""Image metrics of a frame against the dilated true surface (docs/imaging.md).

- ``rms_height_error``, ``max_height_error`` [m]: topography (trace) minus the dilated
  surface at the pixel centres, over every pixel;
- ``trace_retrace_rms`` [m]: RMS of trace minus retrace;
- for a step sample: ``step_height`` [m] (median of the upper terrace minus median of
  the lower terrace; the lower terrace starts where the tip sphere no longer reaches the
  edge, ``meta["reach"]`` plus two pixels, the upper one two pixels past it), ``step_overshoot``
  [m] (largest excess of the trace over the upper terrace right after the edge) and
  ``step_width_10_90`` [m] (10-90 % rise width of the mean trace line profile);
- for a sample with two materials on a flat surface: ``material_crosstalk`` [m], the
  apparent height change across the boundary (median right of it minus median left),
  and ``material_crosstalk_z_piezo`` [m], the same in the z-piezo position.
"""

from __future__ import annotations

import numpy as np

EDGE_BAND = 0.1  # fraction of the frame's width left out on each side of a material boundary


def _sides(frame, left_gap: float, right_gap: float):
    """Pixel columns left and right of the boundary x = 0, beyond the given gaps [m]."""
    return frame.x < -left_gap, frame.x > right_gap


def rise_width(x: np.ndarray, profile: np.ndarray, low: float, high: float) -> float:
    """10-90 % width [m] of a rising profile from ``low`` to ``high`` (linear interpolation
    of the first crossings)."""
    def crossing(level):
        above = np.flatnonzero(profile >= level)
        if not len(above) or above[0] == 0:
            return float(x[0]) if len(above) else float("nan")
        k = above[0]
        f = (level - profile[k - 1]) / (profile[k] - profile[k - 1])
        return float(x[k - 1] + f * (x[k] - x[k - 1]))

    span = high - low
    return crossing(low + 0.9 * span) - crossing(low + 0.1 * span)


def frame_metrics(frame) -> dict:
    topo = frame.channels["topography"]
    trace, retrace = topo[0], topo[1]
    err = trace - frame.truth
    out = {"rms_height_error": float(np.sqrt(np.mean(err**2))), "max_height_error": float(np.max(np.abs(err))),
           "trace_retrace_rms": float(np.sqrt(np.mean((trace - retrace) ** 2)))}
    kind = frame.meta["sample"].get("kind")
    pixel = frame.size[0] / len(frame.x)
    if kind == "step":
        left, right = _sides(frame, frame.meta["reach"] + 2 * pixel, 2 * pixel)
        if not left.any() or not right.any():
            return out  # the frame does not reach past the tip's footprint on both sides
        low, high = float(np.median(trace[:, left])), float(np.median(trace[:, right]))
        profile = np.mean(trace, axis=0)
        after = frame.x > 0
        out["step_height"] = high - low
        out["step_height_true"] = float(np.median(frame.truth[:, right]) - np.median(frame.truth[:, left]))
        out["step_overshoot"] = float(max(np.max(profile[after]) - high, 0.0))
        out["step_width_10_90"] = rise_width(frame.x, profile, low, high)
        out["step_width_10_90_true"] = rise_width(frame.x, np.mean(frame.truth, axis=0), float(np.median(frame.truth[:, left])),
                                                  float(np.median(frame.truth[:, right])))
    if kind == "domains":
        left, right = _sides(frame, EDGE_BAND * frame.size[0], EDGE_BAND * frame.size[0])
        out["material_crosstalk"] = float(np.median(trace[:, right]) - np.median(trace[:, left]))
        zp = frame.channels["z_piezo"][0]
        out["material_crosstalk_z_piezo"] = float(np.median(zp[:, right]) - np.median(zp[:, left]))
    return out
