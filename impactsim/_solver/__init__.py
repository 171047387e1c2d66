"""The numerics, free of physics: the fused Dopri8 step with exact events, the stiff
integrator, root finding, forward-mode derivatives and active-member batching."""
