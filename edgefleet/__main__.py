"""`python -m edgefleet` runs the command-line interface."""

from edgefleet.cli import main

raise SystemExit(main())
