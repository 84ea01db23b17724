"""SUS and UEQ scoring (uadt_drake.analysis.questionnaires) on worked examples, and bad data."""

import csv
import math

import numpy as np
import pytest
from scipy import stats

from uadt_drake.analysis import DataError
from uadt_drake.analysis.examples import write_example_data
from uadt_drake.analysis.questionnaires import (UEQ_ITEMS, UEQ_REVERSED, UEQ_SCALE_ITEMS, UEQ_SCALES, analyze_sus,
                                                analyze_ueq, read_sus_csv, read_ueq_csv, sus_acceptability,
                                                sus_score, sus_scores, ueq_scores, ueq_transform)


def write_rows(path, header, rows):
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)
    return path


SUS_HEADER = ["participant"] + [f"q{i}" for i in range(1, 11)]
UEQ_HEADER = ["participant"] + [f"i{i}" for i in range(1, 27)]


# ------------------------------------------------------------------ SUS

def test_sus_worked_examples():
    assert sus_score([3] * 10) == 50.0
    assert sus_score([5, 1] * 5) == 100.0
    assert sus_score([1, 5] * 5) == 0.0
    # odd: (4-1)+(5-1)+(3-1)+(4-1)+(5-1) = 16; even: (5-2)+(5-1)+(5-3)+(5-2)+(5-2) = 15; 31 * 2.5
    assert sus_score([4, 2, 5, 1, 3, 3, 4, 2, 5, 2]) == 77.5
    np.testing.assert_allclose(sus_score([[3] * 10, [5, 1] * 5]), [50.0, 100.0])


def test_sus_scores_groups_and_statistics(tmp_path):
    path = write_rows(tmp_path / "sus.csv", ["participant", "condition"] + SUS_HEADER[1:], [
        ["P01", "teleoperated"] + [3] * 10,
        ["P02", "teleoperated"] + [5, 1] * 5,
        ["P03", "teleoperated"] + [4, 2, 5, 1, 3, 3, 4, 2, 5, 2],
        ["P01", "freehand"] + [1, 5] * 5,
    ])
    data = read_sus_csv(path)
    assert data.conditions == ["teleoperated"] * 3 + ["freehand"]
    results = sus_scores(data)
    np.testing.assert_allclose(results["scores"], [50.0, 100.0, 77.5, 0.0])
    tele = results["groups"]["teleoperated"]["score"]
    assert tele["n"] == 3
    assert tele["mean"] == pytest.approx((50 + 100 + 77.5) / 3)
    sd = np.std([50, 100, 77.5], ddof=1)
    assert tele["std"] == pytest.approx(sd)
    half = stats.t.ppf(0.975, 2) * sd / math.sqrt(3)
    assert (tele["ci_low"], tele["ci_high"]) == pytest.approx((tele["mean"] - half, tele["mean"] + half))
    assert results["groups"]["teleoperated"]["items"][0]["mean"] == pytest.approx(4.0)  # q1: 3, 5, 4
    assert results["groups"]["freehand"]["score"]["mean"] == 0.0
    assert [sus_acceptability(s) for s in (0, 49.9, 50, 69.9, 70, 100)] == [
        "not acceptable", "not acceptable", "marginal", "marginal", "acceptable", "acceptable"]


@pytest.mark.parametrize("rows, row, column", [
    ([["P01"] + [3] * 10, ["P02", 3, 3, 3, 6, 3, 3, 3, 3, 3, 3]], 3, "q4"),    # answer 6
    ([["P01"] + [3] * 10, ["P02", 3, 3, 3, 0, 3, 3, 3, 3, 3, 3]], 3, "q4"),    # answer 0
    ([["P01", 3, 3.5] + [3] * 8], 2, "q2"),                                    # non-integer
    ([["P01", 3, "x"] + [3] * 8], 2, "q2"),                                    # non-numeric
    ([["P01", 3, 3, ""] + [3] * 7], 2, "q3"),                                  # empty
    ([["", 3] + [3] * 9], 2, "participant"),                                   # no id
    ([["P01"] + [3] * 10, ["P01"] + [3] * 10], 3, "participant"),              # answered twice
])
def test_bad_sus_answers_raise_data_error_and_write_nothing(tmp_path, rows, row, column):
    path = write_rows(tmp_path / "sus.csv", SUS_HEADER, rows)
    out = tmp_path / "out"
    with pytest.raises(DataError) as excinfo:
        analyze_sus(path, out)
    error = excinfo.value
    assert (error.file, error.row, error.column) == (str(path), row, column)
    assert str(path) in str(error) and f"row {row}" in str(error) and repr(column) in str(error)
    assert not out.exists()


