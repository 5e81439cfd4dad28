"""The HTTP API's routers, one module per resource; each route only translates HTTP."""
