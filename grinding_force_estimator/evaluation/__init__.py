"""Scoring estimators: metrics per trial and per level, offline replay, step response."""
