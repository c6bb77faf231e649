"""The scenario: every parameter of the system, frozen and validated.

The field names and the JSON form are those of ``../shared/MODEL.md`` ("Scenario object");
units are in the names. Two presets reproduce the paper's position settings (``paper-1``,
``paper-2``); ``paper-1-k2`` and ``paper-1-k4`` are setting 1 with K = 2 and K = 4 UAVs for the
paper's K sensitivity (their start and end points are ours: see :data:`PRESETS`):

>>> from coisac_env.scenario import get_scenario
>>> sc = get_scenario("paper-1")
>>> sc.num_uavs, sc.num_bs, sc.num_beams
(3, 3, 112)
>>> sc.with_overrides(p_comm_max_w=18).p_comm_max_w
18.0
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from coisac_env.errors import InputError
from coisac_env.validate import (
    MAX_ARRAY_SIDE,
    MAX_BEAMS,
    MAX_BS,
    MAX_CODEBOOK_SIDE,
    MAX_MAGNITUDE,
    MAX_SLOTS,
    MAX_SPACING_WAVELENGTHS,
    MAX_UAVS,
    NOISE_DBM_RANGE,
    boundary,
    check_sizes,
    integer,
    label,
    loads,
    read_text,
    real,
    real_array,
    show,
    text,
)
from coisac_env.validate import path as _path

__all__ = [
    "ArrayConfig",
    "CodebookConfig",
    "Scenario",
    "PRESETS",
    "get_scenario",
    "load_scenario",
    "parse_override",
    "parse_pairs",
]


def _finite(name: str, value: Any) -> float:
    """A finite real within +-MAX_MAGNITUDE (strings, bools and NaN refused)."""
    return real(name, value, low=-MAX_MAGNITUDE, high=MAX_MAGNITUDE)


def _positive(name: str, value: Any) -> float:
    return real(name, value, low=0.0, low_open=True, high=MAX_MAGNITUDE)


def _nonnegative(name: str, value: Any) -> float:
    return real(name, value, low=0.0, high=MAX_MAGNITUDE)


def _positive_int(name: str, value: Any, minimum: int = 1, maximum: int = MAX_SLOTS) -> int:
    return integer(name, value, minimum=minimum, maximum=maximum)


def _points(name: str, value: Any, count: int | None = None, limit: int = MAX_UAVS) -> tuple[tuple[float, float], ...]:
    """Validate a list of 2-D points (metres) and freeze it as a tuple of pairs."""
    if isinstance(value, (str, bytes, Mapping)):
        raise InputError(f"{name}: expected a list of [x, y] points, got {show(value)}")
    arr = real_array(name, value)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] == 0:
        raise InputError(f"{name}: expected a non-empty list of [x, y] points, got {show(value)}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: must be finite, got {show(value)}")
    if np.any(np.abs(arr) > MAX_MAGNITUDE):
        raise InputError(f"{name}: coordinates must be within +-{MAX_MAGNITUDE:g} m, got {show(value)}")
    if arr.shape[0] > limit:
        raise InputError(f"{name}: at most {limit} points (the size limit, docs/inputs.md), got {arr.shape[0]}")
    if count is not None and arr.shape[0] != count:
        raise InputError(f"{name}: expected {count} points, got {arr.shape[0]}")
    return tuple((float(x), float(y)) for x, y in arr)


def _range(name: str, value: Any) -> tuple[float, float]:
    listed = isinstance(value, (list, tuple)) or (isinstance(value, np.ndarray) and value.ndim == 1)
    if not listed or len(value) != 2:
        raise InputError(f"{name}: expected [low, high], got {show(value)}")
    lo, hi = _finite(f"{name}[0]", value[0]), _finite(f"{name}[1]", value[1])
    if hi <= lo:
        raise InputError(f"{name}: empty range [{lo}, {hi}] (need low < high)")
    return (lo, hi)


@dataclass(frozen=True)
class ArrayConfig:
    """Uniform planar array at every BS (horizontal, boresight +z, axes along global x, y).

    Attributes:
        nx: elements along x.
        ny: elements along y.
        wavelength_m: carrier wavelength lambda, metres.
        spacing_m: element spacing d_x = d_y, metres.
    """

    nx: int = 8
    ny: int = 8
    wavelength_m: float = 0.1
    spacing_m: float = 0.05

    def __post_init__(self) -> None:
        object.__setattr__(self, "nx", _positive_int("array.nx", self.nx, maximum=MAX_ARRAY_SIDE))
        object.__setattr__(self, "ny", _positive_int("array.ny", self.ny, maximum=MAX_ARRAY_SIDE))
        object.__setattr__(self, "wavelength_m", _positive("array.wavelength_m", self.wavelength_m))
        object.__setattr__(self, "spacing_m", _positive("array.spacing_m", self.spacing_m))
        ratio = self.spacing_m / self.wavelength_m
        if not ratio <= MAX_SPACING_WAVELENGTHS:
            raise InputError(
                f"array.spacing_m: spacing / wavelength = {ratio:g} (spacing_m={self.spacing_m!r}, "
                f"wavelength_m={self.wavelength_m!r}) is above the limit of {MAX_SPACING_WAVELENGTHS:g}"
            )

    @property
    def num_elements(self) -> int:
        """Np = nx * ny."""
        return self.nx * self.ny

    @property
    def spacing_wavelengths(self) -> float:
        """d / lambda."""
        return self.spacing_m / self.wavelength_m


@dataclass(frozen=True)
class CodebookConfig:
    """Q x L beam-scanning codebook over zenith and azimuth bins (degrees)."""

    q: int = 7
    l: int = 16  # noqa: E741 (the paper's symbol)
    zenith_deg: tuple[float, float] = (0.0, 90.0)
    azimuth_deg: tuple[float, float] = (-180.0, 180.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", _positive_int("codebook.q", self.q, maximum=MAX_CODEBOOK_SIDE))
        object.__setattr__(self, "l", _positive_int("codebook.l", self.l, maximum=MAX_CODEBOOK_SIDE))
        if self.q * self.l > MAX_BEAMS:
            raise InputError(
                f"codebook.q: q * l = {self.q} * {self.l} = {self.q * self.l} beams is above the limit of {MAX_BEAMS}"
            )
        object.__setattr__(self, "zenith_deg", _range("codebook.zenith_deg", self.zenith_deg))
        object.__setattr__(self, "azimuth_deg", _range("codebook.azimuth_deg", self.azimuth_deg))

    @property
    def num_beams(self) -> int:
        """B = Q * L."""
        return self.q * self.l


#: Channel models (:mod:`coisac_env.physics.channels`): ``paper`` is MODEL.md's deterministic
#: line-of-sight model, the others are random and used by the stochastic evaluation.
CHANNEL_MODELS = ("paper", "rician", "3gpp-uma-av")


@dataclass(frozen=True)
class ChannelConfig:
    """The channel and sensing model the plans are evaluated under (``docs/channels.md``).

    A random model is drawn by :func:`coisac_env.physics.stochastic.evaluate_draws`
    (``coisac evaluate --draws N``) and by the environments (their ``channel_redraw`` option;
    docs/channels.md, "In the environments"); the optimizer plans on the paper's model, or
    with ``plan_model="average"`` on this model's average
    (:mod:`coisac_env.physics.channels.expected`).

    Attributes:
        model: ``paper`` (MODEL.md: beta0 / D^2, line of sight), ``rician`` (the paper's path
            gain times small-scale Rician fading of K-factor ``k_factor_db``) or
            ``3gpp-uma-av`` (3GPP TR 36.777 Annex B, UMa aerial UE: LoS probability, LoS/NLoS
            path loss and log-normal shadowing, as an excess loss over free space at the
            array's carrier, on the communication links and on both radar legs).
        k_factor_db: Rician K-factor, dB (``rician``); at zero elevation when
            ``k_factor_90_db`` is set.
        k_factor_90_db: if set, K (dB) grows linearly with the elevation angle from
            ``k_factor_db`` at 0 degrees to this value at 90 degrees.
        shadowing: draw the 3GPP log-normal shadowing (``3gpp-uma-av``).
        csi_error_m: standard deviation, metres, of each BS's estimate of each UAV's
            horizontal position per slot (Gaussian, per axis); the communication beams point
            at the estimates, the rates are those of the true channel. 0: perfect CSI.
        swerling: radar target fluctuation: 0 (none, MODEL.md), 1 (Swerling I: the echo power
            of each UAV an exponential draw, mean 1, per slot) or 2 (Swerling II: per beam dwell).
    """

    model: str = "paper"
    k_factor_db: float = 10.0
    k_factor_90_db: float | None = None
    shadowing: bool = True
    csi_error_m: float = 0.0
    swerling: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.model, str) or self.model not in CHANNEL_MODELS:
            raise InputError(f"channel.model: expected one of {', '.join(CHANNEL_MODELS)}, got {show(self.model)}")
        object.__setattr__(self, "k_factor_db", real("channel.k_factor_db", self.k_factor_db, low=-50.0, high=50.0))
        if self.k_factor_90_db is not None:
            value = real("channel.k_factor_90_db", self.k_factor_90_db, low=-50.0, high=50.0)
            object.__setattr__(self, "k_factor_90_db", value)
        if not isinstance(self.shadowing, (bool, np.bool_)):
            raise InputError(f"channel.shadowing: expected true or false, got {show(self.shadowing)}")
        object.__setattr__(self, "shadowing", bool(self.shadowing))
        object.__setattr__(self, "csi_error_m", real("channel.csi_error_m", self.csi_error_m, low=0.0, high=1e4))
        sw = self.swerling
        if isinstance(sw, (bool, np.bool_)) or not isinstance(sw, (int, np.integer)) or sw not in (0, 1, 2):
            raise InputError(f"channel.swerling: expected 0, 1 or 2, got {show(sw)}")
        object.__setattr__(self, "swerling", int(sw))

    @property
    def random(self) -> bool:
        """True when a draw differs from the paper's deterministic model."""
        return self.model != "paper" or self.csi_error_m > 0 or self.swerling != 0


def _nested(cls: type, name: str, value: Any) -> Any:
    if isinstance(value, cls):
        return value
    if not isinstance(value, Mapping):
        raise InputError(f"{name}: expected an object, got {show(value)}")
    known = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in value.items() if k in known})


