"""sEMG analysis (uadt_drake.analysis.emg) against known answers, and its bad-data errors."""

import csv

import numpy as np
import pytest

from uadt_drake.analysis import DataError
from uadt_drake.analysis.emg import (CHANNEL_COLUMNS, EmgFeatures, EmgRecording, analyze_emg, compare_conditions,
                                     median_frequency, normalise, read_myo_csv, recording_features, segment_rms,
                                     segments, welch_nperseg)
from uadt_drake.analysis.examples import EMG_FREQ_HZ, FLEXORS, TELEOP_SHIFT_HZ, write_example_data

FS = 200.0


def write_myo(path, t, emg, time_column="timestamp", channels=CHANNEL_COLUMNS):
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow([time_column] + list(channels))
        for ti, row in zip(t, emg):
            writer.writerow([repr(float(ti))] + [repr(float(v)) for v in row])
    return path


def noise_recording(seconds=2.0, fs=FS, seed=0):
    n = int(seconds * fs)
    return np.arange(n) / fs, np.random.default_rng(seed).standard_normal((n, 8))


# ------------------------------------------------------------------ features, known answers

@pytest.mark.parametrize("f0", [12.0, 25.0, 37.5, 50.0, 63.0, 85.0])
def test_sine_median_frequency_within_resolution(f0):
    n = int(0.5 * FS)
    t = np.arange(n) / FS
    resolution = FS / welch_nperseg(n)  # 4 Hz
    x = 7.0 * np.sin(2 * np.pi * f0 * t + 0.4)
    assert abs(median_frequency(x, FS) - f0) <= resolution
    # per channel along axis 0, and independent of the amplitude and a DC offset (detrended)
    both = median_frequency(np.column_stack([x, 0.1 * x + 30.0]), FS)
    assert both.shape == (2,)
    assert np.all(np.abs(both - f0) <= resolution)


def test_sine_median_frequency_other_rate():
    fs = 1000.0
    t = np.arange(500) / fs
    assert abs(median_frequency(np.sin(2 * np.pi * 120.0 * t), fs) - 120.0) <= fs / welch_nperseg(500)


def test_white_noise_median_frequency_is_quarter_fs():
    t, x = noise_recording(seconds=10.0)
    features = recording_features(EmgRecording(t=t, emg=x, fs=FS))
    assert features.n_segments == 20
    # flat spectrum: half the power below fs/4 (within one 4 Hz bin, per channel and overall)
    assert abs(np.mean(features.mdf) - FS / 4) <= FS / welch_nperseg(100)
    assert np.all(np.abs(features.mdf - FS / 4) <= 2 * FS / welch_nperseg(100))


def test_zero_signal_has_no_median_frequency():
    assert np.isnan(median_frequency(np.zeros(100), FS))


def test_rms_of_sine_constant_and_square_wave():
    t = np.arange(100) / FS  # 500 ms: a whole number of periods at 10 Hz
    amplitude = 3.0
    assert segment_rms(amplitude * np.sin(2 * np.pi * 10.0 * t)) == pytest.approx(amplitude / np.sqrt(2), rel=1e-12)
    assert segment_rms(np.full(100, -2.5)) == pytest.approx(2.5)
    square = amplitude * np.sign(np.sin(2 * np.pi * 10.0 * t + 0.1))
    assert segment_rms(square) == pytest.approx(amplitude)
    np.testing.assert_allclose(segment_rms(np.column_stack([np.full(100, 1.0), np.full(100, 4.0)])), [1.0, 4.0])


def test_segments_are_non_overlapping_500ms_and_drop_the_tail():
    t, x = noise_recording(seconds=1.27)
    rec = EmgRecording(t=t, emg=x, fs=FS)
    segs = segments(rec)
    assert segs.shape == (2, 100, 8)
    np.testing.assert_array_equal(segs[1], x[100:200])
    features = recording_features(rec)
    np.testing.assert_allclose(features.rms, np.mean([segment_rms(s) for s in segs], axis=0))


# ------------------------------------------------------------------ reading

def test_read_myo_csv_seconds_ms_us_and_extra_columns(tmp_path):
    t, x = noise_recording(seconds=1.0)
    t = t + 1234.5  # any origin
    rec = read_myo_csv(write_myo(tmp_path / "s.csv", t, x), participant="P01", condition="freehand")
    assert rec.emg.shape == (200, 8) and rec.fs == pytest.approx(FS)
    assert rec.t[0] == 0.0 and rec.participant == "P01" and rec.condition == "freehand"
    np.testing.assert_allclose(rec.emg, x)
    assert read_myo_csv(write_myo(tmp_path / "ms.csv", t * 1e3, x, "timestamp_ms")).fs == pytest.approx(FS)
    assert read_myo_csv(write_myo(tmp_path / "us.csv", t * 1e6, x, "timestamp_us")).fs == pytest.approx(FS)
    # columns in another order, upper case, an unrelated extra column
    path = tmp_path / "reordered.csv"
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["EMG8", "quat_w"] + [c.upper() for c in CHANNEL_COLUMNS[:7]] + [" Timestamp "])
        for ti, row in zip(t, x):
            writer.writerow([row[7], 1.0] + list(row[:7]) + [ti])
    np.testing.assert_allclose(read_myo_csv(path).emg, x)


