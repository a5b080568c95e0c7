"""ParticleSystem: forces against the numpy reference, invariants, hard cases, refused input."""
