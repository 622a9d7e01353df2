"""Container HEALTHCHECK: GET http://127.0.0.1:$GS_API__PORT/health; exit 0 when it answers 200 with status ok.

Standard library only (runs in the image's Python, no extra packages); one request, bounded by a timeout.
``GS_HEALTH_URL`` overrides the URL (e.g. a REST API bound elsewhere).
"""

from __future__ import annotations

import json
import os
import sys
import urllib.error
import urllib.request

TIMEOUT_S = 3.0


def main() -> int:
    url = os.environ.get("GS_HEALTH_URL") or f"http://127.0.0.1:{os.environ.get('GS_API__PORT', '8000')}/health"
    try:
        with urllib.request.urlopen(url, timeout=TIMEOUT_S) as r:  # noqa: S310 (fixed local URL)
            body = json.loads(r.read().decode("utf-8"))
            ok = r.status == 200 and body.get("status") == "ok"
    except (urllib.error.URLError, OSError, ValueError) as exc:
        print(f"unhealthy: {url}: {exc}", file=sys.stderr)
        return 1
    if not ok:
        print(f"unhealthy: {url}: {body!r}", file=sys.stderr)
        return 1
    print(f"healthy: ticks {body.get('ticks')}, supervisor {body.get('supervisor_state')}, "
          f"link {'up' if body.get('link_connected') else 'down'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
