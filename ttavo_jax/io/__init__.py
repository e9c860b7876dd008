"""Files: atomic writes, trajectory files and results (docs/files.md)."""