@dataclass(frozen=True)
class Scenario:
    """Every parameter of the cooperative ISAC system (MODEL.md's scenario object).

    Attributes:
        num_slots: N, number of time slots (>= 2).
        duration_s: T, mission duration in seconds; slot length tau = T / N.
        altitude_m: (K,) per-UAV altitudes H_k in metres (a scalar is broadcast to all UAVs).
        bs_positions_m: (M, 2) horizontal BS positions v_m, metres.
        start_m: (K, 2) start points q^I_k, metres.
        end_m: (K, 2) end points q^F_k, metres.
        v_max_mps: V_max, metres per second.
        d_min_m: D_min, minimum 3-D separation between UAVs, metres.
        array: the BS antenna array.
        codebook: the sensing codebook.
        beta0: channel power gain at 1 m (linear).
        radar_ref_gain: radar reference gain in beta^s = radar_ref_gain / (D_j^2 D_m^2).
        p_comm_max_w: P^c_max, per-BS communication power budget, W.
        p_sense_max_w: P^s_max, per-BS sensing power budget, W.
        noise_uav_dbm: sigma_k^2 at every UAV, dBm.
        noise_bs_dbm: sigma_m^2 at every BS receiver, dBm.
        mi_min_bits: R^MI_min, the mission's cumulative radar-MI budget, bits.
        channel: the channel model plans are evaluated under (:class:`ChannelConfig`; the
            default is MODEL.md's, and is then left out of the JSON form).
    """

    num_slots: int = 40
    duration_s: float = 40.0
    altitude_m: tuple[float, ...] = (80.0, 80.0, 80.0)
    bs_positions_m: tuple[tuple[float, float], ...] = ((150.0, 250.0), (350.0, 100.0), (200.0, -75.0))
    start_m: tuple[tuple[float, float], ...] = ((0.0, 0.0), (0.0, 150.0), (0.0, -150.0))
    end_m: tuple[tuple[float, float], ...] = ((500.0, 0.0), (500.0, 200.0), (500.0, -200.0))
    v_max_mps: float = 25.0
    d_min_m: float = 20.0
    array: ArrayConfig = field(default_factory=ArrayConfig)
    codebook: CodebookConfig = field(default_factory=CodebookConfig)
    beta0: float = 1.0
    radar_ref_gain: float = 1000.0
    p_comm_max_w: float = 10.0
    p_sense_max_w: float = 10.0
    noise_uav_dbm: float = -30.0
    noise_bs_dbm: float = -30.0
    mi_min_bits: float = 100.0
    channel: ChannelConfig = field(default_factory=ChannelConfig)

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        put("num_slots", _positive_int("num_slots", self.num_slots, minimum=2, maximum=MAX_SLOTS))
        put("duration_s", _positive("duration_s", self.duration_s))
        for name in ("v_max_mps", "beta0", "radar_ref_gain", "p_comm_max_w", "p_sense_max_w"):
            put(name, _positive(name, getattr(self, name)))
        lo, hi = NOISE_DBM_RANGE
        for name in ("noise_uav_dbm", "noise_bs_dbm"):
            put(name, real(name, getattr(self, name), low=lo, high=hi))
        for name in ("d_min_m", "mi_min_bits"):
            put(name, _nonnegative(name, getattr(self, name)))
        put("array", _nested(ArrayConfig, "array", self.array))
        put("codebook", _nested(CodebookConfig, "codebook", self.codebook))
        put("channel", _nested(ChannelConfig, "channel", self.channel))
        put("bs_positions_m", _points("bs_positions_m", self.bs_positions_m, limit=MAX_BS))
        put("start_m", _points("start_m", self.start_m))
        k = len(self.start_m)
        put("end_m", _points("end_m", self.end_m, count=k))
        alt = self.altitude_m
        if isinstance(alt, (int, float, np.floating, np.integer)) and not isinstance(alt, (bool, np.bool_)):
            alt = [alt] * k
        if not isinstance(alt, (list, tuple, np.ndarray)) or (isinstance(alt, np.ndarray) and alt.ndim != 1):
            raise InputError(f"altitude_m: expected a number or a list of {k}, got {show(alt)}")
        if len(alt) != k:
            raise InputError(f"altitude_m: expected {k} altitudes (one per UAV), got {len(alt)}")
        put("altitude_m", tuple(_positive(f"altitude_m[{i}]", a) for i, a in enumerate(alt)))
        check_sizes(self.num_slots, k, len(self.bs_positions_m), self.codebook.num_beams)
        self._check_geometry()

    def _check_geometry(self) -> None:
        alt = np.asarray(self.altitude_m)
        for name in ("start_m", "end_m"):
            pts = np.asarray(getattr(self, name))
            for i in range(len(pts)):
                for j in range(i + 1, len(pts)):
                    dist = math.sqrt(float(np.sum((pts[i] - pts[j]) ** 2) + (alt[i] - alt[j]) ** 2))
                    if dist < self.d_min_m * (1 - 1e-9):
                        raise InputError(
                            f"{name}: UAVs {i} and {j} are {dist:.3f} m apart, below d_min_m = {self.d_min_m}"
                        )
        reach = self.v_max_mps * self.slot_s * (self.num_slots - 1)
        gap = np.linalg.norm(np.asarray(self.end_m) - np.asarray(self.start_m), axis=1)
        for i, g in enumerate(gap):
            if g > reach * (1 + 1e-9):
                raise InputError(
                    f"end_m: UAV {i}'s end point is {g:.3f} m from its start, but it can fly at most "
                    f"{reach:.3f} m (v_max_mps * slot length * (num_slots - 1))"
                )

    # --- sizes and derived quantities ---------------------------------------------------
    @property
    def num_uavs(self) -> int:
        """K."""
        return len(self.start_m)

    @property
    def num_bs(self) -> int:
        """M."""
        return len(self.bs_positions_m)

    @property
    def num_beams(self) -> int:
        """B = Q * L."""
        return self.codebook.num_beams

    @property
    def slot_s(self) -> float:
        """tau = T / N, seconds."""
        return self.duration_s / self.num_slots

    @property
    def max_step_m(self) -> float:
        """V_max * tau: the longest move between consecutive slots, metres."""
        return self.v_max_mps * self.slot_s

    @property
    def noise_uav_w(self) -> float:
        """sigma_k^2 in watts."""
        return 10.0 ** ((self.noise_uav_dbm - 30.0) / 10.0)

    @property
    def noise_bs_w(self) -> float:
        """sigma_m^2 in watts."""
        return 10.0 ** ((self.noise_bs_dbm - 30.0) / 10.0)

    @cached_property
    def bs_xy(self) -> np.ndarray:
        """(M, 2) BS positions, metres (read-only array)."""
        return _readonly(self.bs_positions_m)

    @cached_property
    def start_xy(self) -> np.ndarray:
        """(K, 2) start points, metres."""
        return _readonly(self.start_m)

    @cached_property
    def end_xy(self) -> np.ndarray:
        """(K, 2) end points, metres."""
        return _readonly(self.end_m)

    @cached_property
    def altitudes(self) -> np.ndarray:
        """(K,) altitudes H_k, metres."""
        return _readonly(self.altitude_m)

    # --- JSON form ------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The scenario in MODEL.md's JSON form (plain lists and numbers); ``channel`` only
        when it is not the paper's model (so files of the paper's model are MODEL.md's exactly)."""
        out = {
            "num_slots": self.num_slots,
            "duration_s": self.duration_s,
            "altitude_m": list(self.altitude_m),
            "bs_positions_m": [list(p) for p in self.bs_positions_m],
            "start_m": [list(p) for p in self.start_m],
            "end_m": [list(p) for p in self.end_m],
            "v_max_mps": self.v_max_mps,
            "d_min_m": self.d_min_m,
            "array": dataclasses.asdict(self.array),
            "codebook": {
                "q": self.codebook.q,
                "l": self.codebook.l,
                "zenith_deg": list(self.codebook.zenith_deg),
                "azimuth_deg": list(self.codebook.azimuth_deg),
            },
            "beta0": self.beta0,
            "radar_ref_gain": self.radar_ref_gain,
            "p_comm_max_w": self.p_comm_max_w,
            "p_sense_max_w": self.p_sense_max_w,
            "noise_uav_dbm": self.noise_uav_dbm,
            "noise_bs_dbm": self.noise_bs_dbm,
            "mi_min_bits": self.mi_min_bits,
        }
        if self.channel != ChannelConfig():
            out["channel"] = dataclasses.asdict(self.channel)
        return out

    @classmethod
    @boundary("scenario")
    def from_dict(cls, data: Mapping[str, Any]) -> Scenario:
        """Build from MODEL.md's JSON form: unknown keys are ignored, missing keys take defaults.

        When ``start_m`` is given without ``altitude_m``, every UAV takes the default altitude
        (80 m), so that a scenario with another K needs no altitude list.
        """
        if not isinstance(data, Mapping):
            raise InputError(f"scenario: expected a JSON object, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        kwargs = {k: v for k, v in data.items() if k in known}
        if "altitude_m" not in kwargs and "start_m" in kwargs:
            kwargs["altitude_m"] = 80.0
        return cls(**kwargs)

    @boundary("scenario")
    def with_overrides(self, **overrides: Any) -> Scenario:
        """A copy with some fields replaced.

        Keys are field names; nested fields use dots or a dict:
        ``sc.with_overrides(p_comm_max_w=18, **{"array.nx": 4})`` or
        ``sc.with_overrides(array={"nx": 4})`` (other array fields are kept).
        """
        data = self.to_dict()
        known = {f.name for f in dataclasses.fields(self)}
        for key, value in overrides.items():
            head, _, sub = key.partition(".")
            if head not in known:
                raise InputError(f"unknown scenario field {key!r} (known: {', '.join(sorted(known))})")
            if sub:
                if head not in ("array", "codebook", "channel"):
                    raise InputError(f"{label(key)}: {head} has no sub-fields")
                if head == "channel":  # left out of to_dict() when it is the paper's
                    data.setdefault("channel", dataclasses.asdict(self.channel))
                if not isinstance(data[head], dict):
                    raise InputError(f"{label(key)}: {head} is set to {show(data[head])}, not an object")
                if sub not in data[head]:
                    raise InputError(f"unknown scenario field {key!r}")
                data[head] = {**data[head], sub: value}
            elif head in ("array", "codebook", "channel") and isinstance(
                value, (ArrayConfig, CodebookConfig, ChannelConfig)
            ):
                data[head] = dataclasses.asdict(value)
            elif head in ("array", "codebook", "channel") and isinstance(value, Mapping):
                data[head] = {**data.get(head, dataclasses.asdict(self.channel)), **value}
            else:
                data[head] = value
        if "start_m" in overrides and "altitude_m" not in overrides:
            new_start = overrides["start_m"]
            listed = isinstance(new_start, (list, tuple)) or (isinstance(new_start, np.ndarray) and new_start.ndim > 0)
            k = len(new_start) if listed else None
            if k is not None and k != len(self.altitude_m):
                data["altitude_m"] = [self.altitude_m[0]] * k
        return Scenario.from_dict(data)

    def to_json(self, indent: int | None = 2) -> str:
        """The scenario as strict JSON text (MODEL.md's form)."""
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)


