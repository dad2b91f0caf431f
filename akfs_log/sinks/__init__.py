"""Where decisions and frames are written: annotated MCAPs, exports, Rerun recordings.

May import selection (its decisions), converters and the frame model; rerun only lazily
(docs/ARCHITECTURE.md).
"""
