"""Fault specifications: the ``[[faults]]`` tables of a scenario and ``--fault KIND:key=value,...``.

Every fault has a kind, a window ``start`` <= t < ``end`` (s: simulated time in
lockstep, seconds since the start in real time; ``end`` absent: to the end of
the run), a target and its parameters. Each is checked when it is read; a bad
one is a one-line :class:`FaultError` naming the fault and the key.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

FRAME_KINDS = ("loss", "delay", "duplicate", "reorder", "corrupt", "babble", "random_frames",
               "silent", "bus_off")
"""skidbench.canbus.faults.FRAME_KINDS (written out: a scenario loads without python-can; a test
holds the two equal)."""


class FaultError(ValueError):
    """A fault table or ``--fault`` that cannot be used; the message names the key."""


def _num(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise TypeError
    return float(v)


def _finite(v: Any) -> float:
    x = _num(v)
    if not math.isfinite(x):
        raise ValueError("must be finite")
    return x


def _nonneg(v: Any) -> float:
    x = _finite(v)
    if x < 0:
        raise ValueError("must be >= 0")
    return x


def _positive(v: Any) -> float:
    x = _finite(v)
    if x <= 0:
        raise ValueError("must be > 0")
    return x


def _probability(v: Any) -> float:
    x = _finite(v)
    if not 0 <= x <= 1:
        raise ValueError("must be in [0, 1]")
    return x


def _integer(lo: int, hi: int) -> Callable[[Any], int]:
    def check(v: Any) -> int:
        x = _finite(v)
        if x != int(x) or not lo <= x <= hi:
            raise ValueError(f"must be an integer in [{lo}, {hi}]")
        return int(x)
    return check


def _can_id(v: Any) -> int:
    if isinstance(v, str):
        try:
            v = int(v, 0)
        except ValueError:
            raise ValueError("must be a CAN ID (e.g. 0x001)") from None
    return _integer(0, 0x7FF)(v)


def _hex_bytes(v: Any) -> bytes:
    if not isinstance(v, str):
        raise TypeError
    try:
        data = bytes.fromhex(v)
    except ValueError:
        raise ValueError("must be hex bytes, e.g. FF00") from None
    if len(data) > 8:
        raise ValueError("must be at most 8 bytes")
    return data


Check = Callable[[Any], Any]
PROB, SEED = _probability, _integer(0, 2**63 - 1)
DRIVE = _integer(1, 4)

FRAME_PARAMS: dict[str, dict[str, tuple[Check, Any]]] = {
    "loss": {"rate": (PROB, 1.0), "burst": (_integer(1, 10**6), 1), "seed": (SEED, 0)},
    "delay": {"delay": (_nonneg, 0.005), "jitter": (_nonneg, 0.0), "seed": (SEED, 0)},
    "duplicate": {"rate": (PROB, 1.0), "seed": (SEED, 0)},
    "reorder": {"hold": (_positive, 0.05)},
    "corrupt": {"rate": (PROB, 1.0), "bits": (_integer(1, 64), 1), "dlc": (_integer(0, 8), None),
                "seed": (SEED, 0)},
    "babble": {"id": (_can_id, 0x001), "frame_rate": (_positive, 4000.0),
               "data": (_hex_bytes, b"\xff" * 8)},
    "random_frames": {"count": (_integer(1, 10**8), 1000), "seed": (SEED, 0)},
    "silent": {},
    "bus_off": {},
}
"""Frame faults (canbus.faults) and their parameters: check, default."""

ROBOT_PARAMS: dict[str, dict[str, tuple[Check, Any]]] = {
    "emcy_overcurrent": {"drive": (DRIVE, 1), "current": (_positive, 30.0)},
    "overtemp": {"drive": (DRIVE, 1), "winding": (_finite, 154.9), "housing": (_finite, 152.0),
                 "ambient": (_finite, 25.0), "T_max": (_finite, 155.0)},
    "encoder_glitch": {"drive": (DRIVE, 1), "counts": (_integer(-10**7, 10**7), 2000)},
    "encoder_loss": {"drive": (DRIVE, 1)},
    "supply_sag": {"U_oc": (_positive, None), "R_i": (_nonneg, 0.5)},
    "imu_stuck": {},
    "imu_saturated": {"accel": (_positive, 1.0), "gyro": (_positive, 0.2)},
    "mu_step": {"mu_s": (_positive, 0.3), "mu_k": (_positive, 0.25)},
    "terrain_patch": {"surface": (None, None), "mu_s": (_positive, None),
                      "mu_k": (_positive, None), "x_min": (_finite, -1e3),
                      "x_max": (_finite, 1e3), "y_min": (_finite, -1e3), "y_max": (_finite, 1e3)},
}
"""Faults inside the emulated robot (bench.faults.inject) and their parameters."""

SCENARIO_PARAMS: dict[str, dict[str, tuple[Check, Any]]] = {
    "gnss_dropout": {},
    "gnss_jump": {"dx": (_finite, 1.0), "dy": (_finite, 0.0)},
}
"""GNSS faults: the scenario's own [gnss] dropouts and outliers in the fault's window."""

ALIASES: dict[str, tuple[str, dict[str, Any]]] = {
    "imu_dropped": ("silent", {"node": "imu"}),
    "heartbeat_loss": ("silent", {"node": "controller", "ids": ("HEARTBEAT_127",)}),
}
"""Kinds that are another kind with a fixed target: (kind, target)."""

KINDS = (*FRAME_KINDS, *ROBOT_PARAMS, *SCENARIO_PARAMS, *ALIASES)
NODES = ("controller", "robot", "drive1", "drive2", "drive3", "drive4", "imu", "gnss", "refpose")
COMMON = ("kind", "name", "start", "end", "node", "direction", "ids")
DEFAULT_NODE = {"babble": ("controller", "rx"), "random_frames": ("controller", "rx")}
"""Where a frame fault acts unless told: the robot's transmit side, except these."""


