"""A virtual NDI Aurora: two electromagnetic position sensors on the forceps shaft.

The real tracker reports each sensor's position at ~40 Hz with ~0.5 mm RMS noise (FACTS.md,
"NDI Aurora", unverified datasheet values). ``VirtualAurora.sample`` resamples a simulated
tip trajectory at that rate and adds that noise; ``acceleration_rms`` turns positions into
the paper's metric, RMS ||a|| (section III-A), the way one would from a real Aurora export,
and ``read_aurora_csv`` reads such an export so real data goes through the same function.

Filtering (``method="savgol"``, the default): positions sampled at 40 Hz are differentiated
twice; done raw, 0.1 mm of noise already becomes ~0.4 m/s^2 of acceleration. Instead each
axis goes through a Savitzky-Golay second derivative (scipy.signal.savgol_filter, deriv=2,
polyorder 3, window ``window_s`` = 0.5 s, i.e. 21 samples at 40 Hz, mode "interp" at the
ends, delta = the median of the real sample intervals); half a window at each end of the
record is left out of the RMS (the one-sided fits there amplify noise). That is a local cubic least-squares
fit: a low-pass differentiator whose pass band is ~0-2 Hz (98.9 % of voluntary motion power
lies below 2 Hz, Riviere 1997); 8-12 Hz tremor is attenuated by it, not removed.
The noise floor for white position noise of RMS ``noise_rms`` (3-D) is
``noise_rms * ||h||_2`` with h the filter's coefficients (delta included) (``noise_floor``): about
1.1e-2 m/s^2 for 0.5 mm at 40 Hz with the default window. ``method="gradient"``
(numpy.gradient twice on the real timestamps, unfiltered) is there for comparison.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from scipy.signal import savgol_coeffs, savgol_filter

DEFAULT_OFFSETS_F = (np.array([-0.03, 0.0, 0.0]), np.array([-0.08, 0.0, 0.0]))
"""Two sensors on the shaft, 30 mm and 80 mm behind the tip (x_F points to the tip)."""

SAVGOL_WINDOW_S = 0.5
SAVGOL_POLYORDER = 3


class VirtualAurora:
    """Sensors fixed in the tip frame F, sampled at ``rate_hz`` with Gaussian noise.

    Args:
        offsets_F: positions of the sensors in F (m), a list of (3,) arrays.
        rate_hz: tracker update rate (Hz).
        noise_rms: RMS of the 3-D position error (m); each axis gets noise_rms / sqrt(3).
        seed: seed of the noise generator.
    """

    def __init__(self, offsets_F=DEFAULT_OFFSETS_F, rate_hz: float = 40.0, noise_rms: float = 0.5e-3,
                 seed: int | None = 0):
        self.offsets_F = [np.asarray(o, dtype=float).reshape(3) for o in offsets_F]
        if not rate_hz > 0:
            raise ValueError(f"VirtualAurora: rate_hz must be > 0, got {rate_hz}")
        if not noise_rms >= 0:
            raise ValueError(f"VirtualAurora: noise_rms must be >= 0, got {noise_rms}")
        self.rate_hz = float(rate_hz)
        self.noise_rms = float(noise_rms)
        self._rng = np.random.default_rng(seed)

    def sensor_positions(self, p_WF: np.ndarray, R_WF: np.ndarray) -> np.ndarray:
        """(S, N, 3) noise-free sensor positions p_WF + R_WF @ offset."""
        return np.stack([p_WF + R_WF @ o for o in self.offsets_F])

    def sample(self, t: np.ndarray, p_WF: np.ndarray, R_WF: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Resamples the trajectory (t (N,), p_WF (N, 3), R_WF (N, 3, 3)) at the tracker rate.

        Returns (t_s (M,), p (S, M, 3)): linear interpolation of each sensor's true position
        at t_s = t[0] + k / rate_hz, plus the tracker noise."""
        t = np.asarray(t, dtype=float)
        true = self.sensor_positions(np.asarray(p_WF, float), np.asarray(R_WF, float))
        t_s = t[0] + np.arange(int(np.floor((t[-1] - t[0]) * self.rate_hz + 1e-9)) + 1) / self.rate_hz
        p = np.empty((len(self.offsets_F), len(t_s), 3))
        for s in range(len(self.offsets_F)):
            for k in range(3):
                p[s, :, k] = np.interp(t_s, t, true[s, :, k])
        p += self._rng.normal(0.0, self.noise_rms / np.sqrt(3.0), size=p.shape)
        return t_s, p


def _window_length(dt: float, window_s: float, polyorder: int, n: int) -> int:
    w = int(round(window_s / dt))
    w += 1 - w % 2                       # odd
    w = max(w, polyorder + 2 - polyorder % 2)
    if w > n:
        w = n if n % 2 else n - 1
    if w <= polyorder:
        raise ValueError(f"acceleration_rms: {n} samples are too few for polyorder {polyorder}")
    return w


