"""CLI subcommands that start the runtime (demo, serve)."""