def test_sus_missing_column(tmp_path):
    path = write_rows(tmp_path / "sus.csv", [c for c in SUS_HEADER if c != "q7"], [["P01"] + [3] * 9])
    with pytest.raises(DataError, match="missing column") as excinfo:
        read_sus_csv(path)
    assert (excinfo.value.row, excinfo.value.column) == (1, "q7")


def test_sus_accepts_integral_decimals_extra_columns_and_any_order(tmp_path):
    header = ["Timestamp"] + list(reversed(SUS_HEADER))
    path = write_rows(tmp_path / "sus.csv", header, [["2024-01-01"] + list(reversed(["P01"] + ["4.0", 2] * 5))])
    data = read_sus_csv(path)
    np.testing.assert_array_equal(data.answers[0], [4, 2] * 5)
    assert data.participants == ["P01"] and data.conditions is None


# ------------------------------------------------------------------ UEQ

def test_ueq_item_assignment_and_polarity_match_the_handbook():
    # UEQ Handbook (Schrepp): scale -> items; 6 + 5 x 4 = 26 items, each once.
    assert UEQ_SCALE_ITEMS == {
        "Attractiveness": [1, 12, 14, 16, 24, 25], "Perspicuity": [2, 4, 13, 21],
        "Efficiency": [9, 20, 22, 23], "Dependability": [8, 11, 17, 19],
        "Stimulation": [5, 6, 7, 18], "Novelty": [3, 10, 15, 26]}
    # positive term printed on the left, e.g. 3 "creative - dull", 12 "good - bad"
    assert UEQ_REVERSED == [3, 4, 5, 9, 10, 12, 17, 18, 19, 21, 23, 24, 25]
    assert UEQ_ITEMS[0][:2] == ("annoying", "enjoyable") and UEQ_ITEMS[23][:2] == ("attractive", "unattractive")
    # half (attractiveness: 3 of 6) of every scale's items start with the positive term
    for scale, items in UEQ_SCALE_ITEMS.items():
        assert sum(i in UEQ_REVERSED for i in items) == len(items) // 2


def test_ueq_all_neutral_is_zero_everywhere():
    results = ueq_scores([[4] * 26] * 3)
    for scale in UEQ_SCALES:
        assert results["groups"]["all"]["scales"][scale]["mean"] == 0.0
        assert results["groups"]["all"]["scales"][scale]["std"] == 0.0
    assert all(d["mean"] == 0.0 for d in results["groups"]["all"]["items"])


def test_ueq_best_answers_and_extreme_right_answers():
    best = [1 if i in UEQ_REVERSED else 7 for i in range(1, 27)]
    scales = ueq_scores(best)["groups"]["all"]["scales"]
    assert all(scales[s]["mean"] == 3.0 for s in UEQ_SCALES)
    # ticking the right-most circle everywhere: +3 on normal items, -3 on reversed ones
    transformed = ueq_transform([[7] * 26])[0]
    assert all(transformed[i - 1] == (-3 if i in UEQ_REVERSED else 3) for i in range(1, 27))
    assert all(ueq_scores([7] * 26)["groups"]["all"]["scales"][s]["mean"] == 0.0 for s in UEQ_SCALES)


