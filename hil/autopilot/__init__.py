"""PX4-like MAVLink autopilot, split like MAVSDK's plugins.

``heartbeat`` (vehicle type, PX4 modes), ``commands`` (COMMAND_LONG/INT -> COMMAND_ACK),
``telemetry`` (sensor health, message builders, stream rates), ``params`` (registry and
parameter protocol), ``state_machine`` (flight states, pure), ``autopilot`` (the glue).
"""
