"""A short fingerprint of the world facts a companion's sim camera depends on.

The SITL publishes it (parameter `SITL_WORLD_FP`, and its readiness record); `mavland fly --camera
sim` computes the same number from its own world file and refuses to take off when they differ, so
a companion never renders a marker where the SITL has none (a silent wrong result otherwise).

Covered: the marker (dictionary, id, size, pad, centre, yaw), the camera (resolution, FOV or
intrinsics, mount), the ground (texture, size, resolution, seed, colours), the pad's motion, the home position
(the geodetic origin of the ground-truth stream) and the control rate. Not covered: the start
position, wind, battery and gains: the companion's camera does not depend on them (the
companion flies from wherever the vehicle is).
"""

from __future__ import annotations

import dataclasses
import json
import zlib

from mavsim.world import WorldConfig

__all__ = ["world_fingerprint", "FINGERPRINT_PARAM", "FINGERPRINT_MAX"]

FINGERPRINT_PARAM = "SITL_WORLD_FP"
# 30 bits: an INT32 parameter travels bytewise in PARAM_VALUE's float32 field, and a bit pattern that reads as a
# signalling NaN (exponent bits 23-30 all set) comes out of a float round trip quieted (bit 22 set), so a fingerprint
# with bit 30 set could arrive changed (a world whose fingerprint was 0x7fb95fd4 read 0x7ff95fd4 at the companion,
# which refused the flight as a world mismatch). With bit 30 clear the pattern is never a NaN or an infinity.
FINGERPRINT_MAX = 2**30 - 1


def _facts(world: WorldConfig) -> dict:
    return {
        "marker": dataclasses.asdict(world.marker),
        "camera": dataclasses.asdict(world.camera),
        "ground": dataclasses.asdict(world.ground),
        "home": dataclasses.asdict(world.home),
        "pad_motion": dataclasses.asdict(world.pad_motion),
        "control_rate_hz": float(world.control_rate_hz),
    }


def world_fingerprint(world: WorldConfig) -> int:
    """CRC-32 of the canonical JSON of the covered facts, its low 30 bits (a MAVLink INT32 parameter that no float
    round trip changes: FINGERPRINT_MAX)."""
    text = json.dumps(_facts(world), sort_keys=True, default=repr, separators=(",", ":"))
    return zlib.crc32(text.encode("utf-8")) & FINGERPRINT_MAX
