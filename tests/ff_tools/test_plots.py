"""ff_tools.plots: the experiment figures (the demo's), from series built here."""

from __future__ import annotations

import numpy as np

from ff_tools import plots


def test_plot_writes_an_axis_and_a_joint_figure_each(tmp_path, monkeypatch):
    t = list(np.linspace(0.0, 2.0, 201))
    s = plots.Series(flange_t=t, flange_xyz=[(0.1 * v, 0.0, 0.5) for v in t], force_t=t,
                     force_xyz=[(20.0 if 0.5 < v < 1.5 else 0.0, 0.0, 0.0) for v in t],
                     joint_t=t, joints=[[0.01 * v] * 6 for v in t], moment_t=t,
                     moments=[[0.0, 0.0, 0.0, 0.1, 0.2, 0.3] for _ in t],
                     push_t=[0.5, 1.5], push=[[20.0, 0, 0, 0, 0, 0], [0.0] * 6],
                     goals={"g": plots.Goal("g", 0.2, 1.9, "canceled", [0.3], [[1.0] * 6])})
    import matplotlib.pyplot as plt

    titles = []
    real_close = plt.close

    def close(fig=None):
        titles.append([ax.get_title() for ax in fig.axes])
        real_close(fig)

    monkeypatch.setattr(plt, "close", close)
    paths = plots.plot(s, tmp_path)
    assert [p.name for p in paths] == ["axis_X.png", "axis_Y.png", "axis_Z.png",
                                       "joint_JT4.png", "joint_JT5.png", "joint_JT6.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
    assert titles[0] == ["X: flange position and base-frame force (goals shaded)", ""]
    assert titles[5] == ["JT6: joint angle and reduced moment (goals shaded)", ""]
