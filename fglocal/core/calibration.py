"""The ranging sensor's calibration unknowns: one generic mechanism for the range bias and scale.

A range is modelled as

    d = (1 + k) |R l + T - x| + b + noise,

with b [m] a constant offset (``--estimate-bias``) and k [-] a scale error (``--estimate-scale``)
of the agent's ranging sensor; either, both or neither is estimated jointly with the pose. Every
stage treats them through :class:`RangeCalibration`, which knows which are free and supplies what
is common to both: the names, the unit each carries in normalised coordinates (b scales with the
scene like a length, k is dimensionless) and the physical range of 1 + k. The range and its
derivatives are the measurement model's (:mod:`fglocal.core.measurement`).

Values travel as a pair (bias_m, scale) everywhere (0 when not estimated), so a record never
needs to know which of the two a solve estimated.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fglocal.errors import InputError

#: The calibration unknowns in the order they follow the pose's parameters.
NAMES = ("bias", "scale")
#: A fitted scale 1 + k outside this interval is not a calibration error of a ranging sensor (it
#: reads less than half or more than twice the distance): such minima are dropped as non-physical.
PHYSICAL_SCALE_FACTOR = (0.5, 2.0)


@dataclasses.dataclass(frozen=True)
class RangeCalibration:
    """Which calibration unknowns of the ranges are estimated.

    Attributes:
        bias: estimate the constant offset b [m].
        scale: estimate the scale error k [-] (the sensor reads (1 + k) times the distance).
    """

    bias: bool = False
    scale: bool = False

    @classmethod
    def of(cls, value: RangeCalibration | bool | None) -> RangeCalibration:
        """``value`` itself, or a bool meaning "the bias only" (the older ``with_bias`` arguments)."""
        if isinstance(value, RangeCalibration):
            return value
        if value is None or isinstance(value, (bool, np.bool_)):
            return cls(bias=bool(value))
        raise InputError(f"calibration must be a fglocal RangeCalibration or a bool (the bias only), got {type(value).__name__}")

    @property
    def names(self) -> tuple[str, ...]:
        """The free unknowns' names, in order ("bias", "scale")."""
        return tuple(name for name, free in zip(NAMES, (self.bias, self.scale)) if free)

    @property
    def count(self) -> int:
        return int(self.bias) + int(self.scale)

    def __bool__(self) -> bool:
        return self.count > 0

    # --- values ---------------------------------------------------------------------------------------

    def vector(self, bias: float, scale: float) -> np.ndarray:
        """The free unknowns' values, in order."""
        return np.array([v for v, free in zip((bias, scale), (self.bias, self.scale)) if free], dtype=float)

    def split(self, vector) -> tuple[float, float]:
        """(bias, scale) from the free unknowns' values (0 for those held fixed)."""
        values, out = list(np.asarray(vector, dtype=float).reshape(-1)), [0.0, 0.0]
        for index, free in enumerate((self.bias, self.scale)):
            if free:
                out[index] = float(values.pop(0))
        return out[0], out[1]

    def unit_scales(self, scale_m: float) -> np.ndarray:
        """(count,) what one normalised unit of each free unknown is in its own units (b: s metres; k: 1)."""
        return np.array([scale_m if name == "bias" else 1.0 for name in self.names])

    def is_physical(self, scale: float) -> bool:
        """1 + k lies in :data:`PHYSICAL_SCALE_FACTOR` (always true without a scale)."""
        low, high = PHYSICAL_SCALE_FACTOR
        return (not self.scale) or low < 1.0 + scale < high

    def describe(self) -> str:
        """"the range bias", "the range scale", "the range bias and scale" or ""."""
        if not self:
            return ""
        return "the range " + " and ".join(self.names)


__all__ = ["NAMES", "PHYSICAL_SCALE_FACTOR", "RangeCalibration"]
