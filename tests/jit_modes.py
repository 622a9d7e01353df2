"""Run a test module both ways: the one plain function compiled by numba, and the same function in CPython
(``GS_NO_JIT``; controllers/jit.py). Import ``jit_mode`` into a test module (an autouse, module-scoped,
parametrised fixture): every test of it then runs twice."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from controllers.jit import NO_JIT_ENV, numba_installed


@pytest.fixture(scope="module", autouse=True, params=["jit", "no_jit"])
def jit_mode(request: pytest.FixtureRequest) -> Iterator[str]:
    with pytest.MonkeyPatch.context() as mp:
        if request.param == "no_jit":
            mp.setenv(NO_JIT_ENV, "1")
        else:
            if not numba_installed():
                pytest.skip("numba not installed")
            mp.delenv(NO_JIT_ENV, raising=False)
        yield request.param
