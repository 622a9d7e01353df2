"""`groundstation` console script: one entry point, subcommands implemented in their own modules.

Subcommands (each module exposes ``add_arguments(parser)`` and ``run(args) -> int``):

* ``demo``        fake vehicle + ground station + REST + dashboard on loopback (groundstation.app)
* ``serve``       ground station against a real (or any) vehicle (groundstation.app)
* ``sim``         the fake vehicle alone (groundstation.sim.cli)
* ``sitl``        ArduCopter SITL + mocap bridge + serve, in a network namespace (groundstation.sitl.cli)
* ``bench``       benchmark suite, ``--json`` for one JSON object (groundstation.bench)
* ``experiment``  thesis experiments (groundstation.experiments)
* ``ideal``       fly the controllers on the ideal model and print the tracking error
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# name -> (module, help). Modules are imported lazily so that one broken subsystem never stops the
# others (e.g. `groundstation bench` still works if the dashboard cannot import).
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("groundstation.commands.demo", "fly the simulated vehicle with the dashboard (loopback)"),
    "serve": ("groundstation.commands.serve", "run the ground station against a vehicle"),
    "sim": ("groundstation.sim.cli", "run the fake vehicle alone and print its addresses"),
    "sitl": ("groundstation.sitl.cli", "fly ArduCopter SITL (the real autopilot) in a loopback-only namespace"),
    "bench": ("groundstation.bench", "run the benchmark suite"),
    "experiment": ("groundstation.experiments", "reproduce the thesis's experiments"),
    "ideal": ("groundstation.ideal", "fly the controllers on the ideal model, print tracking errors"),
}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="groundstation", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        p.set_defaults(_module=module_name)
        # Arguments are added lazily: peek at argv so only the chosen subcommand's module is imported.
    args_list = list(sys.argv[1:] if argv is None else argv)
    chosen = args_list[0] if args_list and args_list[0] in SUBCOMMANDS else None
    if chosen is not None:
        module = _load(SUBCOMMANDS[chosen][0], chosen)
        if module is None:
            return 2
        module.add_arguments(sub.choices[chosen])
    args = parser.parse_args(args_list)
    module = _load(args._module, args.command)
    if module is None:
        return 2
    return int(module.run(args) or 0)


def _load(module_name: str, command: str):  # type: ignore[no-untyped-def]
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            print(f"groundstation: '{command}' is not available in this build ({exc})", file=sys.stderr)
            return None
        raise


if __name__ == "__main__":
    raise SystemExit(main())
