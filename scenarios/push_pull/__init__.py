"""scenarios/push_pull."""
