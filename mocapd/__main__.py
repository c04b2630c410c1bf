"""Allow ``python -m mocapd``."""

from mocapd.cli import main

raise SystemExit(main())
