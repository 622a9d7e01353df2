"""Benchmark of the REST request guard (``security.RequestGuard``, docs/reliability.md §Security).

* ``guard_get_us_median``/``_p99``: what the guard adds to a GET (Host allow-list, response observer), the
  middleware alone around a trivial ASGI app, minus that app without it;
* ``guard_post_us_median``: the same for a small JSON POST (cross-site, content type, bounded read, the
  non-finite scan, replay);
* ``oversize_413_ms_median``: a real uvicorn server (the fake link/mocap runtime) on loopback: from sending
  a head announcing 50 MB (and no body) to the 413;
* ``oversize_health_ms_max``/``oversize_rss_growth_mb``: ``GET /health`` latency while 50 MB bodies are
  refused, and how much the server's memory grew.
"""

from __future__ import annotations

import asyncio
import socket
import tempfile
import threading
import time
from typing import Any

from groundstation.security import RequestGuard


def _stats_us(samples_s: list[float]) -> tuple[float, float]:
    s = sorted(samples_s)
    return 1e6 * s[len(s) // 2], 1e6 * s[min(len(s) - 1, int(0.99 * len(s)))]


async def _inner(scope: Any, receive: Any, send: Any) -> None:
    await send({"type": "http.response.start", "status": 200, "headers": []})
    await send({"type": "http.response.body", "body": b"{}"})


async def _send(message: Any) -> None:
    return None


def bench_guard(quick: bool) -> dict[str, float]:
    guard = RequestGuard(_inner, on_refusal=lambda *a: None)
    body = b'{"altitude_m": 1.0, "speed_m_s": 0.5}'
    get = {"type": "http", "method": "GET", "path": "/state",
           "headers": [(b"host", b"127.0.0.1:8000"), (b"user-agent", b"bench"), (b"accept", b"*/*")]}
    post = {"type": "http", "method": "POST", "path": "/takeoff",
            "headers": [(b"host", b"127.0.0.1:8000"), (b"content-type", b"application/json"),
                        (b"content-length", str(len(body)).encode())]}

    async def receive() -> Any:
        return {"type": "http.request", "body": body, "more_body": False}

    async def one(app: Any, scope: dict[str, Any]) -> float:
        t0 = time.perf_counter()
        await app(dict(scope), receive, _send)
        return time.perf_counter() - t0

    async def run() -> dict[str, float]:
        n = 2000 if quick else 20000
        out: dict[str, float] = {}
        for name, scope in (("get", get), ("post", post)):
            bare = [await one(_inner, scope) for _ in range(n)]
            guarded = [await one(guard, scope) for _ in range(n)]
            b50, b99 = _stats_us(bare)
            g50, g99 = _stats_us(guarded)
            out[f"guard_{name}_us_median"] = round(g50 - b50, 2)
            out[f"guard_{name}_us_p99"] = round(g99 - b99, 2)
        return out

    return asyncio.run(run())


def bench_oversize(quick: bool) -> dict[str, float]:
    import httpx
    import psutil
    import uvicorn

    from groundstation.api import create_app
    from groundstation.app import build_runtime
    from groundstation.netutil import free_port
    from groundstation.settings import load_settings

    data = tempfile.mkdtemp(prefix="gs-bench-guard-")
    settings = load_settings(None, {"data_dir": data, "link": {"url": f"udpout:127.0.0.1:{free_port()}"},
                                    "mocap": {"kind": "udp", "address": f"127.0.0.1:{free_port()}"}})
    server = uvicorn.Server(uvicorn.Config(create_app(lambda: build_runtime(settings)), host="127.0.0.1", port=0,
                                           log_level="error"))
    th = threading.Thread(target=lambda: asyncio.run(server.serve()), name="bench-guard-uvicorn", daemon=True)
    th.start()
    t_end = time.monotonic() + 30.0
    while not server.started and time.monotonic() < t_end:
        time.sleep(0.05)
    if not server.started:
        raise RuntimeError("uvicorn did not start")
    port = int(server.servers[0].sockets[0].getsockname()[1])
    rss0 = psutil.Process().memory_info().rss
    head = (f"POST /takeoff HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\n"
            "Content-Length: 50000000\r\n\r\n").encode()
    lat: list[float] = []
    health: list[float] = []
    stop = threading.Event()

    errors: list[str] = []

    def poll() -> None:
        try:
            with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as c:
                while not stop.is_set():
                    t0 = time.perf_counter()
                    c.get("/health")
                    health.append(time.perf_counter() - t0)
                    time.sleep(0.01)
        except Exception as exc:  # reported below
            errors.append(repr(exc))

    poller = threading.Thread(target=poll, daemon=True)
    poller.start()
    t_end = time.monotonic() + 10.0
    while not health and not errors and time.monotonic() < t_end:  # the poller runs before the attack starts
        time.sleep(0.01)
    try:
        for _ in range(10 if quick else 50):
            with socket.create_connection(("127.0.0.1", port), timeout=10.0) as s:
                t0 = time.perf_counter()
                s.sendall(head)
                got = s.recv(64)
                lat.append(time.perf_counter() - t0)
                if not got.startswith(b"HTTP/1.1 413"):
                    raise RuntimeError(f"expected 413, got {got!r}")
    finally:
        stop.set()
        poller.join(10.0)
        server.should_exit = True
        th.join(30.0)
    if errors:
        raise RuntimeError(f"GET /health failed during the oversize bodies: {errors[0]}")
    s50, _ = _stats_us(lat)
    return {"oversize_413_ms_median": round(s50 / 1e3, 3),
            "oversize_health_ms_max": round(1e3 * max(health), 1) if health else float("nan"),
            "oversize_rss_growth_mb": round((psutil.Process().memory_info().rss - rss0) / 2**20, 1)}


def run_bench(quick: bool) -> dict[str, float]:
    out = bench_guard(quick)
    out.update(bench_oversize(quick))
    return out
