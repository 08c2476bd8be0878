"""Speed benchmarks of the whole project (not tests; no wall-clock limits anywhere in tests).

They span packages (plant, flight software, ground tools), so they live here, apart from the
flight software (which never imports the simulator) and the ground tools (which speak MAVLink only):

- ``python -m benchmarks`` (:mod:`benchmarks.speed`): plant, codec and link speed, the whole
  stack over MAVLink (``--stack``), every figure as JSON (``--all --json FILE``);
- ``python -m benchmarks.autopilot_loop``: the autopilot's production frame path in one
  process (no zenoh, no ground station traffic), CPU per frame and a profile;
- ``python -m benchmarks.ekf``: EKF predict / update timing;
- ``python -m benchmarks.mavlink_flood``: ``MavlinkServer.service`` under an inbound flood.
"""
