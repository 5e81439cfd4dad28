"""The documents motioncal exchanges, one typed schema each (docs/observations.md)."""
