"""Tables and figures from run directories (reads files only, never the engine)."""
