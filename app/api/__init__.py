"""The HTTP layer: thin routers over :mod:`app.service`, :mod:`app.pool` and :mod:`app.store`
(``routes/``, gathered in :mod:`app.api.main`), and the published schema (:mod:`app.api.openapi`)."""
