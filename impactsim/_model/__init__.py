"""The physics of one wet impact: parameters, force laws, the contact's restitution, the
phases with their events, the fused phase machine, `impact` and its energy ledger."""
