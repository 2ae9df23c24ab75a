"""`format_rows`: the manifest's confidence threshold and the two output layouts, on hand-written rows."""

from __future__ import annotations

import numpy as np
import pytest

from service.pipeline import format_rows

PRED = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0], [10.0, 11.0, 12.0]], np.float32)
CONF = np.array([0.79, 0.8, 0.95, 0.1], np.float32)
MEASURED = np.array(
    [[0.5, 0.25, -1.0], [2.0, -3.0, 0.5], [9.0, 1.0, 0.0], [3.0, 3.0, 0.25], [4.0, -1.0, 0.0]], np.float32
)


def test_predicted_rows_are_the_ones_at_or_above_the_threshold_with_their_confidence() -> None:
    rows = format_rows("predicted", PRED, CONF, float(np.float32(0.8)), None)
    assert rows.dtype == np.float32
    np.testing.assert_array_equal(rows, np.array([[4, 5, 6, 0.8], [7, 8, 9, 0.95]], np.float32))  # 0.8 kept, 0.79 not
    assert format_rows("predicted", PRED, CONF, 0.96, None).shape == (0, 4)


@pytest.mark.parametrize("threshold", [0.5, 0.8])
def test_extended_rows_are_the_measured_points_flagged_0_then_the_kept_predictions_flagged_1(threshold: float) -> None:
    rows = format_rows("extended", PRED, CONF, float(np.float32(threshold)), MEASURED)
    kept = PRED[CONF >= np.float32(threshold)]
    n = len(MEASURED)  # 5 rows: not 3, so rows and columns cannot be confused
    assert rows.dtype == np.float32 and rows.shape == (n + len(kept), 4)
    np.testing.assert_array_equal(rows[:n], np.column_stack([MEASURED, np.zeros(n)]))
    np.testing.assert_array_equal(rows[n:], np.column_stack([kept, np.ones(len(kept))]))
