"""The one registry of controllers (everything that flies besides a policy card), by name.

Light on purpose: it imports nothing heavy, so `mavland fly --help` and the companion can list
names without loading a baseline. Each entry says where its in-process factory lives
(`factory(env) -> policy`, resolved only when used), whether the companion can fly it through
MAVLink (`mavland fly --controller NAME`: it needs only camera frames and the vehicle pose),
whether it answers with one of the policy's 9 action indices, and whether it exists only through
MAVLink (`sitl_only`: the autopilot flies it, e.g. `precland`; in-process eval/benchmark refuse it).

    from mavland.controller_registry import CONTROLLERS, companion_controllers, controller_factory
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["ControllerInfo", "CONTROLLERS", "register_controller", "controller_factory", "companion_controllers",
           "UnknownControllerError", "MavlinkOnlyControllerError", "is_quantised", "is_sitl_only"]


class UnknownControllerError(KeyError):
    """A controller name that is not registered."""

    def __str__(self) -> str:  # KeyError quotes its message; this one is a sentence
        return str(self.args[0])


class MavlinkOnlyControllerError(ValueError):
    """A controller that exists only through MAVLink (`sitl_only`) asked for in-process."""


@dataclass(frozen=True)
class ControllerInfo:
    name: str
    factory: str | Callable[[Any], Any] | None  # "module:attribute" (resolved lazily), the factory itself, or
    # None for a `sitl_only` controller (it has no in-process form)
    companion: bool  # `mavland fly --controller NAME` can fly it
    quantised: bool  # emits one of the 9 `mavland.actions` indices (else a continuous VelocitySetpoint)
    doc: str = ""
    sitl_only: bool = False  # only through MAVLink: the autopilot flies it (no in-process factory)

    def resolve(self) -> Callable[[Any], Any]:
        if self.factory is None:
            raise MavlinkOnlyControllerError(f"controller {self.name!r} has no in-process factory")
        if callable(self.factory):
            return self.factory
        module, attr = self.factory.split(":")
        return getattr(importlib.import_module(module), attr)


CONTROLLERS: dict[str, ControllerInfo] = {c.name: c for c in (
    ControllerInfo("aruco-pbvs", "mavland.baselines.aruco_pbvs:ArucoPBVSController", companion=True, quantised=False,
                   doc="ArUco detection + solvePnP + filter + PI velocity law (continuous velocity)"),
    ControllerInfo("aruco-pbvs-tracking", "mavland.baselines.aruco_pbvs:ArucoPBVSTrackingController", companion=True,
                   quantised=False, doc="aruco-pbvs for a moving pad: the target's velocity estimated and fed forward, "
                                        "a yaw rate to the pad's heading (docs/MOVING_PAD.md)"),
    ControllerInfo("aruco-pbvs-quantised", "mavland.baselines.aruco_pbvs:ArucoPBVSQuantisedController", companion=True,
                   quantised=True, doc="aruco-pbvs quantised to the policy's 9 actions"),
    ControllerInfo("precland", None, companion=True, quantised=False,
                   sitl_only=True,
                   doc="target-only companion: aruco-pbvs's detector + filter streamed as LANDING_TARGET, the autopilot's "
                       "precision landing (AUTO.PRECLAND) flies (docs/PRECLAND.md)"),
    ControllerInfo("precland-follow", None, companion=True, quantised=False, sitl_only=True,
                   doc="precland on a moving pad: the companion also streams the pad's heading and sets the SITL's "
                       "PLD_FOLLOW = 1 and PLD_YAW_ALIGN = 1 (follow the target's velocity, turn to its heading)"),
    ControllerInfo("oracle", "mavland.evaluate:OracleController", companion=False, quantised=True,
                   doc="privileged: flies from the TRUE state (proves the task is feasible)"),
    ControllerInfo("random", "mavland.evaluate:RandomPolicy", companion=False, quantised=True,
                   doc="uniform random actions, reseeded per episode"),
    ControllerInfo("descend", "mavland.evaluate:HoverPolicy", companion=False, quantised=True,
                   doc="straight descent, no horizontal command"),
)}


def register_controller(name: str, factory: str | Callable[[Any], Any], *, companion: bool = False,
                        quantised: bool = True, doc: str = "") -> None:
    """Add an in-process controller usable as `--controller NAME` in eval and benchmark. With worker
    processes the factory must be importable at module level ("module:attribute" or a module-level
    class or function) so the workers can find it."""
    CONTROLLERS[name] = ControllerInfo(name, factory, companion=companion, quantised=quantised, doc=doc)


def _info(name: str) -> ControllerInfo:
    info = CONTROLLERS.get(name)
    if info is None:
        raise UnknownControllerError(f"unknown controller {name!r}; known: {', '.join(sorted(CONTROLLERS))}")
    return info


def controller_factory(name: str) -> Callable[[Any], Any]:
    """The in-process factory `factory(env) -> policy` of a registered controller; a `sitl_only` one raises
    `MavlinkOnlyControllerError` (it has no in-process form)."""
    info = _info(name)
    if info.sitl_only:
        raise MavlinkOnlyControllerError(
            f"controller {name!r} exists only through MAVLink (the autopilot flies it): use `mavland fly --controller "
            f"{name}` or `mavland benchmark --via sitl`, not in-process eval/benchmark")
    return info.resolve()


def companion_controllers() -> tuple[str, ...]:
    """The controllers the companion (`mavland fly --controller`) can fly."""
    return tuple(n for n, c in CONTROLLERS.items() if c.companion)


def is_quantised(name: str) -> bool:
    return _info(name).quantised


def is_sitl_only(name: str) -> bool:
    """The autopilot flies it; the companion only streams what it sees (`mavland fly` enters PRECLAND, not OFFBOARD)."""
    return _info(name).sitl_only
