"""File formats: the only place that knows file layouts (docs/formats.md)."""
