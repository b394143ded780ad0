"""Compact replay (DESIGN §4.3): episodes stored as static world + per-step dynamic state,
observations rendered at sample time with the environment's own code. numpy only."""

from sagmcs.replay.episode import Episode, EpisodeCollector, pack_adjacency, unpack_adjacency
from sagmcs.replay.rate_limiter import RateLimiter
from sagmcs.replay.samplers import Recent, Sampler, uniform
from sagmcs.replay.storage import (CompactReplay, concat_batches, deal_batches, full_obs_bytes_per_step,
                                   obs_shapes)

__all__ = ["Episode", "EpisodeCollector", "CompactReplay", "concat_batches", "deal_batches",
           "full_obs_bytes_per_step", "obs_shapes", "pack_adjacency", "RateLimiter", "Recent", "Sampler", "uniform",
           "unpack_adjacency"]
