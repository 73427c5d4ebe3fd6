"""``python -m uapose ...`` is the same as the ``uapose`` command."""

from .cli import console_main

console_main()
