"""The verdict: a :class:`fglocal.pipeline.result.Status` and its reason, decided from the findings' codes.

Precedence: ranges no transform can explain (inconsistent) over the geometry or the information
matrix leaving an unknown free (unobservable) over residuals the given sigma cannot explain
(inconsistent) over more than one solution fitting, or too few ranges for a unique one
(ambiguous), over one solution whose 95 % region is too large to act on or beyond the accuracy
required (weak), over ok. The reason is the sentence of the deciding findings, so it says what to change.
"""

from __future__ import annotations

from fglocal.core.findings import GEOMETRY_CODES, Code, Effect, Finding
from fglocal.pipeline.result import Status


def decide_status(findings: list[Finding] | tuple[Finding, ...]) -> tuple[Status, str]:
    """(status, reason) from every stage's findings."""
    by_effect = {effect: [f for f in findings if f.effect == effect] for effect in Effect}
    impossible = [f for f in findings if f.code == Code.INCONSISTENT_RANGES]
    if impossible:
        return Status.INCONSISTENT, impossible[0].message
    unobservable = by_effect[Effect.UNOBSERVABLE]
    if unobservable:
        singular = [f for f in unobservable if f.code == Code.SINGULAR_INFORMATION]
        if singular and len(unobservable) == len(singular):
            return Status.UNOBSERVABLE, singular[0].message
        geometry = [f.message for f in findings if f.code in GEOMETRY_CODES]
        return Status.UNOBSERVABLE, "; ".join(geometry) or "the geometry does not determine the pose"
    if by_effect[Effect.SUSPECT]:
        return Status.INCONSISTENT, by_effect[Effect.SUSPECT][0].message
    ambiguous = by_effect[Effect.AMBIGUOUS]
    if ambiguous:
        first = next((f for f in ambiguous if f.code == Code.TOO_FEW_FOR_UNIQUE), ambiguous[0])
        reason = first.message
        if first.code == Code.OTHER_MINIMA:
            coplanar = [f.message for f in findings if f.code in (Code.NEARLY_COPLANAR, Code.PLANAR_DATA)]
            reason += f"; {coplanar[0]}" if coplanar else ""
        elif any(f.code == Code.PLANAR_DATA for f in findings):
            reason += "; " + next(f.message for f in findings if f.code == Code.PLANAR_DATA)
        return Status.AMBIGUOUS, reason
    weak = by_effect[Effect.WEAK]
    if weak:
        return Status.WEAK, "; ".join(f.message for f in weak)
    return Status.OK, ""
