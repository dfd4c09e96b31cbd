"""Plants: the physical simulator, and (later) the GP surrogate and hardware rigs."""
