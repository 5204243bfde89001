"""Infrastructure shared by the packages: atomic writes, provenance (git revision), output redirects."""