def test_ueq_hand_computed_polarity_case(tmp_path):
    answers = [4] * 26
    answers[3 - 1] = 2    # creative(1) .. dull(7), reversed: 4 - 2 = +2
    answers[10 - 1] = 1   # inventive .. conventional, reversed: +3
    answers[15 - 1] = 6   # usual .. leading edge, normal: 6 - 4 = +2
    answers[26 - 1] = 3   # conservative .. innovative, normal: -1
    answers[1 - 1] = 6    # annoying .. enjoyable, normal: +2
    answers[12 - 1] = 7   # good .. bad, reversed: -3
    path = write_rows(tmp_path / "ueq.csv", UEQ_HEADER, [["P01"] + answers])
    results = ueq_scores(read_ueq_csv(path))
    scales = results["groups"]["all"]["scales"]
    assert scales["Novelty"]["mean"] == pytest.approx((2 + 3 + 2 - 1) / 4)
    assert scales["Attractiveness"]["mean"] == pytest.approx((2 - 3) / 6)
    for scale in ("Perspicuity", "Efficiency", "Dependability", "Stimulation"):
        assert scales[scale]["mean"] == 0.0
    items = results["groups"]["all"]["items"]
    assert [items[i - 1]["mean"] for i in (1, 3, 10, 12, 15, 26)] == [2, 2, 3, -3, 2, -1]
    qualities = results["groups"]["all"]["qualities"]
    assert qualities["Hedonic quality"]["mean"] == pytest.approx(1.5 / 2)
    assert qualities["Pragmatic quality"]["mean"] == 0.0


def test_ueq_scale_confidence_interval():
    rows = []
    for v in (1, 2, 3):  # Attractiveness values 1, 2, 3 over three participants
        rows.append([(4 - v if i in UEQ_REVERSED else 4 + v) if i in UEQ_SCALE_ITEMS["Attractiveness"] else 4
                     for i in range(1, 27)])
    d = ueq_scores(rows)["groups"]["all"]["scales"]["Attractiveness"]
    assert (d["n"], d["mean"], d["std"]) == (3, pytest.approx(2.0), pytest.approx(1.0))
    half = stats.t.ppf(0.975, 2) / math.sqrt(3)
    assert (d["ci_low"], d["ci_high"]) == pytest.approx((2 - half, 2 + half))


@pytest.mark.parametrize("bad, column", [(0, "i5"), (8, "i5"), ("", "i5"), ("2.5", "i5")])
def test_bad_ueq_answers_raise_data_error_and_write_nothing(tmp_path, bad, column):
    row = ["P02"] + [4] * 26
    row[5] = bad  # i5
    path = write_rows(tmp_path / "ueq.csv", UEQ_HEADER, [["P01"] + [4] * 26, row])
    out = tmp_path / "out"
    with pytest.raises(DataError) as excinfo:
        analyze_ueq(path, out)
    error = excinfo.value
    assert (error.file, error.row, error.column) == (str(path), 3, column)
    assert str(path) in str(error) and "row 3" in str(error) and "'i5'" in str(error)
    assert not out.exists()


def test_ueq_missing_column(tmp_path):
    path = write_rows(tmp_path / "ueq.csv", UEQ_HEADER[:-1], [["P01"] + [4] * 25])
    with pytest.raises(DataError, match="missing column") as excinfo:
        analyze_ueq(path, tmp_path / "out")
    assert (excinfo.value.row, excinfo.value.column) == (1, "i26")
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ example data end to end

def test_example_questionnaires_give_figures_and_summaries(tmp_path):
    paths = write_example_data(tmp_path / "data", seed=0)
    out = tmp_path / "out"
    sus = analyze_sus(paths["sus"], out)
    ueq = analyze_ueq(paths["ueq"], out)
    expected = ["sus.png", "sus_scores.csv", "sus_summary.csv", "ueq.png", "ueq_scales.csv", "ueq_summary.csv"]
    assert sorted(p.name for p in out.iterdir()) == expected
    for name in ("sus.png", "ueq.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(sus["scores"]) == 10 and sus["groups"]["all"]["score"]["mean"] > 60
    assert all(ueq["groups"]["all"]["scales"][s]["mean"] > 0.8 for s in UEQ_SCALES)
    with open(out / "sus_scores.csv", newline="") as f:
        scores = [float(r["sus_score"]) for r in csv.DictReader(f)]
    np.testing.assert_allclose(scores, sus["scores"])
    with open(out / "ueq_summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    novelty = next(r for r in rows if r["kind"] == "scale" and r["name"] == "Novelty")
    assert float(novelty["mean"]) == pytest.approx(ueq["groups"]["all"]["scales"]["Novelty"]["mean"])
    assert sum(r["kind"] == "item" for r in rows) == 26
