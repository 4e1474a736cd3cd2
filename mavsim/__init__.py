"""The simulated world that training and the SITL share: JSBSim physics (`jsbsim_fdm`), the PX4-like
cascade (`flight_controller`, `controller`), wind, the camera and its rendering (`camera`, `render`,
`textures`, `image_effects`), geometry and state, the world description (`world`, `config`), and the
exit codes and config errors every process shares (`errors`), and atomic file writes (`atomic`). Imports nothing of the MAVLink
emulator (`sitl`) or of the companion (`mavland.companion`).
"""
