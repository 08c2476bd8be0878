"""MAVLink 2 surface of the autopilot (pymavlink framing).

- :mod:`.endpoint` sockets (UDP out/in, multi-client TCP server, TCP client), I/O thread.
- :mod:`.telemetry` vehicle snapshot, stream scheduler, message builders.
- :mod:`.mission_protocol` mission upload/download/clear/set-current server.
- :mod:`.commands` COMMAND_LONG/COMMAND_INT dispatcher with retransmission de-duplication.
- :mod:`.params` parameter protocol over :class:`autopilot.parameters.ParameterRegistry`.
- :mod:`.server` the glue: one :class:`~.server.MavlinkServer` per vehicle, serviced from the
  control loop.
"""
