"""The paper's figures are three studies with the paper's axes; experiment runs them."""

from __future__ import annotations

import msgspec
import pytest

from swarmctl.sim.algorithms import usable
from swarmctl.sim.experiment import FIGURES, STUDIES, figure_study
from swarmctl.sim.study import StudyError
from tests.conftest import REPO


@pytest.mark.parametrize("figure", sorted(FIGURES))
def test_each_figure_is_a_study_of_the_papers_three_axes(paper, figure):
    study = figure_study(figure, paper, seeds=20, studies=REPO / STUDIES)
    assert study.events == (FIGURES[figure],)
    assert study.algorithms == ("vf", "vf-coverage", "virfid", "rw", "rw-correlated")
    axes = {s.name: [v for p in s.points for _, v in p.values] for s in study.sweeps}
    assert axes == {
        "uav_count": list(range(10, 101, 10)),
        "speed": [5, 10, 15, 20, 25],
        "event_duration": [10, 20, 30, 40, 50, 60],
    }
    assert study.seeds == tuple(range(20)) and len(study.run_keys()) == 21 * 5 * 20
    assert study.sweeps[0].points[3].config.uav.count == 40  # the point's own config
    assert study.sweeps[0].points[3].config.vf == paper.vf  # on the given base


def test_figures_plot_coverage_mode_only_where_the_config_has_it(paper, live):
    assert usable(paper) == ["vf", "vf-coverage", "virfid", "rw", "rw-correlated"]
    bare = msgspec.structs.replace(live, coverage=None)
    assert "vf-coverage" not in usable(bare)
    study = figure_study(11, bare, seeds=2, studies=REPO / STUDIES)
    assert list(study.algorithms) == usable(bare)


def test_a_figure_study_about_other_events_is_refused(paper, tmp_path):
    text = (REPO / STUDIES / "fig11.yaml").read_text()
    (tmp_path / "fig11.yaml").write_text(text.replace("events: [static]", "events: [mobile]"))
    with pytest.raises(StudyError, match=r"Fig\. 11 is about static events"):
        figure_study(11, paper, seeds=2, studies=tmp_path)
