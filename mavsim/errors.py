"""The world's own error: a simulated state that left the physical envelope. (Exit codes and the configuration
error are the common kit's: `mavkit.errors`.)"""

from __future__ import annotations


class WorldDivergedError(RuntimeError):
    """The simulated vehicle state left the physical envelope (non-finite or absurd values).

    Raised by `mavsim.world.World.controller_step` (see `mavsim.world.check_kinematics`) so that no
    consumer (the training env, the SITL's telemetry) ever sees a NaN or a vehicle 10 km away;
    the message holds the state. The SITL stops on it with `ExitCode.ERROR`.
    """
