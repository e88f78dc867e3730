"""The progress helper: one line per stage off a terminal, statuses by count at the end."""

from __future__ import annotations

from dockpose.cli.progress import compiling, fit_table, stage, status_counts, summary_line


def test_stage_plain_prints_one_line_with_count_and_rate(capsys):
    with stage("rendering", total=5, unit="frames") as advance:
        for _ in range(5):
            advance()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("rendering: 5/5 frames in ") and "frames/s" in err[0]


def test_stage_quiet_and_unknown_total(capsys):
    with stage("x", total=3, quiet=True) as advance:
        advance(3)
    assert capsys.readouterr().err == ""
    with stage("reading", total=None, unit="rows") as advance:
        advance(7)
    assert "reading: 7 rows in" in capsys.readouterr().err


def test_summary_line_counts_statuses_ok_first():
    line = summary_line("frames measured", ["inconsistent", "ok", "ok", "no_data", "ok"], 2.5)
    assert line == "done: 5 frames measured (ok 3, inconsistent 1, no_data 1) in 2.5 s"
    assert status_counts([]) == "none"


def test_compiling_announces_and_times_only_when_needed(capsys):
    with compiling("vision", needed=False):
        pass
    assert capsys.readouterr().err == ""
    with compiling("vision", needed=True, estimate_s=40.0):
        pass
    err = capsys.readouterr().err.strip().splitlines()
    assert "compiling the vision kernels" in err[0] and "40.0 s of CPU" in err[0]
    assert "cached" in err[0]
    assert err[1].startswith("compiled the vision kernels in ")


def test_fit_table_cuts_to_width_unless_wide():
    lines = ["a" * 150, "b" * 20]
    assert [len(x) for x in fit_table(lines)] == [100, 20]
    assert fit_table(lines, wide=True) == lines