def assert_data_error(excinfo, path, row, column):
    error = excinfo.value
    message = str(error)
    assert str(path) in message
    assert error.file == str(path)
    assert error.row == row and f"row {row}" in message
    assert error.column == column and repr(column) in message


def make_pair_files(folder, bad_name, bad_writer):
    """A good P01 pair and P02 pair, then P02's teleoperated file rewritten by bad_writer."""
    folder.mkdir()
    t, x = noise_recording(seconds=1.0)
    files = []
    for participant in ("P01", "P02"):
        for condition in ("freehand", "teleoperated"):
            files.append(write_myo(folder / f"{participant}_{condition}.csv", t, x))
    bad = folder / bad_name
    bad_writer(bad, t, x)
    return files, bad


def _missing_timestamp(path, t, x):
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CHANNEL_COLUMNS)
        writer.writerows(x.tolist())


def _seven_channels(path, t, x):
    write_myo(path, t, x[:, :7], channels=CHANNEL_COLUMNS[:7])


def _non_monotonic(path, t, x):
    t = t.copy()
    t[10] = t[8]  # row 12 (header row 1, sample i at row i + 2) goes back in time
    write_myo(path, t, x)


def _repeated(path, t, x):
    t = t.copy()
    t[20] = t[19]
    write_myo(path, t, x)


def _non_numeric(path, t, x):
    write_myo(path, t, x)
    lines = path.read_text().splitlines()
    fields = lines[4].split(",")
    fields[3] = "abc"  # emg3 of row 5
    lines[4] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def _non_finite(path, t, x):
    x = x.copy()
    x[6, 7] = np.inf  # emg8 of row 8
    write_myo(path, t, x)


def _too_short(path, t, x):
    write_myo(path, t[:60], x[:60])  # 300 ms at 200 Hz


def _epoch_us_labelled_seconds(path, t, x):
    write_myo(path, 1.6e15 + t * 1e6, x)  # Myo epoch-µs stamps under a "timestamp" (s) header


@pytest.mark.parametrize("writer, row, column", [
    (_missing_timestamp, 1, "timestamp"),
    (_seven_channels, 1, "emg8"),
    (_non_monotonic, 12, "timestamp"),
    (_repeated, 22, "timestamp"),
    (_non_numeric, 5, "emg3"),
    (_non_finite, 8, "emg8"),
    (_too_short, 61, "timestamp"),
    (_epoch_us_labelled_seconds, 3, "timestamp"),
])
def test_bad_myo_files_raise_data_error_and_write_nothing(tmp_path, writer, row, column):
    files, bad = make_pair_files(tmp_path / "in", "P02_teleoperated.csv", writer)
    with pytest.raises(DataError) as excinfo:
        read_myo_csv(bad)
    assert_data_error(excinfo, bad, row, column)
    out = tmp_path / "out"
    with pytest.raises(DataError) as excinfo:
        analyze_emg(files, out)
    assert_data_error(excinfo, bad, row, column)
    assert not out.exists()


def test_file_names_must_tag_participant_and_both_conditions(tmp_path):
    files, _ = make_pair_files(tmp_path / "in", "P02_teleoperated.csv", lambda p, t, x: write_myo(p, t, x))
    out = tmp_path / "out"
    odd = tmp_path / "in" / "P03_robot.csv"
    odd.write_bytes(files[0].read_bytes())
    with pytest.raises(DataError, match="file name") as excinfo:
        analyze_emg(files + [odd], out)
    assert excinfo.value.file == str(odd)
    with pytest.raises(DataError, match="no teleoperated recording") as excinfo:
        analyze_emg(files[:3], out)
    assert excinfo.value.file == str(files[2])
    assert not out.exists()


# ------------------------------------------------------------------ normalisation, statistics

def synthetic_features(n_participants=6, seed=1):
    rng = np.random.default_rng(seed)
    items = []
    for p in range(n_participants):
        gain = rng.uniform(0.5, 3.0, 8)
        fh = gain * rng.uniform(1.0, 2.0, 8)
        te = fh * np.where(np.arange(8) < 4, 0.5, 0.9)  # channels 1-4 lower when teleoperated
        for condition, rms in (("freehand", fh), ("teleoperated", te)):
            items.append((f"P{p}", condition, EmgFeatures(segment_rms=rms[None], segment_mdf=rms[None] * 10,
                                                          rms=rms, mdf=rms * 10)))
    return items


