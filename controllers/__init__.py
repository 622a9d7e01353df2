"""Pure control maths for the aerial manipulator: no I/O, no clocks, no globals.

See ``docs/conventions.md`` for frames and units and ``../shared/spec/controller.md`` for the
equations (cited by their thesis numbers in brackets, e.g. [4.2.26]).
"""
