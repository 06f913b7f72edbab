"""routes: the API's routers (jobs under /v1, health and metrics at the root)."""
