"""The link's per-tick framing (``_RcFramer.send_rc``, ``_Framer.send``) is pymavlink's bytes: random channel
values (0 = release and 65535 = ignore included), zero and non-zero target components, a full wrap of the
sequence number, both message types; with signing on, pymavlink's signed path is used instead (verified by the
signature)."""

from __future__ import annotations

import random
import socket

import pytest
from async_helpers import run, started

from groundstation.interfaces import RateThrustCommand
from groundstation.link.config import CommandBackendKind, LinkConfig
from groundstation.link.mavlink import MavlinkLink


def _sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


@pytest.mark.parametrize("target_component", [1, 0, 190])
def test_rc_frames_are_pymavlinks_over_a_sequence_wrap(target_component: int) -> None:
    sink = _sink()
    rng = random.Random(target_component)

    async def body() -> None:
        link = MavlinkLink(LinkConfig(url=f"udpout:127.0.0.1:{sink.getsockname()[1]}",
                                      target_component=target_component))
        async with started(link):
            sink.recv(512)  # the first GCS heartbeat
            mav = link._conn.mav
            for k in range(300):
                pwm = tuple(rng.choice((0, 65535, rng.randint(800, 2200))) for _ in range(8))
                if k % 50 == 0:
                    pwm = (0,) * 8
                seq = mav.seq
                link._send_rc(pwm)  # type: ignore[arg-type]
                ours = sink.recv(512)
                mav.seq = seq
                mav.rc_channels_override_send(link.cfg.target_system, target_component, *pwm)
                assert ours == sink.recv(512), (k, pwm)

    with sink:
        run(body)


def test_signed_link_sends_signed_rc_frames(tmp_path) -> None:  # type: ignore[no-untyped-def]
    key_file = tmp_path / "key"
    key_file.write_text(bytes(range(32)).hex())
    sink = _sink()

    async def body() -> None:
        link = MavlinkLink(LinkConfig(url=f"udpout:127.0.0.1:{sink.getsockname()[1]}", signing_key_file=key_file))
        async with started(link):
            sink.recv(512)
            link.send_command(RateThrustCommand((0.1, 0.0, 0.0), 14.0))
            frame = sink.recv(512)
            assert frame[0] == 0xFD and frame[2] & 0x01  # MAVLINK_IFLAG_SIGNED
            assert len(frame) == 10 + frame[1] + 2 + 13  # header, payload, CRC, 13-byte signature

    with sink:
        run(body)


def test_attitude_target_frames_are_pymavlinks() -> None:
    sink = _sink()
    rng = random.Random(5)

    async def body() -> None:
        link = MavlinkLink(LinkConfig(url=f"udpout:127.0.0.1:{sink.getsockname()[1]}",
                                      backend=CommandBackendKind.ATTITUDE_TARGET))
        async with started(link):
            sink.recv(512)
            framer = link._att_framer
            assert framer is not None
            mav = link._conn.mav
            for _ in range(260):
                f = (rng.randint(0, 2**32 - 1), 1.0, 0.0, 0.0, 0.0, rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1),
                     rng.random(), 1, rng.choice((0, 1)), 128)
                seq = mav.seq
                assert framer.send(*f)
                ours = sink.recv(512)
                mav.seq = seq
                mav.set_attitude_target_send(f[0], f[9], f[10], f[11], (1.0, 0.0, 0.0, 0.0), f[5], f[6], f[7], f[8])
                assert ours == sink.recv(512)

    with sink:
        run(body)
