"""What an INS drift chain did (:attr:`fglocal.pipeline.result.AgentResult.drift`)."""

from __future__ import annotations

import dataclasses

from fglocal.core.drift_spec import DriftSpec


@dataclasses.dataclass(frozen=True)
class DriftSummary:
    """What the drift chain did.

    Attributes:
        spec: the settings used.
        seed_window: index of the window that seeded the chain (0 = the first); ``seed_window_s``
            its start and end time [s]; ``seed_status`` the rigid pipeline's status there.
        windows: windows of ``spec.window_s`` in the run; ``windows_tried`` how many the rigid
            pipeline solved before one was ``ok``.
        waypoints: chain variables.
        range_sigma_m: the range sigma the final chain used [m] (given, or from the residuals).
        passes: chain solves (2 when sigma is estimated).
        orientation: the INS orientation columns that set the between-factors' body axes
            ("local_yaw_deg", "quaternion"), or None.
        iterations: LM iterations of the final whole-chain solve; ``converged`` whether it met its tolerance.
        seconds: "seed", "grow", "final_lm", "marginals" (the last pass), "region" (0 without one), "total".
    """

    spec: DriftSpec
    seed_window: int
    seed_window_s: tuple[float, float]
    seed_status: str
    windows: int
    windows_tried: int
    waypoints: int
    range_sigma_m: float | None
    passes: int
    orientation: str | None
    iterations: int
    converged: bool
    seconds: dict

    def as_dict(self) -> dict:
        return {"spec": self.spec.as_dict(), "seed_window": self.seed_window, "seed_window_s": list(self.seed_window_s),
                "seed_status": self.seed_status, "windows": self.windows, "windows_tried": self.windows_tried,
                "waypoints": self.waypoints, "range_sigma_m": self.range_sigma_m, "passes": self.passes,
                "orientation": self.orientation, "iterations": self.iterations, "converged": self.converged, "timings_s": dict(self.seconds)}

    def summary_lines(self) -> list[str]:
        t0, t1 = self.seed_window_s
        return [f"INS drift chain: {self.waypoints} waypoints, seeded by window {self.seed_window} ({t0:.1f}-{t1:.1f} s, "
                f"{self.windows_tried} of {self.windows} windows solved rigidly); range sigma {self.range_sigma_m:.3g} m "
                f"({self.passes} pass{'es' if self.passes > 1 else ''}); pose = the frame at the first waypoint"]