@dataclass(frozen=True)
class FaultSpec:
    """One fault as configured (validated; frame-fault IDs still as given)."""

    kind: str
    start: float = 0.0
    end: float = math.inf
    node: str | None = None
    direction: str | None = None
    ids: tuple[int | str, ...] | None = None  # CAN IDs, (lo, hi) ranges as "lo-hi", names
    params: tuple[tuple[str, Any], ...] = ()
    name: str | None = None
    alias: str | None = None  # the kind as configured when it is another's (heartbeat_loss)

    @property
    def family(self) -> str:
        """frame, robot or scenario."""
        if self.kind in FRAME_KINDS:
            return "frame"
        return "robot" if self.kind in ROBOT_PARAMS else "scenario"

    @property
    def label(self) -> str:
        """Its name, else its kind."""
        return self.name or self.alias or self.kind

    def param(self, key: str) -> Any:
        """A parameter's value (its default when not given)."""
        return dict(self.params)[key]

    def to_table(self) -> dict[str, Any]:
        """The fault as a scenario table (what :func:`parse_table` reads back)."""
        out: dict[str, Any] = {"kind": self.alias or self.kind, "start": self.start}
        if not math.isinf(self.end):
            out["end"] = self.end
        fixed = ALIASES[self.alias][1] if self.alias else {}
        for key in ("name", "node", "direction"):
            if getattr(self, key) is not None and key not in fixed:
                out[key] = getattr(self, key)
        if self.ids is not None and "ids" not in fixed:
            out["ids"] = list(self.ids)
        for k, v in self.params:
            if v is not None:
                out[k] = v.hex().upper() if isinstance(v, bytes) else v
        return out


def _params_of(kind: str) -> dict[str, tuple[Check, Any]]:
    for table in (FRAME_PARAMS, ROBOT_PARAMS, SCENARIO_PARAMS):
        if kind in table:
            return table[kind]
    raise KeyError(kind)


def _ids(where: str, value: Any) -> tuple[int | str, ...]:
    items = value if isinstance(value, list | tuple) else [value]
    out: list[int | str] = []
    for item in items:
        if isinstance(item, bool):
            raise FaultError(f"{where}: ids must be CAN IDs, ranges 'lo-hi' or message names")
        if isinstance(item, int):
            if not 0 <= item <= 0x7FF:
                raise FaultError(f"{where}: CAN ID {item} is not an 11-bit ID")
            out.append(item)
        elif isinstance(item, str) and item.strip():
            out.append(item.strip())
        else:
            raise FaultError(f"{where}: ids must be CAN IDs, ranges 'lo-hi' or message names, "
                             f"got {item!r}")
    return tuple(out)


