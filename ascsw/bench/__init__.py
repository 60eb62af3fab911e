"""ascsw-bench: latency/FPS reports in the layout of the paper's edge table (torch-free)."""
