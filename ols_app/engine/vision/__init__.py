"""Vision: detection of small aerial targets, a long-term tracker and appearance models."""
