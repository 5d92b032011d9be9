"""Benchmarks: each module prints a table (`--json` adds a JSON line). Run from the repository root as
`.venv/bin/python -m bench.NAME [--help]`."""
