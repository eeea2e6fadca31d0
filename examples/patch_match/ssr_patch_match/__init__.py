"""Demo patch matching: an example method from outside see-spot-run (``README.md`` here)."""
