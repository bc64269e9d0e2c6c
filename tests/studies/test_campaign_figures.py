"""The atlas figures of a campaign (:mod:`studies.campaign_figures`): readable labels."""

from __future__ import annotations

import itertools

from matplotlib.backends.backend_agg import FigureCanvasAgg

from studies import campaign_figures
from studies.campaign_spec import parse_spec

DESIGNS = ["ASMCA/wls", "ASMCA/wpi", "NSMCA/wls", "NSMCA/qp-osqp", "ASMCA/seqdesat"]


def test_five_designs_without_axes_get_x_labels_that_do_not_overlap(tmp_path, monkeypatch):
    # Issue 22: atlas_rmse_theta.png's design names ran into each other with five designs.
    spec = parse_spec({"base": "ch6-case2/info", "designs": DESIGNS})
    rows = [{"point": "0", "design": d, "completed": "1", "rmse_theta": "0.01"}
            for d in DESIGNS]
    figures = []
    monkeypatch.setattr(campaign_figures, "save_figure",
                        lambda fig, path: figures.append(fig) or path)
    campaign_figures.atlas_figures(spec, rows, tmp_path)
    assert len(figures) == 2
    for fig in figures:
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        renderer = canvas.get_renderer()
        ax = fig.axes[0]
        boxes = [label.get_window_extent(renderer) for label in ax.get_xticklabels()
                 if label.get_text()]
        assert [label.get_text() for label in ax.get_xticklabels()] == DESIGNS
        for one, two in itertools.combinations(boxes, 2):
            assert not one.overlaps(two)
