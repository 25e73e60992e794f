"""One-off investigations; their results are in docs/physics_decisions.md."""
