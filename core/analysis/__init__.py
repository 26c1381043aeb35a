"""Analysis of runs, judged from their logs: metrics, pass criteria, figures, cross-backend
comparison, sweeps and replay."""
