"""`python -m server ...` is the same as the `seagrasp` command."""

from server.cli import main

raise SystemExit(main())
