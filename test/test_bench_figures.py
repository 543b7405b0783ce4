"""A benchmark's figures beside their targets (ceilings and floors), and a printed section."""

from __future__ import annotations

from human_limits_ros.bench_figures import Figure, print_section


def test_a_figure_meets_its_ceiling_or_its_floor_and_says_so():
    assert Figure("latency", 5.0, "ms", 10.0).met and not Figure("latency", 12.0, "ms", 10.0).met
    assert Figure("poses", 2e5, "poses/s", 1e5, at_least=True).met
    assert not Figure("poses", 5e4, "poses/s", 1e5, at_least=True).met
    assert Figure("noted", 3.0, "").met  # no target: nothing to miss
    assert Figure("latency", 12.0, "ms", 10.0).line().split()[-4:] == ["target", "<=", "10", "MISSED"]
    assert Figure("poses", 2e5, "poses/s", 1e5, at_least=True).line().split()[-4:] == ["target", ">=", "100000", "ok"]
    assert "target" not in Figure("noted", 3.0, "").line()


def test_a_section_prints_its_title_figures_and_notes_and_returns_the_missed(capsys):
    missed = Figure("latency", 12.0, "ms", 10.0)
    rows = [Figure("poses", 2e5, "poses/s", 1e5, at_least=True), "a note", missed]
    assert print_section("the section", rows) == [missed]
    assert capsys.readouterr().out.splitlines() == ["the section", rows[0].line(), "  a note", missed.line()]
