"""csplan's web side: the REST service and the 3D designer (app.designer)."""
