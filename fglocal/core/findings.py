"""Findings: what a stage learned, as ``(code, message)``.

Every stage of the pipeline reports what it found as :class:`Finding` s. The status of a result is
decided from the codes alone (:func:`fglocal.pipeline.status.decide_status`), never from the text;
the message is for people: one sentence that says what to do differently.
"""

from __future__ import annotations

import dataclasses
import enum


class Effect(str, enum.Enum):
    """What a finding does to the verdict."""

    UNOBSERVABLE = "unobservable"  #: the geometry or the data do not determine the unknowns
    AMBIGUOUS = "ambiguous"  #: more than one solution fits
    WEAK = "weak"  #: one solution, but its 95 % region is too large to act on (or than the accuracy required)
    SUSPECT = "suspect"  #: the data do not fit the model as stated (sigma too small, inconsistent ranges)
    GEOMETRY = "geometry"  #: a property of the geometry worth knowing (weak height, a mirror)
    UNCERTAINTY = "uncertainty"  #: the covariance misdescribes the uncertainty: read the region (region_95)
    WARNING = "warning"  #: a stage did not run cleanly (solver status, iteration cap)


class Code(str, enum.Enum):
    """The codes a stage can report. The value is what the JSON report writes."""

    # measurement count and geometry (observability)
    TOO_FEW_FOR_UNIQUE = "too_few_for_unique"
    PARALLEL_LINES = "parallel_lines"
    BOTH_LINES = "both_lines"
    AGENT_LINE = "agent_line"
    REFERENCE_LINE = "reference_line"
    RANK_DEFICIENT = "rank_deficient"
    NO_SEED_WINDOW = "no_seed_window"
    SINGULAR_INFORMATION = "singular_information"
    ROTATION_UNDETERMINED = "rotation_undetermined"
    NEARLY_COPLANAR = "nearly_coplanar"
    PLANAR_DATA = "planar_data"
    LIFTED_RANK_DEFICIENT = "lifted_rank_deficient"
    # solutions
    OTHER_MINIMA = "other_minima"
    NEAR_LINE = "near_line"
    AMBIGUOUS_VIA = "ambiguous_via"
    # data against the model
    FIT_REJECTED = "fit_rejected"
    INCONSISTENT_RANGES = "inconsistent_ranges"
    NONPHYSICAL_SCALE = "nonphysical_scale"
    # how the stages ran
    SDP_NOT_OPTIMAL = "sdp_not_optimal"
    SDP_FAILED = "sdp_failed"
    REFINEMENT_CAP = "refinement_cap"
    NO_SIGMA_DOF = "no_sigma_dof"
    SEARCH_OFF = "search_off"
    REGION_FAILED = "region_failed"
    # the uncertainty
    NON_GAUSSIAN = "non_gaussian"
    WEAK_REGION = "weak_region"
    ACCURACY_NOT_MET = "accuracy_not_met"

    @property
    def effect(self) -> Effect:
        return _EFFECTS[self]


_EFFECTS = {
    Code.TOO_FEW_FOR_UNIQUE: Effect.AMBIGUOUS,
    Code.PARALLEL_LINES: Effect.UNOBSERVABLE,
    Code.BOTH_LINES: Effect.UNOBSERVABLE,
    Code.AGENT_LINE: Effect.UNOBSERVABLE,
    Code.REFERENCE_LINE: Effect.UNOBSERVABLE,
    Code.RANK_DEFICIENT: Effect.UNOBSERVABLE,
    Code.NO_SEED_WINDOW: Effect.UNOBSERVABLE,
    Code.SINGULAR_INFORMATION: Effect.UNOBSERVABLE,
    Code.ROTATION_UNDETERMINED: Effect.UNOBSERVABLE,
    Code.NEARLY_COPLANAR: Effect.GEOMETRY,
    Code.PLANAR_DATA: Effect.GEOMETRY,
    Code.LIFTED_RANK_DEFICIENT: Effect.GEOMETRY,
    Code.OTHER_MINIMA: Effect.AMBIGUOUS,
    Code.NEAR_LINE: Effect.AMBIGUOUS,
    Code.AMBIGUOUS_VIA: Effect.AMBIGUOUS,
    Code.FIT_REJECTED: Effect.SUSPECT,
    Code.INCONSISTENT_RANGES: Effect.SUSPECT,
    Code.NONPHYSICAL_SCALE: Effect.SUSPECT,
    Code.SDP_NOT_OPTIMAL: Effect.WARNING,
    Code.SDP_FAILED: Effect.WARNING,
    Code.REFINEMENT_CAP: Effect.WARNING,
    Code.NO_SIGMA_DOF: Effect.WARNING,
    Code.SEARCH_OFF: Effect.WARNING,
    Code.REGION_FAILED: Effect.WARNING,
    Code.NON_GAUSSIAN: Effect.UNCERTAINTY,
    Code.WEAK_REGION: Effect.WEAK,
    Code.ACCURACY_NOT_MET: Effect.WEAK,
}

#: Codes about the geometry: reported under ``observability.reasons``.
GEOMETRY_CODES = frozenset({
    Code.TOO_FEW_FOR_UNIQUE, Code.PARALLEL_LINES, Code.BOTH_LINES, Code.AGENT_LINE, Code.REFERENCE_LINE,
    Code.RANK_DEFICIENT, Code.ROTATION_UNDETERMINED, Code.NEARLY_COPLANAR, Code.PLANAR_DATA, Code.LIFTED_RANK_DEFICIENT,
})


@dataclasses.dataclass(frozen=True)
class Finding:
    """One thing a stage found: a code (decides the status) and a sentence (for people)."""

    code: Code
    message: str

    @property
    def effect(self) -> Effect:
        return self.code.effect

    def as_dict(self) -> dict:
        return {"code": self.code.value, "message": self.message}


def messages(findings, codes=None, effect: Effect | None = None) -> list[str]:
    """The messages of ``findings`` whose code is in ``codes`` and/or whose effect is ``effect``."""
    return [f.message for f in findings if (codes is None or f.code in codes) and (effect is None or f.effect == effect)]


def has(findings, *codes: Code) -> bool:
    """True when any finding carries one of ``codes``."""
    return any(f.code in codes for f in findings)
