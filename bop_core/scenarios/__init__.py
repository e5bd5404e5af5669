"""Built-in scenarios that generate demonstrations with ground truth for the pipeline."""
