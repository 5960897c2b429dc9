"""``python3 -m sim``."""

from sim.cli import main

raise SystemExit(main())
