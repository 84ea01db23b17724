"""Haptic sources: what the Omega.7 sends, the handle twist V_in and the gripper opening.

Every haptic source exports the same two ports, so the rest of the Diagram never knows
whether a scripted file, a zero source or (later) the real device drives it.
"""

from __future__ import annotations

import bisect
import csv
import dataclasses
import math
from pathlib import Path

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

HAPTIC_CSV_COLUMNS = ("t", "vx", "vy", "vz", "wx", "wy", "wz", "gripper", "pedal")


class HapticScriptError(ValueError):
    """A haptic CSV file is malformed; the message names the file, row and column."""


@dataclasses.dataclass(frozen=True)
class HapticScript:
    """A recorded or scripted surgeon session, sampled and held (zero-order hold).

    Attributes:
        t: (N,) sample times in s, strictly increasing, t[0] >= 0.
        V_in: (N, 6) the Omega.7 handle twist measured and expressed in {in}, in Drake's
            SpatialVelocity order [wx, wy, wz, vx, vy, vz] (rad/s, m/s).
        gripper: (N,) gripper opening, 0 (closed) to 1 (open).
        pedal: (N,) 1 when both pedals are pressed, else 0.
    """

    t: np.ndarray
    V_in: np.ndarray
    gripper: np.ndarray
    pedal: np.ndarray

    def index_at(self, time: float) -> int:
        """Row in force at ``time`` (values hold until the next row); -1 before the first."""
        return bisect.bisect_right(self._times, time) - 1

    @property
    def _times(self) -> list:
        """``t`` as a list (bisect on it costs ~0.2 µs, np.searchsorted ~5 µs), made once."""
        times = self.__dict__.get("_t_list")
        if times is None:
            times = self.t.tolist()
            object.__setattr__(self, "_t_list", times)
        return times


def load_haptic_csv(path: str | Path) -> HapticScript:
    """Reads a haptic CSV with the header ``t,vx,vy,vz,wx,wy,wz,gripper,pedal``.

    Raises HapticScriptError naming the file, row (1-based, header = row 1) and column of
    the first problem: a wrong header, a non-numeric or non-finite value, time not
    strictly increasing, a gripper opening outside [0, 1] or a pedal value other than 0/1.
    """
    path = Path(path)
    if not path.is_file():
        raise HapticScriptError(f"{path}: haptic CSV file not found")
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise HapticScriptError(f"{path}: empty file; expected the header {','.join(HAPTIC_CSV_COLUMNS)}")
    header = tuple(h.strip() for h in rows[0])
    if header != HAPTIC_CSV_COLUMNS:
        wrong = next((i for i, (a, b) in enumerate(zip(header, HAPTIC_CSV_COLUMNS)) if a != b),
                     min(len(header), len(HAPTIC_CSV_COLUMNS)))
        found = repr(header[wrong]) if wrong < len(header) else "nothing"
        expected = repr(HAPTIC_CSV_COLUMNS[wrong]) if wrong < len(HAPTIC_CSV_COLUMNS) else "no more columns"
        raise HapticScriptError(
            f"{path}, row 1, column {wrong + 1}: header has {found} where {expected} belongs; "
            f"expected {','.join(HAPTIC_CSV_COLUMNS)!r}")
    data = []
    for row_number, row in enumerate(rows[1:], start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) < len(HAPTIC_CSV_COLUMNS):
            raise HapticScriptError(
                f"{path}, row {row_number}, column {HAPTIC_CSV_COLUMNS[len(row)]!r}: missing "
                f"({len(row)} values; expected {len(HAPTIC_CSV_COLUMNS)})")
        if len(row) > len(HAPTIC_CSV_COLUMNS):
            raise HapticScriptError(
                f"{path}, row {row_number}: {len(row)} values; expected {len(HAPTIC_CSV_COLUMNS)} "
                f"(extra values after column 'pedal')")
        values = []
        for column, cell in zip(HAPTIC_CSV_COLUMNS, row):
            try:
                value = float(cell)
            except ValueError:
                raise HapticScriptError(
                    f"{path}, row {row_number}, column {column!r}: {cell!r} is not a number") from None
            if not math.isfinite(value):
                raise HapticScriptError(
                    f"{path}, row {row_number}, column {column!r}: {cell!r} is not finite")
            values.append(value)
        t, gripper, pedal = values[0], values[7], values[8]
        if t < 0 or (data and t <= data[-1][0]):
            previous = f" (previous row has t={data[-1][0]})" if data else ""
            raise HapticScriptError(
                f"{path}, row {row_number}, column 't': {t} must be >= 0 and strictly increasing{previous}")
        if not 0.0 <= gripper <= 1.0:
            raise HapticScriptError(
                f"{path}, row {row_number}, column 'gripper': {gripper} is outside [0, 1]")
        if pedal not in (0.0, 1.0):
            raise HapticScriptError(
                f"{path}, row {row_number}, column 'pedal': {pedal} must be 0 or 1")
        data.append(values)
    if not data:
        raise HapticScriptError(f"{path}: no data rows after the header")
    a = np.array(data)
    v_in, w_in = a[:, 1:4], a[:, 4:7]
    return HapticScript(t=a[:, 0], V_in=np.hstack([w_in, v_in]), gripper=a[:, 7], pedal=a[:, 8])


