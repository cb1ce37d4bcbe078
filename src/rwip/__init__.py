"""rwip."""
