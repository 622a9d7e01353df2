"""Qualisys source through the real ``qtm-rt`` client against a fake QTM RT server on loopback.

The fake speaks the little-endian QTM RT protocol as far as the source uses it: the connect banner,
``version``, ``getparameters 6d`` (XML body names), ``streamframes allframes 6d`` (6D data packets:
millimetres, column-major rotation, NaN when untracked) and ``streamframes stop``.
"""

from __future__ import annotations

import asyncio
import math
import struct

import pytest
from async_helpers import run, started, until

from groundstation.messages import MocapFrame
from groundstation.mocap.config import BodyConfig, MocapConfig, MocapKind, UpAxis
from groundstation.mocap.convert import column_major_to_rows, matrix_from_quat
from groundstation.mocap.qualisys import (
    MocapConnectError,
    QualisysSource,
    body_names_from_6d_xml,
    pose_from_qtm,
)

CMD, XML, DATA = 1, 2, 3
YAW90_COLMAJOR = (0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0)  # R = Rz(90 deg), column by column
IDENT = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
NAN9 = (math.nan,) * 9
XML_6D = (b"<QTM_Parameters_Ver_1.20><The_6D><Bodies>3</Bodies>"
          b"<Body><Name>vehicle</Name><RGBColor>255</RGBColor><Point><X>0</X><Y>0</Y><Z>0</Z></Point></Body>"
          b"<Body><Name>box</Name></Body><Body><Name>wand</Name></Body></The_6D></QTM_Parameters_Ver_1.20>")


def packet(ptype: int, payload: bytes) -> bytes:
    return struct.pack("<II", 8 + len(payload), ptype) + payload


def data_packet(t_us: int, frame: int, bodies: list[tuple[tuple[float, float, float], tuple[float, ...]]]) -> bytes:
    comp = struct.pack("<ihh", len(bodies), 0, 0) + b"".join(struct.pack("<3f9f", *p, *r) for p, r in bodies)
    comp = struct.pack("<II", 8 + len(comp), 5) + comp  # component type 5 = 6D
    return packet(DATA, struct.pack("<qII", t_us, frame, 1) + comp)


class FakeQtm:
    def __init__(self, frames: list[bytes], mute: bool = False) -> None:
        self.frames = frames
        self.mute = mute  # answers the version handshake, then nothing (a hung QTM)
        self.commands: list[str] = []
        self.server: asyncio.AbstractServer | None = None
        self.port = 0

    async def __aenter__(self) -> FakeQtm:
        self.server = await asyncio.start_server(self._client, "127.0.0.1", 0)
        self.port = self.server.sockets[0].getsockname()[1]
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self.server is not None
        self.server.close()
        await self.server.wait_closed()

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writer.write(packet(CMD, b"QTM RT Interface connected\0"))
        try:
            while True:
                size, _ptype = struct.unpack("<II", await asyncio.wait_for(reader.readexactly(8), 10.0))
                cmd = (await reader.readexactly(size - 8)).rstrip(b"\0").decode()
                self.commands.append(cmd)
                if cmd.startswith("version"):
                    writer.write(packet(CMD, b"Version set to 1.20\0"))
                elif self.mute:
                    pass
                elif cmd == "getparameters 6d":
                    writer.write(packet(XML, XML_6D + b"\0"))
                elif cmd.startswith("streamframes allframes"):
                    for f in self.frames:
                        writer.write(f)
                        await writer.drain()
                        await asyncio.sleep(0.001)
                elif cmd == "streamframes stop":
                    break
                await writer.drain()
        except (asyncio.IncompleteReadError, TimeoutError, ConnectionError):
            pass
        finally:
            writer.close()




