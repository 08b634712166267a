"""A test-only plugin distribution for regpipe's plugin-discovery tests."""
