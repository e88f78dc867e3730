"""Matplotlib figures (Agg backend only; never imported by models or solvers)."""
