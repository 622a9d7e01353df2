"""Fault injection: loopback UDP man-in-the-middle proxies between the fake vehicle and the ground station.

The proxies sit on the two wires a real flight uses (MCP1 mocap datagrams, MAVLink datagrams), so a fault
exercises exactly the ground station's production code path; neither the simulator nor the runtime is
changed. They are part of the *test environment* (like ``groundstation/sim``: the world outside the ground
station), see docs/reliability.md.

* ``proxy.MocapFaultProxy``: dropouts, body lost / swapped, reordering, jitter, duplicates, stale frames,
  frozen pose.
* ``proxy.MavlinkFaultProxy``: link cut (either or both directions) and restored, garbage bytes, silence
  (a vehicle reboot's boot time).
* ``rig.FaultRig``: the production lockstep rig (``groundstation.lockstep_harness``) with both proxies in.
"""
