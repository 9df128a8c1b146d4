"""`python -m demospace` runs the CLI."""

from demospace.cli import main

main()
