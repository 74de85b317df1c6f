"""Tools: the I/O side of each command (run folders, files, reports). Shared by the CLI, tests and notebooks."""
