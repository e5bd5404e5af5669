"""Entry point of the forklift plugin in the ``bop`` group (hook implementations)."""
