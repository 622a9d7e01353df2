"""The production lockstep rig with the fault proxies on both wires.

``FaultRig`` is ``groundstation.lockstep_harness.LockstepRig`` (the real ``Runtime`` flying ``SimVehicle`` over
loopback, in lockstep) with the simulator's mocap stream sent to a ``MocapFaultProxy`` and the ground
station's MAVLink ``udpout`` pointed at a ``MavlinkFaultProxy``::

    async with FaultRig(RigConfig(seed=1)) as rig:
        ...  # take off
        rig.mocap.inject(MocapFault(MocapFaultKind.DROPOUT, 0.5))
        rig.link.inject(LinkFault(LinkFaultKind.CUT, 2.0))

``reboot_vehicle(boot_s)`` emulates an autopilot reboot in flight: the link goes silent for the boot time
(the proxy) and the autopilot restarts from its boot parameters, disarmed, while the physics keeps going
(the motors stop: the vehicle falls). No simulator change is needed: the swap runs on the simulator's
thread through ``SimVehicle.call`` while simulated time waits.
"""

from __future__ import annotations

import asyncio
from dataclasses import replace
from pathlib import Path
from typing import Any

from groundstation.faults.proxy import LinkFault, LinkFaultKind, MavlinkFaultProxy, MocapFaultProxy
from groundstation.lockstep_harness import (
    LockstepRig,
    RigConfig,
    deep_merge,
)
from groundstation.sim.autopilot import ArduCopterSim
from groundstation.sim.config import PhysicsConfig
from groundstation.sim.vehicle import boot_params, sign_mavlink


class FaultRig(LockstepRig):
    """``LockstepRig`` with ``self.mocap`` (MocapFaultProxy) and ``self.link`` (MavlinkFaultProxy) in the wires.

    ``signing_key`` (32 bytes): MAVLink 2 signing on both ends (the ground station through a key file in
    ``config.data_dir``, the fake vehicle through ``SimVehicleConfig.signing_key``, the proxy's fabricated
    acks too); timestamps follow simulated time, so a signed run is reproducible. ``wire`` (a list) gets
    every relayed datagram (``MavlinkFaultProxy.tap``).
    """

    mocap: MocapFaultProxy
    link: MavlinkFaultProxy

    def __init__(self, config: RigConfig, physics: Any = None, signing_key: bytes | None = None,
                 wire: list[tuple[str, bytes]] | None = None) -> None:
        super().__init__(config, physics)
        self.signing_key = signing_key
        self.wire = wire

    def _effective_config(self) -> RigConfig:
        """With a signing key: the ground station reads it from a key file in ``data_dir``."""
        cfg = self.config
        if self.signing_key is None:
            return cfg
        from groundstation.link.signing import write_key

        key_file = Path(cfg.data_dir) / "mavlink-signing.key"
        key_file.parent.mkdir(parents=True, exist_ok=True)
        write_key(key_file, self.signing_key)
        return replace(cfg, settings_overrides=deep_merge(cfg.settings_overrides,
                                                          {"link": {"signing_key_file": str(key_file)}}))

    def _mocap_target(self, gs_mocap_port: int) -> tuple[str, int]:
        """The simulator's mocap goes to the mocap fault proxy, which relays it to the ground station."""
        self.mocap = MocapFaultProxy(("127.0.0.1", gs_mocap_port), lockstep=True)
        return self.mocap.address

    def _link_address(self, vehicle_address: tuple[str, int]) -> tuple[str, int]:
        """The ground station's MAVLink goes to the link fault proxy, which relays it to the simulator."""
        self.link = MavlinkFaultProxy(vehicle_address, clock=lambda: self.mocap.now_s, lockstep=True,
                                      signing_key=self.signing_key, tap=self.wire)
        self.mocap.acker = self.link.ack_to_vehicle
        self.mocap.on_frame = self.link.on_frame
        return self.link.address

    def _signing_key(self) -> bytes | None:
        return self.signing_key

    async def __aexit__(self, *exc: object) -> None:
        try:
            await super().__aexit__(*exc)
        finally:
            self.mocap.close()
            self.link.close()

    async def reboot_vehicle(self, boot_s: float = 2.0) -> None:
        """Autopilot reboot in flight: link silent for ``boot_s`` (mocap time), autopilot back disarmed."""
        self.link.inject(LinkFault(LinkFaultKind.CUT, boot_s))
        while self.link.pending():  # the silence starts at the next frame; the reset follows it
            self._check_wall()
            await asyncio.sleep(0.002)
        v = self.vehicle
        pc = v.physics_config if isinstance(v.physics_config, PhysicsConfig) else PhysicsConfig()

        def reboot(_: Any) -> None:
            boot = boot_params(pc, getattr(v.physics, "rotor_max_thrust_N", None))
            ap = ArduCopterSim((*boot, *v.config.params), motor_max_thrust_N=pc.motors.max_thrust_N,
                               gcs_timesync_is_ack=True)
            if v.config.signing_key is not None:  # the key survives a reboot (ArduPilot keeps it in storage)
                sign_mavlink(ap._mav, v.config.signing_key, sim_clock_s=v.signing_clock())  # noqa: SLF001
            v.autopilot = ap

        await asyncio.to_thread(v.call, reboot)
