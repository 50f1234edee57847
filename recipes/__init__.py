"""One script per paper. Nothing in robozoo imports from here."""
