"""``python -m planner.cli``: the planner's ``csplan`` commands (``plan``, ``sweep``, ``compare``,
``import``, ``export``) without the service's ``serve``."""

from planner.cli.main import main

raise SystemExit(main())
