"""Development-only tools (speed benchmark, extension build); excluded from the extension zip."""
