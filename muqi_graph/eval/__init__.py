"""Evaluation against ground truth: trajectory errors, map accuracy, dimensions, online figures."""
