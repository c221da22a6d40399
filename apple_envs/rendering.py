"""Drawing shared by the environments' ``render_mode="rgb_array"``: a sensor trail coloured by prediction confidence."""

from __future__ import annotations

import cv2
import numpy as np

COLOR_SENSOR = (0, 85, 255)
COLOR_CONFIDENT = np.array([0, 200, 0], dtype=np.float64)
COLOR_WRONG = np.array([200, 0, 0], dtype=np.float64)
COLOR_NO_PREDICTION = (160, 160, 160)


def confidence_color(correct_label_prob: float) -> tuple[int, int, int]:
    """Red for a prediction that gives the true label probability 0, green for 1; grey when there is no prediction."""
    if not np.isfinite(correct_label_prob):
        return COLOR_NO_PREDICTION
    quality = float(np.clip(correct_label_prob, 0.0, 1.0))
    red, green, blue = (int(c) for c in quality * COLOR_CONFIDENT + (1.0 - quality) * COLOR_WRONG)
    return red, green, blue


def draw_sensor_trail(
    frame: np.ndarray,
    past_boxes: np.ndarray,
    past_qualities: np.ndarray,
    current_box: np.ndarray,
    caption: str | None = None,
    trail_opacity: float = 0.35,
) -> np.ndarray:
    """Draw the past sensor footprints filled by confidence, the current one outlined, and an optional caption.

    :param frame: RGB uint8 image to draw on (modified and returned).
    :param past_boxes: ``(k, 4)`` boxes ``(left, top, right, bottom)`` in frame pixels, oldest first.
    :param past_qualities: ``(k,)`` probability of the true label predicted at each past footprint (NaN: none).
    :param current_box: ``(4,)`` box of the current footprint.
    :param caption: Text drawn in the top-left corner, e.g. the current prediction.
    """
    if len(past_boxes) > 0:
        overlay = frame.copy()
        for box, quality in zip(np.round(past_boxes).astype(int), past_qualities, strict=False):
            cv2.rectangle(overlay, (box[0], box[1]), (box[2], box[3]), confidence_color(quality), thickness=-1)
        frame = cv2.addWeighted(overlay, trail_opacity, frame, 1.0 - trail_opacity, 0.0)
    box = np.round(current_box).astype(int)
    thickness = max(1, frame.shape[1] // 128)
    cv2.rectangle(frame, (box[0], box[1]), (box[2], box[3]), COLOR_SENSOR, thickness=thickness)
    if caption:
        # White on a translucent dark band (an outline drawn thicker would not line up, as Hershey glyphs widen
        # with thickness); the band dims what lies under it rather than hiding it.
        scale = max(frame.shape[1] / 400, 0.4)
        (width, height), baseline = cv2.getTextSize(caption, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        band = frame[: height + baseline + 4, : width + 4]
        band[:] = (band * 0.4).astype(np.uint8)
        cv2.putText(frame, caption, (2, height + 2), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return frame
