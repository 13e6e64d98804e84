"""The ``csplan`` command line's planner commands (``plan``, ``sweep``, ``compare``, ``import``,
``export``); ``app.cli`` adds ``serve``."""
