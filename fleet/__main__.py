"""`python -m fleet` runs the CLI, so tests and tools can start it with any interpreter."""

from fleet.cli import main

main()
