"""A plugin whose import fails, as one with a missing dependency would."""

import regpipe_testplugin_missing_dependency  # noqa: F401
