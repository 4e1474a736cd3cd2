"""The PX4 SITL UDP port layout, in one place (the SITL binds it, the companion, tests and tools use it).

PX4 SITL instance N (the `-i N` of px4, `--instance N` here):

  link          the autopilot binds   and sends to
  offboard/API  14580 + N             14540 + N   (MAVSDK / the companion listens here)
  GCS           18570 + N             14550       (QGroundControl / MAVProxy)
  ground truth  19450 + N             19410 + N   (HIL_STATE_QUATERNION for the sim camera; mavland only)

Instance 10's API port (14550) is the GCS port: pick another instance or move the GCS link.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["Px4Ports", "px4_ports", "instance_for_api_port", "instance_for_url", "sysid_for_instance", "companion_url",
           "MAX_INSTANCE", "bound_ports", "busy_ports", "instances_clash"]

API_REMOTE_BASE = 14540
API_LOCAL_BASE = 14580
GCS_REMOTE = 14550
GCS_LOCAL_BASE = 18570
GT_REMOTE_BASE = 19410
GT_LOCAL_BASE = 19450
MAX_INSTANCE = 200  # above 39 an instance's ports overlap another's (14540 + 40 = 14580 + 0): run those apart


class Px4Ports(NamedTuple):
    instance: int
    api_remote: int
    api_local: int
    gcs_remote: int
    gcs_local: int
    gt_remote: int
    gt_local: int


def px4_ports(instance: int) -> Px4Ports:
    """The PX4 port layout of SITL instance `instance` (0..MAX_INSTANCE)."""
    n = int(instance)
    if not 0 <= n <= MAX_INSTANCE:
        raise ValueError(f"SITL instance {instance!r}: must be 0..{MAX_INSTANCE}")
    return Px4Ports(n, API_REMOTE_BASE + n, API_LOCAL_BASE + n, GCS_REMOTE, GCS_LOCAL_BASE + n,
                    GT_REMOTE_BASE + n, GT_LOCAL_BASE + n)


def instance_for_api_port(port: int) -> int | None:
    """The instance whose API link uses `port` (the companion's end first, then the autopilot's), or None."""
    for base in (API_REMOTE_BASE, API_LOCAL_BASE):
        if base <= port <= base + MAX_INSTANCE:
            return port - base
    return None


def companion_url(instance: int) -> str:
    """The MAVSDK connection URL on which a companion listens to instance `instance`."""
    return f"udpin://0.0.0.0:{px4_ports(instance).api_remote}"


def instance_for_url(url: str) -> int | None:
    """The instance whose API link a MAVSDK URL (`udpin://0.0.0.0:14540`) names by its port, or None."""
    try:
        port = int(str(url).rsplit(":", 1)[1])
    except (IndexError, ValueError):
        return None
    return instance_for_api_port(port)


def sysid_for_instance(instance: int) -> int:
    """The MAVLink system id of SITL instance `instance` unless configured: instance + 1, as PX4's
    multi-vehicle SITL numbers them."""
    return int(instance) + 1


def bound_ports(instance: int) -> tuple[int, ...]:
    """The UDP ports a SITL instance and its companion bind: both ends of the API and ground-truth links."""
    p = px4_ports(instance)
    return (p.api_local, p.api_remote, p.gt_local, p.gt_remote)


def instances_clash(a: int, b: int) -> bool:
    """Two instances that bind a common port (N and N + 40: 14540 + 40 = 14580), or one that sends its
    API link to the GCS port 14550 (instance 10) paired with anything."""
    return a == b or bool(set(bound_ports(a)) & set(bound_ports(b))) or GCS_REMOTE in bound_ports(a) + bound_ports(b)


def busy_ports(instance: int) -> list[int]:
    """The ports of `bound_ports(instance)` that cannot be bound now (another SITL or companion has them)."""
    import socket

    busy = []
    for port in bound_ports(instance):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            busy.append(port)
        finally:
            s.close()
    return busy
