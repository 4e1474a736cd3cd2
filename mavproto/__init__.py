"""The protocol both ends speak, owned by neither: the SITL (`sitl`) and the companion (`mavland.companion`)
import it, and neither imports the other for it.

- `mavproto.ports`: PX4 SITL's UDP port layout per instance, MAVSDK URLs, system ids.
- `mavproto.px4_modes`: PX4's custom flight modes as MAVLink carries them, and its uORB status numbers.
- `mavproto.wire`: the MAVLink 2 frame encoder / parser (pymavlink's common dialect for the message specs).
- `mavproto.lockstep`: the lockstep wire format (DEBUG_VECT `LOCKSTEP` grants and holds).
- `mavproto.fingerprint`: the world fingerprint both ends compare before a flight.

Pure protocol facts: nothing here runs a simulation or a flight.
"""
