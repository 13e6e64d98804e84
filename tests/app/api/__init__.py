"""Tests of the REST service (app/): contract, store, pool, real server processes."""
