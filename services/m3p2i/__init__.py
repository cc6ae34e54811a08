"""services/m3p2i."""
