"""The task translator's leave-one-wearer-out benchmark (:mod:`.benchmark`)."""
