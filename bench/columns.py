"""What every ``timeseries.csv`` column means, with its unit: one name, one meaning.

The direct loop, a bus run, the controller alone (``skidbench controller``),
``replay`` and ``openloop`` write subsets of these columns; a quantity has the
same name wherever it appears. Wheel columns end in the wheel number (1 FL,
2 FR, 3 RL, 4 RR) and are listed here once with ``{j}``.
``python -m skidbench.bench.columns`` prints docs/TIMESERIES.md.
"""

from __future__ import annotations

import re
import sys
from typing import NamedTuple


class Column(NamedTuple):
    """A column's unit and meaning."""

    unit: str
    meaning: str


TRUTH = "plant truth"
CONTROL = "controller"
MEASURED = "measured on the bus"

COLUMNS: dict[str, tuple[str, Column]] = {
    "sync": ("", Column("-", "index of the SYNC that started the control cycle")),
    "t": ("", Column("s", "time of the sample (control cycle k at k Ts)")),
    # plant truth
    "X": (TRUTH, Column("m", "position of A in the ground frame, X")),
    "Y": (TRUTH, Column("m", "position of A in the ground frame, Y")),
    "psi": (TRUTH, Column("rad", "heading of the robot (unwrapped)")),
    "vx": (TRUTH, Column("m/s", "longitudinal velocity of A in {A}")),
    "vy": (TRUTH, Column("m/s", "lateral velocity of A in {A}")),
    "Omega": (TRUTH, Column("rad/s", "yaw rate")),
    "omega{j}": (TRUTH, Column("rad/s", "wheel speed (replay: central difference of the "
                                        "encoder counts around the SYNC)")),
    "i{j}": (TRUTH, Column("A", "motor current (replay: the drive's sample)")),
    "u{j}": (TRUTH, Column("V", "voltage the drive applies, after the supply and the "
                                "current limiter")),
    "Fz{j}": (TRUTH, Column("N", "normal force")),
    "Fx{j}": (TRUTH, Column("N", "longitudinal tyre force, {A} axes")),
    "Fy{j}": (TRUTH, Column("N", "lateral tyre force, {A} axes")),
    "sx{j}": (TRUTH, Column("m/s", "longitudinal slip velocity v_ix - r omega_i")),
    "lam{j}": (TRUTH, Column("-", "slip ratio, in [-1, 1], > 0 while driving")),
    "alpha{j}": (TRUTH, Column("rad", "slip angle")),
    "M{j}": (TRUTH, Column("N m", "driving torque at the wheel, eta n k_m i motoring, "
                                  "n k_m i/eta back-driven")),
    "P{j}": (TRUTH, Column("W", "electric power |u i|")),
    "E{j}": (TRUTH, Column("J", "electric energy, the integral of |u i| since the start")),
    "ax": (TRUTH, Column("m/s^2", "inertial acceleration of the centre of mass, x of {A}")),
    "ay": (TRUTH, Column("m/s^2", "inertial acceleration of the centre of mass, y of {A}")),
    # the controller
    "X_d": (CONTROL, Column("m", "desired position of A, X")),
    "Y_d": (CONTROL, Column("m", "desired position of A, Y")),
    "psi_d": (CONTROL, Column("rad", "desired heading")),
    "vx_d": (CONTROL, Column("m/s", "desired longitudinal velocity")),
    "Omega_d": (CONTROL, Column("rad/s", "desired yaw rate")),
    "omega_d{j}": (CONTROL, Column("rad/s", "desired wheel speed (with the slip "
                                            "compensation of B and D)")),
    "e{j}": (CONTROL, Column("rad/s", "wheel-speed error omega_d - omega_m")),
    "u_cmd{j}": (CONTROL, Column("V", "voltage command the controller sends (applied "
                                      "from the next SYNC)")),
    "shat{j}": (CONTROL, Column("m/s", "estimated longitudinal slip velocity")),
    "vx_hat": (CONTROL, Column("m/s", "estimated longitudinal velocity of A")),
    "vy_hat": (CONTROL, Column("m/s", "estimated lateral velocity of A")),
    "Omega_hat": (CONTROL, Column("rad/s", "estimated yaw rate")),
    "vx_hat_sd": (CONTROL, Column("m/s", "estimator's 1-sigma of vx_hat (NaN without "
                                         "covariance)")),
    "vy_hat_sd": (CONTROL, Column("m/s", "estimator's 1-sigma of vy_hat")),
    "Omega_hat_sd": (CONTROL, Column("rad/s", "estimator's 1-sigma of Omega_hat")),
    "shat_sd{j}": (CONTROL, Column("m/s", "estimator's 1-sigma of shat")),
    "nees3": (CONTROL, Column("-", "normalised estimation error squared of (vx, vy, "
                                   "Omega)")),
    # what the controller measured on the bus
    "omega_m{j}": (MEASURED, Column("rad/s", "wheel speed from the drive's VelocityActual")),
    "i_m{j}": (MEASURED, Column("A", "motor current from the drive's CurrentActual")),
    "u_m{j}": (MEASURED, Column("V", "applied voltage from the drive's VoltageApplied")),
    "X_ref": (MEASURED, Column("m", "reference pose frame, X of A")),
    "Y_ref": (MEASURED, Column("m", "reference pose frame, Y of A")),
    "psi_ref": (MEASURED, Column("rad", "reference pose frame, heading")),
    "vx_ref": (MEASURED, Column("m/s", "reference velocity frame, vx of A")),
    "vy_ref": (MEASURED, Column("m/s", "reference velocity frame, vy of A")),
    "Omega_ref": (MEASURED, Column("rad/s", "reference velocity frame, yaw rate")),
}
"""Column (``{j}`` for a wheel number) -> (group, unit and meaning)."""