def _readonly(value: Any) -> np.ndarray:
    arr = np.array(value, dtype=float)
    arr.setflags(write=False)
    return arr


PRESETS: dict[str, Scenario] = {
    # Paper, Section IV-A, position setting 1.
    "paper-1": Scenario(),
    # Position setting 2: parallel lanes along the BS cluster.
    "paper-2": Scenario(
        start_m=((0.0, 250.0), (0.0, 100.0), (0.0, -50.0)),
        end_m=((500.0, 250.0), (500.0, 100.0), (500.0, -50.0)),
    ),
    # K = 2 and K = 4 for the paper's K sensitivity (Section IV-D), which gives no start or end
    # points. Both keep setting 1's BSs, mission and lane pattern (a fan of lanes from x = 0 to
    # x = 500 m, starts 150 m apart in y, ends 200 m apart), so only K changes:
    # K = 2: setting 1's UAVs 1 and 2, (0, 0) -> (500, 0) and (0, 150) -> (500, 200);
    # K = 4: setting 1's three UAVs and a fourth lane continuing the fan to the north,
    # (0, 300) -> (500, 400) (every lane flyable in 40 s at 25 m/s: the longest is 510 m of 975 m).
    "paper-1-k2": Scenario(
        altitude_m=(80.0, 80.0),
        start_m=((0.0, 0.0), (0.0, 150.0)),
        end_m=((500.0, 0.0), (500.0, 200.0)),
    ),
    "paper-1-k4": Scenario(
        altitude_m=(80.0, 80.0, 80.0, 80.0),
        start_m=((0.0, 0.0), (0.0, 150.0), (0.0, -150.0), (0.0, 300.0)),
        end_m=((500.0, 0.0), (500.0, 200.0), (500.0, -200.0), (500.0, 400.0)),
    ),
}


