"""Studies of the variable impedance controller: the SEA leg testbed (:mod:`.testbed`,
:mod:`.testbed_study`), closed-loop studies on the simulator (:mod:`.simulated`) and the
diagnosis of the impedance-model residual (:mod:`.diagnose`)."""
