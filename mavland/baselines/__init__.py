"""Classical baselines, registered in `mavland.evaluate.CONTROLLERS` on import.

`aruco-pbvs`            ArUco detection + solvePnP + filter + PI velocity law (continuous velocity)
`aruco-pbvs-quantised`  the same, quantised to the policy's 9 actions

See `mavland.baselines.aruco_pbvs` and docs/BASELINE.md.
"""

from __future__ import annotations

from mavland.baselines.aruco_pbvs import (
    ArucoPBVS,
    ArucoPBVSController,
    ArucoPBVSQuantisedController,
    Command,
    MarkerDetector,
    Mode,
    PBVSConfig,
    detector_camera,
    quantise_command,
)

__all__ = [
    "ArucoPBVS",
    "ArucoPBVSController",
    "ArucoPBVSQuantisedController",
    "Command",
    "MarkerDetector",
    "Mode",
    "PBVSConfig",
    "detector_camera",
    "quantise_command",
    "BASELINES",
    "register",
]

BASELINES = {
    "aruco-pbvs": ArucoPBVSController,
    "aruco-pbvs-quantised": ArucoPBVSQuantisedController,
}


def register() -> None:
    """Add the baselines to `mavland.evaluate.CONTROLLERS` (idempotent)."""
    from mavland import evaluate

    for name, factory in BASELINES.items():
        if evaluate.CONTROLLERS.get(name) is not factory:
            evaluate.register_controller(name, factory)


register()