_WHEEL = re.compile(r"^(.*?)([1-4])$")


def describe(name: str) -> Column:
    """Unit and meaning of a column; KeyError for a name no run writes."""
    if name in COLUMNS:
        return COLUMNS[name][1]
    m = _WHEEL.match(name)
    if m is not None and f"{m.group(1)}{{j}}" in COLUMNS:
        unit, meaning = COLUMNS[f"{m.group(1)}{{j}}"][1]
        return Column(unit, f"{meaning}, wheel {m.group(2)}")
    raise KeyError(f"undocumented timeseries column {name!r}")


def markdown() -> str:
    """docs/TIMESERIES.md."""
    lines = ["# timeseries.csv columns", "",
             "Generated by `python -m skidbench.bench.columns`. Every run writes one row per "
             "control cycle. Which columns a file has depends on what wrote it:", "",
             "- the direct loop (`run --direct`, `compare --direct`) and a bus run in one "
             "process (`run`, `compare`): `t`, the plant truth and the controller columns;",
             "- the controller alone (`skidbench controller`): `sync`, `t`, the controller "
             "columns and what it measured on the bus;",
             "- `replay`: `sync`, `t`, the best reconstruction of the plant truth from the "
             "trace (wheel speeds, currents, voltages, power, the reference frames), the "
             "desired motion and the estimate the controller put on the bus, and what the "
             "controller measured;",
             "- `openloop`: `t` and the plant truth.", "",
             "Wheel columns end in the wheel number: 1 front-left, 2 front-right, 3 rear-left, "
             "4 rear-right. SI units; angles in rad.", ""]
    for group, title in (("", "Time"), (TRUTH, "Plant truth"),
                         (CONTROL, "The controller: desired motion, command, estimate"),
                         (MEASURED, "What the controller measured on the bus")):
        lines += [f"## {title}", "", "| column | unit | meaning |", "|---|---|---|"]
        lines += [f"| `{name.replace('{j}', '1..4')}` | {col.unit} | {col.meaning} |"
                  for name, (g, col) in COLUMNS.items() if g == group]
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.stdout.write(markdown())
