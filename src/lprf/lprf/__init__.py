"""lprf: shared pieces of the laser plane range finder (command line, files, bags)."""
