"""The anomaly detector's benchmark (:mod:`.benchmark`) and where its recordings come from
(:mod:`.source`: the simulator or the synthetic stand-in)."""
