"""Pure numpy geometry: flat topic modules of numpy-in, numpy-out functions (no I/O, no torch)."""
