"""Evaluation of selection strategies at equal keyframe budgets: metrics, the TSDF check, reports.

May import synthetic, selection, converters and the frame model; matplotlib and open3d
lazily (docs/ARCHITECTURE.md).
"""
