"""Corpora of recordings: evaluate or replay many bags and labelled sequence folders, locally or on Ray.

recordings (what a corpus holds), units (one recording's work), execute (local processes or Ray tasks),
jobs (evaluation and replay over a corpus, resumable, pooled).
"""
