"""A plugin that raises KeyboardInterrupt at import, with no Ctrl-C pressed: its fault, not the user's."""

raise KeyboardInterrupt("raised by the plugin itself")
