"""Outputs people and programs read: JSON result, terminal summary, HTML report, plots."""
