"""MAVLink 2 surface of the autopilot (pymavlink framing).

- :mod:`.endpoint` sockets (UDP out/in, multi-client TCP server, TCP client), I/O thread;
  :mod:`.links` its channels, receive filter and queues, round-robin poll, receive mute, GCS
  tracking.
- :mod:`.telemetry` vehicle snapshot and message builders; :mod:`.stream_scheduler` which
  stream is due on which link, rate caps, per-link byte budget.
- :mod:`.mission_protocol` mission upload/download/clear/set-current server.
- :mod:`.commands` COMMAND_LONG/COMMAND_INT protocol (one ACK each, retransmission
  de-duplication, long-running commands); :mod:`.command_handlers` what each MAV_CMD does (the
  dispatch table); :mod:`.failure_injection` MAV_CMD_INJECT_FAILURE.
- :mod:`.param_protocol` parameter protocol over :class:`autopilot.param_registry.ParameterRegistry`.
- :mod:`.signing` the vehicle's MAVLink 2 signing; :mod:`.signature` (SHA-256 signature,
  timestamps, keys), :mod:`.signing_policy` (accept policy, SETUP_SIGNING rules, drop
  counters), :mod:`.signing_store` (key store file and its writer thread).
- :mod:`.server` the glue: one :class:`~.server.MavlinkServer` per vehicle, serviced from the
  control loop.
"""
