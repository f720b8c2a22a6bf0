"""Task definitions of apricot, one file per task."""
