"""Small shared helpers: atomic file writes, offscreen GL selection, hashing."""
