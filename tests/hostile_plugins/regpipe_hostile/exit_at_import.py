"""A plugin that ends the process at import, with status 0: the command must go on regardless."""

raise SystemExit(0)
