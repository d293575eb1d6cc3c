"""Human-in-the-loop optimisation studies: the surrogate wearer (:mod:`.surrogate`), the
closed-loop simulator evaluator (:mod:`.simulator`), the personalisation session on either
(:mod:`.personalize`) and the optimiser benchmark (:mod:`.benchmark`)."""