def test_stream_from_fake_qtm_server() -> None:
    frames = []
    for k in range(5):
        frames.append(data_packet(1_000_000 + 10_000 * k, 100 + k, [
            ((1000.0 + k, 2000.0, 500.0), YAW90_COLMAJOR),
            ((0.0, 0.0, 0.0), NAN9 if k == 2 else IDENT),
            ((5.0, 5.0, 5.0), IDENT),
        ]))
    frames.append(data_packet(1_040_000, 104, [((1.0, 1.0, 1.0), IDENT)] * 3))  # duplicate timestamp
    frames.append(data_packet(1_030_000, 103, [((1.0, 1.0, 1.0), IDENT)] * 3))  # out of order

    async def body() -> None:
        async with FakeQtm(frames) as qtm:
            cfg = MocapConfig(kind=MocapKind.QUALISYS, address=f"127.0.0.1:{qtm.port}",
                              bodies=(BodyConfig(id=1, name="vehicle"), BodyConfig(id=7, name="box", role="load"),
                                      BodyConfig(id=9, name="missing")))
            got: list[MocapFrame] = []
            src = QualisysSource(cfg, connect_timeout_s=3.0)
            async with started(src, got.append):
                assert await until(lambda: src.stats().frames + src.stats().duplicates
                                   + src.stats().out_of_order >= 7)
                assert len(got) == 5
                st = src.stats()
                assert st.duplicates == 1 and st.out_of_order == 1
                assert st.rate_hz == pytest.approx(100.0, rel=1e-6)  # QTM timestamps, not arrival
                f = got[0]
                assert f.t_mocap_s == pytest.approx(1.0) and f.frame == 100
                veh = f.body(1)
                assert veh is not None and veh.name == "vehicle" and veh.tracked
                assert veh.p_m == pytest.approx((1.0, 2.0, 0.5))
                assert veh.q_wxyz == pytest.approx((math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)))
                box2 = got[2].body(7)
                assert box2 is not None and not box2.tracked  # NaN in QTM = untracked
                wand = [b for b in f.bodies if b.name == "wand"]
                assert len(wand) == 1 and wand[0].body_id == 1002  # unconfigured: 1000 + QTM index
                missing = f.body(9)
                assert missing is not None and not missing.tracked
                assert qtm.commands[:3] == ["version 1.20", "getparameters 6d", "streamframes allframes 6d"]
            assert await until(lambda: "streamframes stop" in qtm.commands)

    run(body)


def test_a_qtm_that_stops_answering_after_the_handshake_is_a_typed_error_not_a_hang() -> None:
    """qtm_rt bounds each request by the connection's timeout: the source's start, and with it the loop's command
    queue that runs ``SetMocapSource``, does not wait for ever on a hung QTM."""
    async def body() -> None:
        async with FakeQtm([], mute=True) as qtm:
            src = QualisysSource(MocapConfig(kind=MocapKind.QUALISYS, address=f"127.0.0.1:{qtm.port}"),
                                 connect_timeout_s=0.5)
            with pytest.raises(MocapConnectError):
                await asyncio.wait_for(src.start(lambda f: None), 5.0)  # TimeoutError here would be the hang
            assert qtm.commands[:2] == ["version 1.20", "getparameters 6d"] and not src.connected

    run(body)


def test_connect_refused_is_a_typed_error() -> None:
    async def body() -> None:
        server = await asyncio.start_server(lambda r, w: None, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        server.close()
        await server.wait_closed()
        src = QualisysSource(MocapConfig(kind=MocapKind.QUALISYS, address=f"127.0.0.1:{port}"), connect_timeout_s=1.0)
        with pytest.raises(MocapConnectError):
            await src.start(lambda f: None)

    run(body)


def test_conversion_layer() -> None:
    ok, p, q = pose_from_qtm((10.0, -20.0, 30.0), YAW90_COLMAJOR, UpAxis.Z)
    assert ok and p == pytest.approx((0.01, -0.02, 0.03))
    R = matrix_from_quat(q)
    flat = [v for row in R for v in row]
    assert flat == pytest.approx([v for row in column_major_to_rows(YAW90_COLMAJOR) for v in row], abs=1e-7)
    assert (R[0][0], R[1][0], R[2][0]) == pytest.approx((0.0, 1.0, 0.0), abs=1e-7)  # body x -> world y (north)
    assert not pose_from_qtm((math.nan, 0.0, 0.0), IDENT, UpAxis.Z)[0]
    assert not pose_from_qtm((0.0, 0.0, 0.0), (0.0,) * 9, UpAxis.Z)[0]  # degenerate rotation
    assert body_names_from_6d_xml(XML_6D) == ["vehicle", "box", "wand"]
    with pytest.raises(MocapConnectError):
        body_names_from_6d_xml(b"<QTM_Parameters_Ver_1.20></QTM_Parameters_Ver_1.20>")