def acceleration(t_s: np.ndarray, p: np.ndarray, method: str = "savgol", *,
                 window_s: float = SAVGOL_WINDOW_S, polyorder: int = SAVGOL_POLYORDER) -> np.ndarray:
    """Acceleration (S, M, 3) (m/s^2) of positions p (S, M, 3) (or (M, 3)) sampled at t_s."""
    t_s = np.asarray(t_s, dtype=float)
    p = np.asarray(p, dtype=float)
    if p.ndim == 2:
        p = p[None]
    if method == "savgol":
        dt = float(np.median(np.diff(t_s)))
        w = _window_length(dt, window_s, polyorder, p.shape[1])
        return savgol_filter(p, w, polyorder, deriv=2, delta=dt, axis=1, mode="interp")
    if method == "gradient":
        v = np.gradient(p, t_s, axis=1)
        return np.gradient(v, t_s, axis=1)
    raise ValueError(f"acceleration_rms: unknown method {method!r} (savgol or gradient)")


def acceleration_rms(t_s: np.ndarray, p: np.ndarray, method: str = "savgol", *,
                     window_s: float = SAVGOL_WINDOW_S, polyorder: int = SAVGOL_POLYORDER,
                     trim: bool = True) -> np.ndarray:
    """RMS of the acceleration norm, per sensor: (S,) (m/s^2) from p (S, M, 3) at times t_s (M,).

    See the module docstring for the filtering. ``trim``: leave out half a filter window at
    each end of the record (there the fit is one-sided and amplifies noise several times)."""
    a = acceleration(t_s, p, method, window_s=window_s, polyorder=polyorder)
    if trim and method == "savgol":
        dt = float(np.median(np.diff(np.asarray(t_s, float))))
        half = (_window_length(dt, window_s, polyorder, a.shape[1]) - 1) // 2
        if a.shape[1] > 2 * half:
            a = a[:, half:a.shape[1] - half]
    return np.sqrt(np.mean(np.sum(a * a, axis=2), axis=1))


def noise_floor(noise_rms: float = 0.5e-3, rate_hz: float = 40.0, *, window_s: float = SAVGOL_WINDOW_S,
                polyorder: int = SAVGOL_POLYORDER) -> float:
    """Expected RMS ||a|| (m/s^2) of a still sensor with white 3-D noise of RMS ``noise_rms``
    under the default Savitzky-Golay filter (away from the ends of the record)."""
    dt = 1.0 / rate_hz
    w = _window_length(dt, window_s, polyorder, 10**6)
    h = savgol_coeffs(w, polyorder, deriv=2, delta=dt)
    return float(noise_rms * np.linalg.norm(h))


AURORA_CSV_COLUMNS = ("t", "sensor", "x", "y", "z")


def write_aurora_csv(path: str | Path, t_s: np.ndarray, p: np.ndarray) -> None:
    """Writes (t_s (M,), p (S, M, 3)) as rows t,sensor,x,y,z (s, index, m)."""
    with Path(path).open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(AURORA_CSV_COLUMNS)
        for s in range(p.shape[0]):
            for t, xyz in zip(t_s, p[s]):
                w.writerow([f"{t:.6f}", s, *(f"{x:.9g}" for x in xyz)])


def read_aurora_csv(path: str | Path, *, unit_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Reads an Aurora-like export with header t,sensor,x,y,z (one row per sensor and sample).

    Positions are multiplied by ``unit_scale`` (1e-3 for an export in mm). Sensors are sorted by
    id; every sensor must have the same timestamps (rows with a missing value are skipped
    per sensor only if all sensors miss them). Returns (t_s (M,), p (S, M, 3)) in s and m, ready
    for ``acceleration_rms``."""
    with Path(path).open(newline="") as f:
        rows = list(csv.reader(f))
    header = tuple(h.strip().lower() for h in rows[0])
    if header[:5] != AURORA_CSV_COLUMNS:
        raise ValueError(f"{path}: header {header!r}; expected {','.join(AURORA_CSV_COLUMNS)}")
    by_sensor: dict[str, list] = {}
    for row in rows[1:]:
        if not row or all(not c.strip() for c in row):
            continue
        try:
            values = [float(row[0]), float(row[2]), float(row[3]), float(row[4])]
        except (ValueError, IndexError):
            continue                      # a missing/invalid sample (sensor out of volume)
        by_sensor.setdefault(row[1].strip(), []).append(values)
    if not by_sensor:
        raise ValueError(f"{path}: no samples")
    sensors = sorted(by_sensor, key=lambda s: (len(s), s))
    arrays = [np.array(sorted(by_sensor[s])) for s in sensors]
    common = arrays[0][:, 0]
    for a in arrays[1:]:
        common = np.intersect1d(common, a[:, 0])
    p = np.stack([a[np.isin(a[:, 0], common)][:, 1:] for a in arrays]) * unit_scale
    return common, p
