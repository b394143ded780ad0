"""Whole-service benchmarks: ``sagmcs bench system`` (env steps/s, serial against Ray actors) and
``sagmcs bench soak`` (component memory over a long run)."""
