"""The headless station worker: capture -> detect/track -> steer -> report."""
