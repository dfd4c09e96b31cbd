"""The run figures' one-pass layout (:mod:`pmoloc.analysis.plots.runs`): no layout engine (one
draw per ``savefig``), and every axes with its tick labels, labels and legend inside the
figure, the rows apart, the axes aligned in one column."""

from __future__ import annotations

import io

import numpy as np
import pytest
from matplotlib.figure import Figure

from pmoloc.analysis import plots


def _tracking() -> Figure:
    t = np.arange(1, 61) * 0.1
    ref = np.repeat([82.8, 35.1, 5.3], 20)
    return plots.tracking_figure(
        t,
        ref,
        ref + 1.0,
        ref * 0.9,
        ref * 0.95,
        [1.5, 1.9, 1.3],
        title="PMOLOC on simulated actuator A",
        iteration=np.repeat(np.arange(3), 20),
    )


def _model() -> Figure:
    it = np.arange(4)
    return plots.model_figure(
        it,
        nlpd={"angle": [-3, -3.5, -4, -4.1], "pressure": [-4, -4, -4.5, -4.6]},
        rmse={"angle (°)": [2, 1.5, 1, 1], "pressure (kPa)": [0.3, 0.3, 0.2, 0.2]},
        coverage={"angle": [0.5, 0.8, 0.9, 1.0], "both": [1, 1, 0.9, 0.95]},
        predicted_sd={"angle (°)": [1, 1, 1, 1], "pressure (kPa)": [0.4, 0.4, 0.4, 0.4]},
        title="PMOLOC on simulated actuator A",
    )


@pytest.mark.parametrize("make", [_tracking, _model])
def test_a_run_figure_is_laid_out_inside_itself_in_one_column(make) -> None:
    fig = make()
    assert fig.get_layout_engine() is None  # savefig draws once
    fig.savefig(io.BytesIO(), format="png", dpi=plots.SAVE_DPI)
    renderer = fig.canvas.get_renderer()
    page = fig.bbox
    boxes = []
    for ax in fig.axes:
        box = ax.get_tightbbox(renderer)  # the axes, its ticks, labels and legend
        assert page.x0 <= box.x0 and box.x1 <= page.x1, (box, page)
        assert page.y0 <= box.y0 and box.y1 <= page.y1, (box, page)
        boxes.append(box)
    for upper, lower in zip(boxes, boxes[1:], strict=False):
        assert lower.y1 <= upper.y0  # rows apart: no label over the next panel
    lefts = {round(ax.get_position().x0, 6) for ax in fig.axes}
    widths = {round(ax.get_position().width, 6) for ax in fig.axes}
    assert len(lefts) == 1 and len(widths) == 1  # aligned like a gridspec column
    assert fig.axes[0].get_position().width > 0.6  # the legends take the margin, not the data
