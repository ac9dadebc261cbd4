"""One quick demo run shared by the report's tests (a demo takes seconds: run it once)."""

import os
from dataclasses import dataclass, field
from pathlib import Path

import pytest

import trusbot.report.figures as figures
from trusbot.report.demo import run_demo


@dataclass
class DemoRun:
    """A quick demo (seed 3), with what its run showed on the way.

    ``progress``: its ``progress(done, total)`` calls; ``legend_overlaps``: per figure file, the
    panels a legend of it covers (recorded from the artists as the figure was saved).
    """

    out: Path
    results: dict
    progress: list = field(default_factory=list)
    legend_overlaps: dict = field(default_factory=dict)


@pytest.fixture(scope="session")
def quick_demo(tmp_path_factory) -> DemoRun:
    out = tmp_path_factory.mktemp("demo")
    run = DemoRun(out=out, results={})
    real_save = figures.save

    def recording_save(fig, path):
        fig.canvas.draw()
        legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
        panels = [ax for ax in fig.axes if ax.get_visible()]
        run.legend_overlaps[os.path.basename(str(path))] = [
            (ax.get_title() or ax.get_label()) for leg in legends for ax in panels
            if leg.get_window_extent().overlaps(ax.get_window_extent())]
        return real_save(fig, path)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(figures, "save", recording_save)
        run.results = run_demo(out, rng=3, quick=True,
                               progress=lambda done, total: run.progress.append((done, total)))
    return run
