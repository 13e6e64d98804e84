"""The HTTP layer: thin routers over :mod:`app.service`, :mod:`app.pool` and :mod:`app.store`."""
