"""A small headless-Chromium driver over the DevTools protocol (websockets' sync client, no Playwright).

``Chromium.launch(url)`` starts Debian's ``chromium`` headless on a free DevTools port with a
throw-away profile; ``Page`` evaluates JavaScript, clicks elements by their text, reads text and
takes screenshots. Every wait is bounded (socket timeouts, polling deadlines), and ``close`` kills
the browser process it started (by its pid) if it does not exit by itself.
"""

from __future__ import annotations

import base64
import itertools
import json
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

from websockets.sync.client import ClientConnection, connect

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--use-gl=swiftshader", "--enable-unsafe-swiftshader")


def chromium_path() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


class CdpError(RuntimeError):
    pass


class Page:
    def __init__(self, ws_url: str, timeout_s: float = 60.0) -> None:
        self._ws: ClientConnection = connect(ws_url, max_size=64 * 1024 * 1024, open_timeout=timeout_s)
        self._ids = itertools.count(1)
        self._timeout = timeout_s
        self.target_id = ""

    def call(self, method: str, timeout_s: float | None = None, **params: Any) -> dict[str, Any]:
        mid = next(self._ids)
        self._ws.send(json.dumps({"id": mid, "method": method, "params": params}))
        limit = self._timeout if timeout_s is None else timeout_s
        end = time.monotonic() + limit
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise CdpError(f"{method}: no reply within {limit} s")
            msg = json.loads(self._ws.recv(timeout=left))
            if msg.get("id") == mid:
                if "error" in msg:
                    raise CdpError(f"{method}: {msg['error']}")
                return dict(msg.get("result", {}))

    def eval(self, expression: str) -> Any:
        res = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in res:
            raise CdpError(f"JS error: {res['exceptionDetails'].get('text')} in {expression[:80]!r}")
        return res.get("result", {}).get("value")

    def text(self) -> str:
        return str(self.eval("document.body ? document.body.innerText : ''") or "")

    def wait_text(self, needle: str, timeout_s: float = 20.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if needle in self.text():
                return True
            time.sleep(0.1)
        return needle in self.text()

    def wait_js(self, expression: str, timeout_s: float = 20.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.eval(expression):
                return True
            time.sleep(0.1)
        return bool(self.eval(expression))

    def click_text(self, label: str, selector: str = "button, [role=tab]") -> bool:
        """Click (a DOM click, as React sees a mouse click) the visible element whose trimmed text is ``label``."""
        js = f"""(() => {{
            const want = {json.dumps(label)};
            const els = Array.from(document.querySelectorAll({json.dumps(selector)}));
            const el = els.find(e => e.innerText && e.innerText.trim() === want && e.offsetParent !== null
                                     && !e.disabled);
            if (!el) return null;
            el.scrollIntoView({{block: 'center'}});
            el.click();
            return true;
        }})()"""
        return bool(self.eval(js))

    def wait_click(self, label: str, timeout_s: float = 20.0, selector: str = "button:not([role=tab])") -> bool:
        """Click a button (not a tab) labelled ``label`` as soon as it is there."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.click_text(label, selector):
                return True
            time.sleep(0.1)
        return False

    def wait_tab(self, label: str, timeout_s: float = 20.0) -> bool:
        """Activate a tab as the keyboard does (focus + Enter; viser's dock tabs treat a press as a drag start)."""
        js = f"""(() => {{
            const el = Array.from(document.querySelectorAll('[role=tab]'))
                .find(e => (e.getAttribute('title') || e.innerText || '').trim() === {json.dumps(label)});
            if (!el) return false;
            el.focus();
            el.dispatchEvent(new KeyboardEvent('keydown', {{key: 'Enter', code: 'Enter', bubbles: true}}));
            return el.getAttribute('aria-selected') === 'true' || true;
        }})()"""
        end = time.monotonic() + timeout_s
        sel = (f"(() => {{ const el = Array.from(document.querySelectorAll('[role=tab]')).find(e => "
               f"(e.getAttribute('title') || '').trim() === {json.dumps(label)}); "
               f"return !!el && el.getAttribute('aria-selected') === 'true'; }})()")
        while time.monotonic() < end:
            if self.eval(js) and self.wait_js(sel, 1.0):
                return True
            time.sleep(0.1)
        return False

    def screenshot(self, path: Path) -> Path:
        self.call("Page.bringToFront")  # a background tab shows a stale, dimmed frame
        time.sleep(0.5)
        data = self.call("Page.captureScreenshot", timeout_s=90.0, format="png")["data"]  # software WebGL: slow
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        """Close this page's DevTools connection (the tab stays open: ``Chromium.close_page`` closes it)."""
        try:
            self._ws.close()
        except Exception:
            pass


class Chromium:
    def __init__(self, proc: subprocess.Popen[bytes], port: int, profile: str) -> None:
        self.proc = proc
        self.port = port
        self._profile = profile
        self.pages: list[Page] = []

    @classmethod
    def launch(cls, url: str, width: int = 1500, height: int = 950, timeout_s: float = 30.0) -> Chromium:
        exe = chromium_path()
        if exe is None:
            raise CdpError("chromium not found")
        profile = tempfile.mkdtemp(prefix="gs-chromium-")
        proc = subprocess.Popen([exe, *FLAGS, f"--user-data-dir={profile}", "--remote-debugging-port=0",
                                 f"--window-size={width},{height}", url],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = Path(profile) / "DevToolsActivePort"
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not port_file.is_file():
            if proc.poll() is not None:
                raise CdpError(f"chromium exited with {proc.returncode}")
            time.sleep(0.05)
        if not port_file.is_file():
            proc.kill()
            raise CdpError(f"chromium did not open DevTools within {timeout_s} s")
        time.sleep(0.05)
        port = int(port_file.read_text().split()[0])
        return cls(proc, port, profile)

    def _json(self, path: str, method: str = "GET") -> Any:
        req = urllib.request.Request(f"http://127.0.0.1:{self.port}{path}", method=method)
        with urllib.request.urlopen(req, timeout=10.0) as r:
            return json.loads(r.read().decode())

    def first_page(self, timeout_s: float = 20.0) -> Page:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            pages = [t for t in self._json("/json/list") if t.get("type") == "page"]
            if pages:
                page = Page(pages[0]["webSocketDebuggerUrl"])
                self.pages.append(page)
                return page
            time.sleep(0.1)
        raise CdpError("no page target")

    def new_page(self, url: str) -> Page:
        target = self._json(f"/json/new?{url}", method="PUT")
        page = Page(target["webSocketDebuggerUrl"])
        page.target_id = target["id"]
        self.pages.append(page)
        return page

    def close_page(self, page: Page) -> None:
        """Close a tab opened with ``new_page`` (its websocket to the dashboard closes too)."""
        page.close()
        if page.target_id:
            req = urllib.request.Request(f"http://127.0.0.1:{self.port}/json/close/{page.target_id}")
            with urllib.request.urlopen(req, timeout=10.0) as r:  # answers plain text ("Target is closing")
                r.read()

    def close(self) -> None:
        for p in self.pages:
            p.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10.0)
        shutil.rmtree(self._profile, ignore_errors=True)
