"""Format converters: each module turns one input format into the common Frame stream."""
