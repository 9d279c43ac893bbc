"""Which figures the report draws: an output that never scatters gets none, consecutive histogram times
with the same samples share a PDF panel, and the report's notes say both."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fmuq.report import distributions, temporal
from fmuq.report.drawing import HEAT_MAP_SHARE, plan_figures
from fmuq.report.figures import SAME_PDF
from test_report import uniform_case  # noqa: F401  (fixture)


def _with_second_time(stats, shift_in_std: float):
    """The samples at the second stored time replaced by the first time's, shifted by shift_in_std stds."""
    out = stats.copy(deep=True)
    s = out["samples"].values[0]                       # output y: (pdf_time, sample)
    s[1] = s[0] + shift_in_std * s[0].std()
    return out


def test_same_samples_share_a_panel_and_the_notes_say_so(uniform_case):  # noqa: F811
    _, stats = uniform_case
    times = [float(t) for t in stats["pdf_time"].values]
    for shift, panels in ((0.3 * SAME_PDF, 1), (3 * SAME_PDF, 2)):
        changed = _with_second_time(stats, shift)
        fig = distributions(changed, "y", times)
        visible = [ax for ax in fig.axes if ax.get_visible()]
        assert len(visible) == panels
        _, notes = plan_figures(changed, times, Path("figures"))
        shared = [n for n in notes if "one PDF panel" in n]
        if panels == 1:
            assert visible[0].get_title() == f"t = {times[0]:g}, {times[1]:g} s"
            assert shared == [f"y: one PDF panel each for t = {times[0]:g}, {times[1]:g} s (the samples there "
                              f"agree within 1 % of the std)"]
        else:
            assert [ax.get_title() for ax in visible] == [f"t = {t:g} s" for t in times] and not shared
    assert len([ax for ax in distributions(stats, "y", times).axes if ax.get_visible()]) == 2   # b(t) differs


def test_an_output_that_never_scatters_gets_no_figure_and_a_note(uniform_case):  # noqa: F811
    _, stats = uniform_case
    flat = stats.copy(deep=True)
    flat["std"].values[:] = 1e-13 * np.abs(flat["mean"].values).max()     # round-off spread everywhere
    jobs, notes = plan_figures(flat, [0.2], Path("figures"))
    assert not [j for j in jobs if j.output == "y"]
    assert any(n.startswith("y does not scatter at any time") for n in notes)
    jobs, _ = plan_figures(stats, [0.2], Path("figures"))
    assert {j.kind for j in jobs if j.output == "y"} == {"temporal", "distributions"}


def test_an_output_that_scatters_only_briefly_gets_no_heat_map_and_a_note(uniform_case):  # noqa: F811
    """Under HEAT_MAP_SHARE of the times scattering: the heat map would show nothing but the nominal line."""
    _, stats = uniform_case
    times = np.linspace(float(stats["time"].values[0]), float(stats["time"].values[-1]), 201)
    fine = stats.interp(time=times)
    assert 1 / 201 < HEAT_MAP_SHARE < 3 / 201
    for scattering, heat in ((1, False), (3, True)):          # 0.5 % and 1.5 % of the 201 times
        brief = fine.copy(deep=True)
        keep = np.zeros(len(times), bool)
        keep[100:100 + scattering] = True
        std = brief["std"].values
        std[:, ~keep] = 1e-13 * np.abs(brief["mean"].values[:, ~keep])     # round-off elsewhere
        jobs, notes = plan_figures(brief, [0.2], Path("figures"))
        (job,) = [j for j in jobs if j.kind == "temporal"]
        assert job.heat is heat
        said = [n for n in notes if "no density heat map" in n]
        assert said == ([] if heat else [f"y: scatters at 1 of 201 times only: no density heat map in the temporal "
                                         f"figure (it would show the spread on about {600 / 201:.0f} of its 600 "
                                         "pixel columns; the bands, error bars and PDFs show it)"])
        fig = temporal(brief, "y", job.times, job.heat)
        assert len(fig.axes) == (3 if heat else 1)                 # evolution, heat map and its colour bar
