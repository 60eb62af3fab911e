"""ascsw-frontier: the accuracy-latency frontier over operating points, and the one a robot should run.

grid (which points), score (export, segment, re-tune SW), run (latency, Pareto, recommendation), report (outputs).
"""
