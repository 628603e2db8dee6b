"""``python -m planner``: the same as the ``planner`` command."""

from .tools.cli import console_main

console_main()
