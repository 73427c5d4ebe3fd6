"""``python -m uapose ...`` is the same as the ``uapose`` command."""

from .cli import main

raise SystemExit(main())
