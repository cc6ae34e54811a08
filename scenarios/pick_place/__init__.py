"""scenarios/pick_place."""
