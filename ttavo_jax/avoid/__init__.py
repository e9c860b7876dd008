"""Avoidability: certificates (safe references) and proofs (docs/avoidability.md)."""