def test_participant_max_normalisation_puts_each_channel_max_at_one():
    items = synthetic_features()
    values = {(p, c): f.rms for p, c, f in items}
    norm = normalise(values, "participant_max")
    for participant in {p for p, _ in values}:
        stacked = np.stack([norm[(participant, c)] for c in ("freehand", "teleoperated")])
        np.testing.assert_allclose(stacked.max(axis=0), 1.0)
        # ratios within the participant are preserved
        np.testing.assert_allclose(norm[(participant, "teleoperated")] / norm[(participant, "freehand")],
                                   values[(participant, "teleoperated")] / values[(participant, "freehand")])
    group = normalise(values, "channel_max")
    np.testing.assert_allclose(np.max(np.stack(list(group.values())), axis=0), 1.0)
    np.testing.assert_allclose(normalise(values, "none")[("P0", "freehand")], values[("P0", "freehand")])
    dead = normalise({("P0", "freehand"): np.zeros(8), ("P0", "teleoperated"): np.zeros(8)})
    assert np.all(np.isnan(dead[("P0", "freehand")]))


def test_compare_conditions_means_and_wilcoxon():
    results = compare_conditions(synthetic_features(), normalisation="participant_max")
    assert results["participants"] == [f"P{i}" for i in range(6)]
    rms = results["rms"]
    np.testing.assert_allclose(rms["freehand"]["mean"], 1.0)
    np.testing.assert_allclose(rms["teleoperated"]["mean"], [0.5] * 4 + [0.9] * 4)
    np.testing.assert_allclose(rms["teleoperated"]["std"], 0.0, atol=1e-12)
    # six participants all lower: exact two-sided signed-rank p = 2 / 2**6
    np.testing.assert_allclose(rms["wilcoxon"]["p"], 2 / 2 ** 6)
    np.testing.assert_array_equal(rms["wilcoxon"]["n_pairs"], 6)
    assert results["mdf"]["teleoperated"]["values"].shape == (6, 8)
    # raw values are kept alongside
    fh_raw = np.stack([f.rms for p, c, f in synthetic_features() if c == "freehand"])
    np.testing.assert_allclose(results["rms_raw"]["freehand"]["mean"], fh_raw.mean(axis=0))


def test_compare_conditions_rejects_duplicates_and_unknown_conditions():
    items = synthetic_features(2)
    with pytest.raises(ValueError, match="two recordings"):
        compare_conditions(items + items[:1])
    p, _, f = items[0]
    with pytest.raises(ValueError, match="condition"):
        compare_conditions([(p, "robot", f)])


# ------------------------------------------------------------------ example data end to end

def test_example_data_gives_figures_and_summary(tmp_path):
    paths = write_example_data(tmp_path / "data", seed=0)
    assert len(paths["emg"]) == 6
    rec = read_myo_csv(paths["emg"][0])
    assert rec.fs == pytest.approx(200.0) and rec.duration == pytest.approx(5.0)
    out = tmp_path / "out"
    results = analyze_emg(paths["emg"], out)
    for name in ("emg_summary.csv", "emg_features.csv", "emg_rms.png", "emg_mdf.png"):
        assert (out / name).stat().st_size > 0
    assert (out / "emg_rms.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["emg_summary.csv", "emg_features.csv", "emg_rms.png", "emg_mdf.png"])  # no temporaries left
    assert results["participants"] == ["P01", "P02", "P03"]
    # the generator's known content comes back: flexor channels 2-5 lower RMS, higher MDF
    rms, mdf = results["rms"], results["mdf"]
    assert np.all(rms["teleoperated"]["mean"][FLEXORS] < 0.7)
    np.testing.assert_allclose(rms["freehand"]["mean"][FLEXORS], 1.0)
    np.testing.assert_allclose(mdf["teleoperated"]["mean"][FLEXORS], 1.0)
    fh_hz = results["mdf_hz"]["freehand"]["mean"]
    te_hz = results["mdf_hz"]["teleoperated"]["mean"]
    assert np.all(np.abs(fh_hz - EMG_FREQ_HZ) <= 4.0)
    assert np.all(np.abs(te_hz[FLEXORS] - (EMG_FREQ_HZ[FLEXORS] + TELEOP_SHIFT_HZ)) <= 4.0)
    with open(out / "emg_summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 * 8
    row = next(r for r in rows if r["feature"] == "rms" and r["channel"] == "3")
    assert float(row["freehand_mean"]) == pytest.approx(1.0)
    assert float(row["teleoperated_mean"]) == pytest.approx(rms["teleoperated"]["mean"][2])
    assert float(row["wilcoxon_p"]) == pytest.approx(0.25)  # 3 pairs, all in one direction