def parse_table(raw: Mapping[str, Any], where: str) -> FaultSpec:
    """One ``[[faults]]`` table (or a parsed ``--fault``) to a checked FaultSpec."""
    if not isinstance(raw, Mapping):
        raise FaultError(f"{where} must be a table with kind = ...")
    kind = raw.get("kind")
    if kind not in KINDS:
        raise FaultError(f"{where}: kind must be one of {', '.join(KINDS)}, got {kind!r}")
    where = f"{where} ({kind})"
    fixed: dict[str, Any] = {}
    alias = None
    if kind in ALIASES:
        alias, (kind, fixed) = kind, (ALIASES[kind][0], dict(ALIASES[kind][1]))
    known = _params_of(kind)
    for key in raw:
        if key not in COMMON and key not in known:
            names = ", ".join([*COMMON[1:], *known])
            raise FaultError(f"{where}: unknown key {key!r} (known: {names})")
    try:
        start = _nonneg(raw.get("start", 0.0))
        end = math.inf if raw.get("end") is None else _finite(raw["end"])
    except (TypeError, ValueError) as exc:
        raise FaultError(f"{where}: start and end are seconds >= 0 ({exc or 'a number'})") from None
    if end <= start:
        raise FaultError(f"{where}: end {end:g} s must be after start {start:g} s")
    node = raw.get("node", fixed.get("node"))
    direction = raw.get("direction")
    ids = raw.get("ids", fixed.get("ids"))
    if kind in FRAME_KINDS:
        if node is not None:
            if not isinstance(node, str) or node.lower() not in NODES:
                raise FaultError(f"{where}: node must be one of {', '.join(NODES)}, got {node!r}")
            node = node.lower()
        if direction is not None and direction not in ("rx", "tx"):
            raise FaultError(f"{where}: direction must be rx or tx, got {direction!r}")
        if kind in ("silent", "bus_off") and direction == "rx":
            raise FaultError(f"{where}: a {kind} node is silent on what it sends (direction tx)")
        if ids is not None:
            ids = _ids(where, ids)
    elif any(k in raw for k in ("node", "direction", "ids")):
        raise FaultError(f"{where}: node, direction and ids are for frame faults; "
                         "this kind takes its own parameters")
    params = []
    for key, (check, default) in known.items():
        if key not in raw:
            params.append((key, default))
            continue
        value = raw[key]
        if check is None:  # a name, checked where it is used
            if not isinstance(value, str):
                raise FaultError(f"{where}: {key} must be a name, got {value!r}")
            params.append((key, value))
            continue
        try:
            params.append((key, check(value)))
        except TypeError:
            raise FaultError(f"{where}: {key} must be a number, got {value!r}") from None
        except ValueError as exc:
            raise FaultError(f"{where}: {key} {exc}, got {value!r}") from None
    name = raw.get("name")
    if name is not None and not isinstance(name, str):
        raise FaultError(f"{where}: name must be a string")
    return FaultSpec(kind=kind, start=start, end=end, node=node, direction=direction,
                     ids=ids, params=tuple(params), name=name, alias=alias)


def parse_tables(raw: Any) -> tuple[FaultSpec, ...]:
    """A scenario's ``[[faults]]`` list."""
    if not isinstance(raw, list):
        raise FaultError("faults must be a list of tables ([[faults]] in the scenario)")
    return tuple(parse_table(t, f"faults[{i}]") for i, t in enumerate(raw))


def _value(text: str) -> Any:
    """A number when it reads as one, a list for ``a+b``, else the text."""
    text = text.strip()
    for conv in (lambda x: int(x, 0), float):
        try:
            return conv(text)
        except ValueError:
            continue
    if "+" in text:
        return [_value(p) for p in text.split("+") if p]
    return text


def parse_option(text: str) -> FaultSpec:
    """``KIND:key=value,key=value`` (``ids=0x181+0x281`` or ``ids=0x180-0x1FF``)."""
    where = f"--fault {text!r}"
    kind, _, rest = text.partition(":")
    raw: dict[str, Any] = {"kind": kind.strip()}
    for item in (p for p in rest.split(",") if p.strip()):
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise FaultError(f"{where}: expected key=value, got {item!r}")
        key = key.strip()
        if key in raw:
            raise FaultError(f"{where}: {key} is given twice")
        if key in ("node", "direction", "name", "surface", "data"):
            raw[key] = value.strip()
        elif key == "ids":
            v = _value(value)
            raw[key] = v if isinstance(v, list) else [v]
        else:
            raw[key] = _value(value)
    try:
        return parse_table(raw, where)
    except FaultError as exc:
        raise FaultError(str(exc).replace(f"{where} ({raw['kind']})", where, 1)) from None