def write_haptic_csv(path: str | Path, script: HapticScript) -> None:
    """Writes ``script`` in the CSV format that load_haptic_csv reads."""
    with Path(path).open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(HAPTIC_CSV_COLUMNS)
        for t, V, g, p in zip(script.t, script.V_in, script.gripper, script.pedal):
            w.writerow([f"{t:.6g}", *(f"{x:.9g}" for x in V[3:]), *(f"{x:.9g}" for x in V[:3]),
                        f"{g:.6g}", int(p)])


class ScriptedHapticSource(LeafSystem):
    """Plays a HapticScript as if an Omega.7 were sending it.

    .. pydrake_system::

        name: ScriptedHapticSource
        output_ports:
        - V_in
        - gripper_opening

    - ``V_in`` (6): the handle twist, measured and expressed in the Omega.7 frame {in},
      [wx, wy, wz, vx, vy, vz] in rad/s and m/s; zero before the first row.
    - ``gripper_opening`` (1): 0 closed to 1 open; the first row's value before it.

    Values hold until the next row (zero-order hold on the script's time stamps).
    """

    def __init__(self, script: HapticScript):
        super().__init__()
        self._script = script
        self._V_in_port = self.DeclareVectorOutputPort(
            name="V_in", size=6, calc=self._calc_V_in, prerequisites_of_calc={self.time_ticket()})
        self._gripper_port = self.DeclareVectorOutputPort(
            name="gripper_opening", size=1, calc=self._calc_gripper,
            prerequisites_of_calc={self.time_ticket()})

    def _calc_V_in(self, context, output: BasicVector):
        i = self._script.index_at(context.get_time())
        output.SetFromVector(self._script.V_in[i] if i >= 0 else np.zeros(6))

    def _calc_gripper(self, context, output: BasicVector):
        i = max(self._script.index_at(context.get_time()), 0)
        output.SetAtIndex(0, self._script.gripper[i])


class ZeroHapticSource(LeafSystem):
    """A haptic device held still: zero twist and a fixed gripper opening.

    .. pydrake_system::

        name: ZeroHapticSource
        output_ports:
        - V_in
        - gripper_opening

    Ports as in ScriptedHapticSource.
    """

    def __init__(self, gripper_opening: float = 0.0):
        super().__init__()
        if not 0.0 <= gripper_opening <= 1.0:
            raise ValueError(f"gripper_opening {gripper_opening} is outside [0, 1]")
        self.DeclareVectorOutputPort(
            name="V_in", size=6, calc=lambda context, output: output.SetZero(),
            prerequisites_of_calc={self.nothing_ticket()})
        self.DeclareVectorOutputPort(
            name="gripper_opening", size=1,
            calc=lambda context, output: output.SetAtIndex(0, gripper_opening),
            prerequisites_of_calc={self.nothing_ticket()})
