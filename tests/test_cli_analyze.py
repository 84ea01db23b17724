"""`uadt-drake analyze emg|sus|ueq` on the example files the project generates."""

from pathlib import Path

from uadt_drake.analysis.examples import write_example_data
from uadt_drake.cli import main


def test_analyze_commands_turn_the_example_files_into_the_papers_figures(tmp_path, capsys):
    write_example_data(tmp_path / "data", seed=1)
    emg = sorted((tmp_path / "data" / "emg").glob("*.csv"))
    assert main(["analyze", "emg", *map(str, emg), "--out", str(tmp_path / "out")]) == 0
    assert main(["analyze", "sus", str(tmp_path / "data" / "sus.csv"), "--out", str(tmp_path / "out")]) == 0
    assert main(["analyze", "ueq", str(tmp_path / "data" / "ueq.csv"), "--out", str(tmp_path / "out")]) == 0
    for name in ("emg_rms.png", "emg_mdf.png", "emg_summary.csv", "sus.png", "sus_summary.csv", "ueq.png",
                 "ueq_summary.csv"):
        assert (tmp_path / "out" / name).stat().st_size > 0, name


def test_analyze_reports_bad_data_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "sus.csv"
    bad.write_text("participant,q1,q2,q3,q4,q5,q6,q7,q8,q9,q10\nP1,3,3,3,6,3,3,3,3,3,3\n")
    out = tmp_path / "out"
    assert main(["analyze", "sus", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "sus.csv" in err and "row 2" in err and "q4" in err
    assert not out.exists() or not any(Path(out).iterdir())


SHIPPED = Path(__file__).parent / "data" / "study_examples"


def test_shipped_example_files_are_what_the_fixture_generates(tmp_path):
    write_example_data(tmp_path, seed=0)
    shipped = sorted(p.relative_to(SHIPPED) for p in SHIPPED.rglob("*.csv"))
    assert shipped == sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*.csv"))
    for relative in shipped:
        assert (SHIPPED / relative).read_bytes() == (tmp_path / relative).read_bytes(), relative


def test_shipped_examples_give_the_three_figures(tmp_path):
    out = tmp_path / "figures"
    assert main(["analyze", "emg", *map(str, sorted((SHIPPED / "emg").glob("*.csv"))), "--out", str(out)]) == 0
    assert main(["analyze", "sus", str(SHIPPED / "sus.csv"), "--out", str(out)]) == 0
    assert main(["analyze", "ueq", str(SHIPPED / "ueq.csv"), "--out", str(out)]) == 0
    assert {p.name for p in out.glob("*.png")} >= {"emg_rms.png", "emg_mdf.png", "sus.png", "ueq.png"}
