"""The `lerobot-dfx` subcommands: one module each, a draccus config and the function that runs it (see cli.py)."""
