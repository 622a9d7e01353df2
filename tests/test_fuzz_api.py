"""schemathesis against the REST API's OpenAPI spec: no 5xx, every response documented and schema-valid.

The app is the real one (``api.create_app`` with the runtime on the fake link/mocap doubles, lifespan running
in a module fixture); schemathesis generates requests from the spec (valid and invalid bodies, paths,
queries) and checks each response: not a server error, status code documented for the operation, body
conforming to the documented schema, content type documented. 502 (the vehicle did not answer) cannot
happen with the fake link, which always answers.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
import schemathesis
import schemathesis.specs.openapi.checks as checks
from hypothesis import HealthCheck, settings
from runtime_doubles import FakeLink, FakeMocap, api_client

from groundstation.api import create_app
from groundstation.app import build_runtime
from groundstation.security import SecuritySettings
from groundstation.settings import load_settings

_DATA = Path(tempfile.mkdtemp(prefix="gs-fuzz-api-"))
_SETTINGS = load_settings(None, {"data_dir": str(_DATA), "loop": {"rate_hz": 50.0}})
# schemathesis's ASGI client sends ``Host: testserver``: listed, as a lab lists its station's name (the request
# guard refuses other names on loopback); its requests carry JSON content type, as the API requires of clients
APP = create_app(lambda: build_runtime(_SETTINGS, link=FakeLink(), mocap=FakeMocap()),
                 security=SecuritySettings(allowed_hosts=("testserver",)))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


@pytest.fixture(scope="module", autouse=True)
def running_runtime() -> Iterator[None]:
    """Run the app's lifespan (the runtime) for the whole module; schemathesis's requests share the app."""
    with api_client(APP):
        yield


# Not checked, by design:
# * positive_data_acceptance: a schema-valid request may be refused by a domain rule (409 not now, 422 a
#   trajectory outside the geofence or beyond [4.2.36]; docs/runtime.md §REST);
# * unsupported_method / allow_header_conformance: methods not in the spec (OPTIONS) get starlette's 405.
EXCLUDED = [checks.positive_data_acceptance, checks.unsupported_method, checks.allow_header_conformance]


@schema.parametrize()
@settings(max_examples=30, deadline=None, suppress_health_check=list(HealthCheck))
def test_openapi_conformance(case: schemathesis.Case) -> None:
    case.call_and_validate(excluded_checks=EXCLUDED, headers={"content-type": "application/json"})
