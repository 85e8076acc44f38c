"""Evaluation metrics: returns, imagination, phase volume, energy (TEC, MSJ), statistics."""
