"""Thin command-line front end: parse, call, print."""
