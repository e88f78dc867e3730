"""File formats: the only place that knows file layouts (specs in ../shared/spec/)."""
