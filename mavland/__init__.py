"""mavland: land a quadrotor on an ArUco marker with a learned Double + Dueling DQN policy."""

import time as _time

__version__ = "0.2.0"  # the one home of the version: pyproject.toml reads it (dynamic), `mavland --version` prints it

# When this process imported mavland (the earliest instant a `mavland` command can know): a command's
# wall-clock caps (`mavland train`'s max_train_minutes) count from here, start-up included.
STARTED_PERF_S = _time.perf_counter()
