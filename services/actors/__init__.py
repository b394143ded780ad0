"""The Ray actors of a distributed run: rollout actors, the weights store, replay shards, the
learner and the evaluator, each a thin process around ``sagmcs`` parts; and their fault points."""
