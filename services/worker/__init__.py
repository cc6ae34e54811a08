"""services/worker: the stateless rollout worker of the pool."""
