"""`python -m sitl`: the MAVLink SITL autopilot emulator (same as `mavland sitl`; see sitl.cli)."""

from __future__ import annotations

import sys

from sitl.cli import main

if __name__ == "__main__":
    sys.exit(main())
