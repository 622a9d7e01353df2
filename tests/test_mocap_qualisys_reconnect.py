"""Qualisys source: QTM restarts (connection closed, server away for a while, back on the same port with its
capture clock restarted) and a QTM that hangs with the connection open. The source reconnects with backoff and
its statistics say the truth meanwhile (issue 18 item 6: before, it never reconnected and ``/mocap`` showed the
old 99.7 Hz with the data 44 s old)."""

from __future__ import annotations

import asyncio

from async_helpers import run, started, until
from test_mocap_qualisys import IDENT, FakeQtm, data_packet

from groundstation.messages import MocapFrame
from groundstation.mocap.checks import FrameChecker
from groundstation.mocap.config import BodyConfig, MocapConfig, MocapKind
from groundstation.mocap.qualisys import QualisysSource


def frames(t0_us: int, n: int, f0: int) -> list[bytes]:
    return [data_packet(t0_us + 10_000 * k, f0 + k, [((1000.0, 2000.0, 500.0), IDENT)] * 3) for k in range(n)]


class RestartableQtm(FakeQtm):
    """A FakeQtm whose ``kill`` closes the listening socket and every client connection (QTM quits)."""

    def __init__(self, frames: list[bytes], port: int = 0, mute: bool = False) -> None:
        super().__init__(frames, mute)
        self.port = port
        self.writers: list[asyncio.StreamWriter] = []

    async def __aenter__(self) -> RestartableQtm:
        self.server = await asyncio.start_server(self._tracked, "127.0.0.1", self.port, reuse_address=True)
        self.port = self.server.sockets[0].getsockname()[1]
        return self

    async def _tracked(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.writers.append(writer)
        await self._client(reader, writer)

    async def kill(self) -> None:
        assert self.server is not None
        self.server.close()
        for w in self.writers:
            w.close()
        await self.server.wait_closed()


def _cfg(port: int) -> MocapConfig:
    return MocapConfig(kind=MocapKind.QUALISYS, address=f"127.0.0.1:{port}", bodies=(BodyConfig(id=1, name="vehicle"),))


def test_reconnects_after_qtm_restarts_and_reports_the_outage_truthfully() -> None:
    async def body() -> None:
        got: list[MocapFrame] = []
        qtm = RestartableQtm(frames(5_000_000, 50, 1))
        await qtm.__aenter__()
        port = qtm.port
        src = QualisysSource(_cfg(port), connect_timeout_s=1.0, backoff_initial_s=0.05, backoff_max_s=0.4)
        async with started(src, got.append):
            assert await until(lambda: len(got) == 50)
            assert src.stats().rate_hz > 90.0
            await qtm.kill()  # QTM quits
            assert await until(lambda: not src.connected)
            # the data ages and the rate falls to 0 once a whole rate window (1 s) passed without a frame
            assert await until(lambda: src.stats().age_s > 1.2, timeout=5.0)
            st = src.stats()
            assert st.rate_hz == 0.0 and st.age_s > 1.0, st
            await asyncio.sleep(1.0)  # several reconnect attempts fail (nothing listens)
            assert not src.connected and src.last_error
            # QTM is back on the same port, its capture clock restarted (timestamps from 0)
            qtm2 = RestartableQtm(frames(20_000, 50, 1), port=port)
            await qtm2.__aenter__()
            try:
                assert await until(lambda: len(got) >= 100, timeout=10.0), (len(got), src.last_error)
                assert src.connected and src.reconnects == 1
                assert got[-1].t_mocap_s < 1.0  # the restarted clock's frames are delivered
                st = src.stats()
                assert st.age_s < 1.0 and st.rate_hz > 90.0
                assert qtm2.commands[:3] == ["version 1.20", "getparameters 6d", "streamframes allframes 6d"]
            finally:
                await src.stop()
                await qtm2.kill()

    run(body)


def test_a_qtm_gone_silent_with_the_connection_open_is_dropped_and_reconnected() -> None:
    async def body() -> None:
        got: list[MocapFrame] = []
        async with RestartableQtm(frames(1_000_000, 20, 1)) as qtm:
            src = QualisysSource(_cfg(qtm.port), connect_timeout_s=1.0, backoff_initial_s=0.05, backoff_max_s=0.2,
                                 silence_timeout_s=0.5)
            async with started(src, got.append):
                assert await until(lambda: len(got) == 20)
                # the fake sent its 20 frames and now sends nothing, connection open: a hung QTM
                assert await until(lambda: src.reconnects >= 1, timeout=5.0), src.last_error
                assert qtm.commands.count("streamframes allframes 6d") >= 2  # streaming was asked for again

    run(body)


def test_rate_is_zero_once_nothing_arrived_for_a_whole_window() -> None:
    c = FrameChecker(stale_timeout_s=0.5)
    for k in range(100):
        c.check(k, 0.01 * k, 100.0 + 0.01 * k)
    assert c.stats(100.995).rate_hz == __import__("pytest").approx(100.0)
    st = c.stats(145.0)  # 44 s later
    assert st.rate_hz == 0.0 and st.age_s > 44.0


def test_latency_ms_is_null_only_with_a_reason_beside_it() -> None:
    """Issue 18: ``latency_ms`` was null next to a numeric ``latency_excess_ms`` with nothing saying why."""
    own = FrameChecker(stale_timeout_s=0.5, clocks_comparable=False)
    same = FrameChecker(stale_timeout_s=0.5, clocks_comparable=True)
    for k in range(10):
        own.check(k, 0.01 * k, 500.0 + 0.01 * k + 0.002)
        same.check(k, 0.01 * k, 0.01 * k + 0.002)
    a, b = own.stats(500.1), same.stats(0.1)
    assert not a.clocks_comparable and a.latency_ms != a.latency_ms and a.latency_excess_ms == 0.0
    assert b.clocks_comparable and abs(b.latency_ms - 2.0) < 1e-6
