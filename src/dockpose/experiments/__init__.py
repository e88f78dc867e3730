"""The papers' experiments as functions that return results; the CLI only prints them."""
