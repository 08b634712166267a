"""regpipe's built-in components, each module a plugin registered through regpipe's own entry points."""
