"""Training, evaluation, reports and the results command (docs/results.md)."""
