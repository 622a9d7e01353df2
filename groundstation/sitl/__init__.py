"""ArduCopter SITL (the real autopilot) for tests, benchmarks and users (docs/simulator.md §ArduCopter SITL).

* ``binary``: where the SITL executable is (``$ARDUCOPTER_SITL``, ``<project>/../shared/sitl/arducopter``,
  ``/work/shared/sitl/arducopter``).
* ``netns``: a loopback-only network namespace for SITL and everything that talks to it (it binds 0.0.0.0 and
  takes RC input from any UDP sender).
* ``bridge``: SIM_STATE (ground truth) -> MCP1 mocap datagrams, with a complementary filter.
* ``stack``: SITL + bridge + ``groundstation serve`` as one process tree (inside the namespace).
* ``flights``: the scripted flights the tests and ``groundstation bench --only sitl`` fly, scored against
  ground truth.
* ``cli``: ``groundstation sitl`` for users.
"""
