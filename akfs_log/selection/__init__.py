"""Keyframe selection: the paper's selector, the other strategies, and the offline ``optimal``.

May import the frame model only: no files, converters, sinks or viewers (docs/ARCHITECTURE.md).
"""
