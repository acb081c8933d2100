"""File formats and result storage: the only modules (with the CLI) that touch the filesystem."""
