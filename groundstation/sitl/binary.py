"""Where the ArduCopter SITL executable and its default parameters are."""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "ARDUCOPTER_SITL"
_PROJECT_ROOT = Path(__file__).resolve().parents[2]
_FALLBACK = Path("/work/shared/sitl/arducopter")


def candidates(project_root: Path = _PROJECT_ROOT) -> tuple[Path, ...]:
    """In order: ``$ARDUCOPTER_SITL``, ``<project root>/../shared/sitl/arducopter``, then
    ``/work/shared/sitl/arducopter``."""
    out: list[Path] = []
    env = os.environ.get(ENV_VAR)
    if env:
        out.append(Path(env))
    out += [project_root.parent / "shared" / "sitl" / "arducopter", _FALLBACK]
    return tuple(out)


def find_binary(explicit: str | os.PathLike[str] | None = None) -> Path | None:
    """The first executable candidate (``explicit`` alone when given); None when there is none."""
    paths = (Path(explicit),) if explicit is not None else candidates()
    for p in paths:
        if p.is_file() and os.access(p, os.X_OK):
            return p
    return None


def missing_reason(explicit: str | os.PathLike[str] | None = None) -> str:
    """Why ``find_binary`` found nothing (the paths it looked at)."""
    paths = (Path(explicit),) if explicit is not None else candidates()
    return ("ArduCopter SITL binary not found (looked at " + ", ".join(str(p) for p in paths)
            + f"; set ${ENV_VAR} to its path)")


def defaults_file(binary: Path) -> Path | None:
    """``copter.parm`` next to the binary (ArduPilot's own SITL defaults), if present."""
    p = binary.with_name("copter.parm")
    return p if p.is_file() else None
