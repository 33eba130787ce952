"""The settings of the INS drift chain (``--ins-drift [SPEC]``) and the parser of SPEC.

SPEC is ``key=value`` pairs separated by commas, every key optional (the defaults below):

    --ins-drift                                   the defaults
    --ins-drift time=0.1,heading=0.02,window=60   looser translation and heading walks, 60 s seed windows

Between two consecutive waypoints dt [s] and |dl| [m] of INS travel apart, the chain's
between-factor allows (per axis, independent)

    translation:     sigma_t^2 = time^2 dt + distance^2 |dl| + floor^2          [m^2]
    frame rotation:  sigma_r^2 = heading^2 dt + heading_floor^2                  [rad^2]

(a random walk of the INS position error in time and in distance travelled, and of the frame's
heading, or of its attitude for 6 DOF). The defaults were measured on the CMU Plaza runs
(docs/field.md): a wheel-odometry-like 0.05 m/sqrt(s) and 0.05 m/sqrt(m), a 1 cm floor and a
heading walk of 0.01 rad/sqrt(s) (0.57 deg/sqrt(s), 6 deg over 120 s).
"""

from __future__ import annotations

import dataclasses
import math

from fglocal.errors import InputError

#: SPEC key -> (field, unit, what it is).
SPEC_KEYS = {
    "time": ("time_m_per_sqrt_s", "m/sqrt(s)", "translation random walk in time"),
    "distance": ("distance_m_per_sqrt_m", "m/sqrt(m)", "translation random walk in distance travelled"),
    "floor": ("floor_m", "m", "translation noise floor per step"),
    "heading": ("heading_rad_per_sqrt_s", "rad/sqrt(s)", "frame heading (attitude) random walk"),
    "heading_floor": ("heading_floor_rad", "rad", "frame rotation noise floor per step"),
    "lateral": ("lateral", "-", "cross-track translation noise / along-track (body axes from local_yaw_deg or the quaternion)"),
    "waypoint": ("waypoint_s", "s", "a new chain variable after this much time"),
    "window": ("window_s", "s", "length of the windows the rigid pipeline seeds from"),
    "segment": ("segment_s", "s", "growth step of the chain (default: the window)"),
}
_EXAMPLE = "e.g. --ins-drift time=0.05,heading=0.01,window=120"
#: Largest value of a noise key (their squares times a run's seconds or metres must stay finite;
#: 1e6 m/sqrt(s) is already no constraint at all) and of a time key [s] (30 years).
MAX_NOISE_VALUE = 1e6
MAX_TIME_S = 1e9
_TIME_FIELDS = ("waypoint_s", "window_s", "segment_s")


@dataclasses.dataclass(frozen=True)
class DriftSpec:
    """How the INS drifts, and how the chain is built and grown.

    Attributes:
        time_m_per_sqrt_s: translation random walk in time [m/sqrt(s)] (SPEC ``time``).
        distance_m_per_sqrt_m: translation random walk in distance travelled [m/sqrt(m)] (``distance``).
        floor_m: translation noise floor per between-factor [m] (``floor``).
        heading_rad_per_sqrt_s: random walk of the frame's heading (every attitude axis for 6 DOF)
            [rad/sqrt(s)] (``heading``).
        heading_floor_rad: rotation noise floor per between-factor [rad] (``heading_floor``).
        lateral: the cross-track (and vertical) translation sigma as a multiple of the along-track
            one, in the INS body axes given by the ``local_yaw_deg`` or ``local_q*`` columns; 1
            (the default) is isotropic, and then those columns change nothing (``lateral``).
        waypoint_s: a range starts a new chain variable when this long [s] after the last one
            started; the ranges in between are tied to it by their INS lever arm (``waypoint``).
        window_s: the rigid pipeline solves consecutive windows of this length [s] until one is
            ``ok``; that window seeds the chain (``window``).
        segment_s: the chain grows from the seed window by this much time [s] at a time, each
            step an iSAM2 update; None: ``window_s`` (``segment``).
    """

    time_m_per_sqrt_s: float = 0.05
    distance_m_per_sqrt_m: float = 0.05
    floor_m: float = 0.01
    heading_rad_per_sqrt_s: float = 0.01
    heading_floor_rad: float = 1e-4
    lateral: float = 1.0
    waypoint_s: float = 1.0
    window_s: float = 120.0
    segment_s: float | None = None

    def __post_init__(self) -> None:
        for key, (field, unit, what) in SPEC_KEYS.items():
            value = getattr(self, field)
            if value is None and field == "segment_s":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"--ins-drift {key}={value!r}: give a finite number [{unit}] ({what}); {_EXAMPLE}")
            zero_ok = field in ("time_m_per_sqrt_s", "distance_m_per_sqrt_m", "heading_rad_per_sqrt_s")
            if value < 0 or (value == 0 and not zero_ok):
                raise InputError(f"--ins-drift {key}={value:g}: must be {'>= 0' if zero_ok else '> 0'} [{unit}] ({what}); {_EXAMPLE}")
            limit = MAX_TIME_S if field in _TIME_FIELDS else MAX_NOISE_VALUE
            if value > limit:
                raise InputError(f"--ins-drift {key}={value:g}: give at most {limit:g} [{unit}] ({what}); {_EXAMPLE}")
        if self.waypoint_s > self.window_s:
            raise InputError(f"--ins-drift waypoint={self.waypoint_s:g} s is longer than window={self.window_s:g} s; "
                             "a seed window must hold several waypoints")

    @property
    def growth_s(self) -> float:
        return self.window_s if self.segment_s is None else self.segment_s

    @classmethod
    def parse(cls, text: str | None) -> DriftSpec:
        """The spec of a SPEC string (None or "" for the defaults); one-line errors naming the key and the fix."""
        if text is None or not str(text).strip():
            return cls()
        values: dict[str, float] = {}
        for item in str(text).split(","):
            item = item.strip()
            if not item:
                continue
            key, sep, raw = item.partition("=")
            key = key.strip().lower()
            if not sep:
                raise InputError(f"--ins-drift {item!r}: write key=value pairs separated by commas; {_EXAMPLE}")
            if key not in SPEC_KEYS:
                raise InputError(f"--ins-drift: unknown key {key[:30]!r}; the keys are {', '.join(SPEC_KEYS)}; {_EXAMPLE}")
            field, unit, what = SPEC_KEYS[key]
            if field in values:
                raise InputError(f"--ins-drift: key {key!r} is given twice; give each once")
            try:
                value = float(raw)
            except ValueError:
                raise InputError(f"--ins-drift {key}={raw.strip()[:30]!r} is not a number; give {what} in {unit}") from None
            values[field] = value
        return cls(**values)

    def as_dict(self) -> dict:
        """The spec as SPEC keys -> values (the JSON report's ``drift.spec``)."""
        return {key: getattr(self, field) for key, (field, _, _) in SPEC_KEYS.items()} | {"segment": self.growth_s}

    def between_sigmas(self, dt_s: float, distance_m: float) -> tuple[float, float]:
        """(translation sigma per axis [m] (along-track), rotation sigma per axis [rad]) between two waypoints."""
        translation = math.sqrt(self.time_m_per_sqrt_s**2 * max(dt_s, 0.0) + self.distance_m_per_sqrt_m**2 * max(distance_m, 0.0) + self.floor_m**2)
        rotation = math.sqrt(self.heading_rad_per_sqrt_s**2 * max(dt_s, 0.0) + self.heading_floor_rad**2)
        return translation, rotation
