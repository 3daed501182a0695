"""The MAVLink vehicle emulator: one PX4- or ArduPilot-flavoured autopilot per simulated drone.

`rules` (the autopilot's flight rules, pure), `parameters` (its parameters and their protocol),
`messages` (MAVLink messages in), `telemetry` (messages out), `vehicle` (`VehicleEmulator`: the rules,
the flight controller and the airframe together), `udp` (`EmulatorServer` on UDP sockets)."""