@boundary("--set")
def parse_override(item: str, flag: str = "--set") -> tuple[str, Any]:
    """Parse a CLI ``key=value`` option; the value is JSON when it parses, else a string.

    The JSON is strict (:func:`coisac_env.validate.loads`): ``NaN``/``Infinity``, absurd
    nesting, integers beyond a float's range and strings holding NUL or a lone surrogate are
    refused, naming the key. A value that is not JSON stays a string; the field that receives
    it decides whether a string is allowed (a scenario's numeric fields refuse it).
    """
    item = text(flag, item)
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise InputError(f"{flag}: expected key=value, got {item!r}")
    try:
        value = loads(f"{flag} {label(key)}", raw)
    except json.JSONDecodeError:
        value = raw
    return key, value


@boundary("options")
def parse_pairs(items: Sequence[str] | None, flag: str) -> dict[str, Any]:
    """Parse repeated ``key=value`` CLI options (``--set``, ``--hp``, ``--env-opt``...) into a dict."""
    if items is None:
        return {}
    if isinstance(items, (str, bytes)) or not isinstance(items, Sequence):
        raise InputError(f"{flag}: expected a list of key=value strings, got {show(items)}")
    return dict(parse_override(item, flag) for item in items)


@boundary("scenario")
def load_scenario(name_or_path: str | Path) -> Scenario:
    """A preset by name (``paper-1``, ``paper-2``) or a scenario JSON file.

    A plan file (``coisac-plan/1``) is accepted too: its embedded scenario is returned.
    """
    if isinstance(name_or_path, str) and name_or_path in PRESETS:
        return PRESETS[name_or_path]
    file = _path("scenario", name_or_path)
    key = str(file)
    if not os.path.lexists(file):
        raise InputError(f"scenario: {key!r} is neither a preset ({', '.join(PRESETS)}) nor a file")
    try:
        data = loads("scenario", read_text("scenario", file))
    except FileNotFoundError:
        raise InputError(f"scenario: {key!r} is neither a preset ({', '.join(PRESETS)}) nor a file") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"scenario: cannot read {key!r} as JSON ({exc})") from None
    if isinstance(data, Mapping) and data.get("format") == "coisac-plan/1":
        data = data.get("scenario")
    return Scenario.from_dict(data)


@boundary("scenario")
def get_scenario(name: str, **overrides: Any) -> Scenario:
    """A preset or file, with optional overrides (see :meth:`Scenario.with_overrides`)."""
    sc = load_scenario(name)
    return sc.with_overrides(**overrides) if overrides else sc
