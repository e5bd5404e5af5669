"""Records that cross a boundary or touch disk (pydantic v2 + numpy)."""
