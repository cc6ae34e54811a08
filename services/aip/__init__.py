"""services/aip."""
