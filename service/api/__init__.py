"""HTTP edge: dependencies shared by the routers (runtime, auth) and the small system routes."""
